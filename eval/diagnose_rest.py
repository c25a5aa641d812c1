"""What the rest hold's image test reads on sequences, and what holding at rest is worth.

    .venv/bin/python eval/diagnose_rest.py SEQ_DIR [SEQ_DIR ...] [--height 96 --width 320]
    .venv/bin/python eval/diagnose_rest.py --oracle runs/suite_r0 MDS_t2.4

For every sequence: :func:`jaxloc.slam.image_growth` on its frames at the working
resolution (8 frames back, the shipped `rest_image_gap`), as the share of frames whose
growth is at most 1.3 / 1.6 (the hold's start and release bounds), over the ground
truth's rest frames (a step under 1 mm) and per speed band while moving; without ground
truth, over all frames. ``--oracle OUT METHOD``: for each run of a ``jaxloc eval``
output folder, the ATE (7-DoF, on the ground plane) of the run and of the same run with
its motion zeroed on the ground truth's rest frames (what a perfect rest detector would
give), how far the estimate moved over those frames, and for a run with the rest hold
its held frames: how many, at rest or moving, and the ground truth's travel over them.
"""

from __future__ import annotations

import csv
import pathlib

import numpy as np

from jaxloc.cli import Parser, script
from jaxloc.data import Trajectory, open_sequence, read_tum
from jaxloc.errors import JaxlocError
from jaxloc.evaluate import read_results_csv
from jaxloc.heuristics import HeuristicsConfig
from jaxloc.metrics import ate
from jaxloc.slam import ImageHistory, image_growth

BOUNDS = (1.3, 1.6)
BANDS = ((0.02, 1.0), (1.0, 2.0), (2.0, 5.0), (5.0, 40.0))  # m/s
REST_STEP_M = 1e-3


def _steps(p: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.linalg.norm(np.diff(p, axis=0), axis=1)])


def growth(path: str, height: int, width: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """(growth, ground-truth speed m/s or None, times) of every frame of the sequence."""
    seq = open_sequence(path, size=(height, width), multiple_of=8)
    hist = ImageHistory(HeuristicsConfig().rest_image_gap)
    g = np.concatenate([image_growth(c.left, c.right, np.asarray(c.valid), hist)[np.asarray(c.valid)] for c in seq.chunks(32)])
    times = np.asarray(seq.times, np.float64)
    if seq.poses is None:
        return g, None, times
    dt = np.concatenate([[np.inf], np.diff(times)])
    return g, _steps(seq.poses[:, :3, 3]) / dt, times


def _share(x: np.ndarray, bound: float) -> str:
    return f"{np.sum(x <= bound)}/{x.size}" if x.size else "-"


def _report(path: str, height: int, width: int) -> None:
    g, v, times = growth(path, height, width)
    ok = np.isfinite(g)
    print(f"{path}: {ok.sum()} frames with a growth")
    if v is None:
        for b in BOUNDS:
            print(f"  growth <= {b}: {_share(g[ok], b)} frames (no ground truth)")
        return
    dt = float(np.median(np.diff(times)))
    rest = ok & (v * dt < REST_STEP_M)
    for b in BOUNDS:
        bands = " ".join(f"[{lo:g},{hi:g}) m/s {_share(g[ok & (v >= lo) & (v < hi)], b)}" for lo, hi in BANDS)
        print(f"  growth <= {b}: at rest {_share(g[rest], b)}; moving {bands}")


def _oracle(out: str, method: str) -> None:
    rows = read_results_csv(pathlib.Path(out) / "results.csv")
    seqs = {r["sequence"]: r["sequence_path"] for r in rows}
    for name, path in seqs.items():
        run = pathlib.Path(out) / "runs" / name / method
        if not (run / "trajectory.tum").is_file():
            raise JaxlocError(run, f"no such run in {out}")
        seq = open_sequence(path)
        if seq.poses is None:
            raise JaxlocError(path, "needs ground-truth poses")
        est = read_tum(run / "trajectory.tum")
        off = int(np.argmin(np.abs(np.asarray(seq.times) - est.timestamps[0])))
        rest = _steps(seq.poses[off : off + len(est.positions), :3, 3]) < REST_STEP_M
        rest[0] = False  # the first frame has no step
        d = np.diff(est.positions, axis=0)
        d[rest[1:]] = 0.0
        held = Trajectory(est.timestamps, np.vstack([est.positions[:1], est.positions[0] + np.cumsum(d, 0)]), est.quats_xyzw, "held")
        gt = Trajectory.from_matrices(seq.times, seq.poses)
        a, b = ate(gt, est, "sim3", two_d=True).rmse, ate(gt, held, "sim3", two_d=True).rmse
        creep = float(_steps(est.positions)[rest].sum())
        line = f"{name}: {rest.sum()} rest frames, the estimate moved {creep:.2f} m over them; ATE {a:.3f} m, with that motion zeroed {b:.3f} m"
        with open(run / "frames.csv", newline="") as f:
            frames = list(csv.DictReader(f))
        if frames and "held" in frames[0]:
            h = np.array([x["held"] == "1" for x in frames])
            gt_step = _steps(seq.poses[off : off + len(h), :3, 3])
            line += f"; held {h.sum()} frames ({(h & rest).sum()} at rest, {(h & ~rest).sum()} moving, by {gt_step[h].sum():.2f} m)"
        print(line)


@script
def main(argv: list[str] | None = None) -> int:
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("sequences", nargs="*", help="sequence folders")
    p.add_argument("--height", type=int, default=96)
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--oracle", nargs=2, metavar=("OUT", "METHOD"), help="a jaxloc eval output folder and a run folder name")
    a = p.parse_args(argv)
    if a.oracle:
        _oracle(*a.oracle)
    for s in a.sequences:
        _report(s, a.height, a.width)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
