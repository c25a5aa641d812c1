"""Where the GRP fires in an evaluation, and where the estimate first jumps.

    .venv/bin/python eval/diagnose_grp.py runs/synthetic_rain [--baseline 8] [--jump 1.0]
    .venv/bin/python eval/diagnose_grp.py runs/synthetic_rain --show night_rain MDS+CGRP+H 236:284

For every sequence of a ``jaxloc eval`` output folder: the ground truth's largest Menger
curvature over a baseline (the points `--baseline` m of path before and after each
frame) and how many frames exceed the GRP's 0.05 1/m. For every run that used the GRP:
its GRP keyframes, the first frame whose estimated step exceeds the ground truth's by
`--jump` m, and the first frame where it leaves the MDS run at the same threshold by
more than 1 mm (the two share everything but the GRP). ``--show SEQ METHOD A:B`` prints
frames A..B-1 of one run instead (keyframe, GRP, estimated and GT step, confidence).
"""

from __future__ import annotations

import csv
import pathlib
import sys

import jax.numpy as jnp
import numpy as np

from jaxloc.cli import Parser, script
from jaxloc.data import open_sequence, read_tum
from jaxloc.errors import JaxlocError
from jaxloc.evaluate import read_results_csv
from jaxloc.geometry import menger_curvature


def gt_curvature(xy: np.ndarray, baseline: float) -> np.ndarray:
    """Menger curvature at each frame of the points `baseline` m of path before and after it (0 near the ends)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    inside = (s - baseline >= 0) & (s + baseline <= s[-1])
    a = np.stack([np.interp(s - baseline, s, xy[:, k]) for k in range(2)], -1)
    c = np.stack([np.interp(s + baseline, s, xy[:, k]) for k in range(2)], -1)
    k = np.asarray(menger_curvature(jnp.asarray(a), jnp.asarray(xy), jnp.asarray(c)))
    return np.where(inside, k, 0.0)


def _steps(p: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.linalg.norm(np.diff(p, axis=0), axis=1)])


def _run(run: pathlib.Path, times: np.ndarray) -> tuple[np.ndarray, int]:
    """A run's estimated positions and the sequence frame its first row is: a repeat k of
    ``jaxloc eval --repeats`` starts k frames late, and its frames.csv counts from 0 there."""
    est = read_tum(run / "trajectory.tum")
    off = int(np.argmin(np.abs(np.asarray(times) - est.timestamps[0])))
    if abs(float(times[off]) - est.timestamps[0]) > 1e-4 or off + len(est.positions) > len(times):
        raise JaxlocError(run / "trajectory.tum", "its timestamps are not a run of the sequence's frames")
    return est.positions, off


def _show(out: str, rows: list[dict], seq: str, method: str, span: str) -> int:
    path = next((r["sequence_path"] for r in rows if r["sequence"] == seq), None)
    run = pathlib.Path(out) / "runs" / seq / method
    if path is None or not (run / "frames.csv").is_file():
        raise JaxlocError(run, f"no such run in {out}/results.csv")
    a, b = (int(v) for v in span.split(":"))
    seq_ = open_sequence(path)
    est, off = _run(run, seq_.times)
    d_gt = _steps(seq_.poses[off : off + len(est), :3, 3])
    d_est = _steps(est)
    with open(run / "frames.csv", newline="") as f:
        frames = list(csv.DictReader(f))
    print("frame keyframe grp step_est_m step_gt_m confidence  (frame: the sequence's)")
    for x in frames[max(a - off, 0) : max(b - off, 0)]:
        i = int(x["frame"])
        print(f"{i + off} {x['is_keyframe']} {x['used_grp']} {d_est[i]:.2f} {d_gt[i]:.2f} {float(x['confidence']):.2f}")
    return 0


@script
def main(argv: list[str] | None = None) -> int:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="a jaxloc eval output folder (results.csv, runs/)")
    ap.add_argument("--baseline", type=float, default=8.0, help="curvature baseline (m)")
    ap.add_argument("--jump", type=float, default=1.0, help="a step this much (m) above the ground truth's is a jump")
    ap.add_argument("--show", nargs=3, metavar=("SEQ", "METHOD", "A:B"), help="one run's frames A..B-1 of the sequence (METHOD as in run folders, e.g. MDS+GRP_t2.4 or MDS+GRP_t2.4_r1)")
    args = ap.parse_args(argv)
    rows = read_results_csv(pathlib.Path(args.out) / "results.csv")
    if args.show:
        return _show(args.out, rows, *args.show)
    for seq in dict.fromkeys(r["sequence"] for r in rows):
        mine = [r for r in rows if r["sequence"] == seq]
        seq_ = open_sequence(mine[0]["sequence_path"])
        gt = seq_.poses[:, :3, 3]
        kappa = gt_curvature(gt[:, [0, 2]], args.baseline)
        print(f"{seq}: GT max curvature over {args.baseline:g} m {kappa.max():.3f} 1/m, {(kappa > 0.05).sum()} frames above 0.05")
        repeat = lambda r: r.get("repeat") or 0  # noqa: E731 (a --repeats 1 evaluation writes no index)
        mds = {(str(r["threshold"]), repeat(r)): r for r in mine if r["method"] == "MDS"}
        for r in mine:
            frames = pathlib.Path(r["run_dir"]) / "frames.csv"
            if not frames.is_file():
                continue
            est, off = _run(pathlib.Path(r["run_dir"]), seq_.times)
            with open(frames, newline="") as f:
                used = [int(x["frame"]) + off for x in csv.DictReader(f) if int(x["used_grp"])]
            if not used:
                continue
            jumps = np.nonzero(_steps(est) > _steps(gt[off : off + len(est)]) + args.jump)[0] + off
            rep = f" r{repeat(r)}" if repeat(r) else ""
            line = f"  {r['method']} {r['threshold'] or ''}{rep}: ATE {float(r['ate_m']):.2f} m, GRP at {len(used)} keyframes (first {used[0]})"
            line += f", first jump at frame {jumps[0]}" if len(jumps) else ", no jump"
            ref = mds.get((str(r["threshold"]), repeat(r)))
            if ref is not None and r["method"] == "MDS+GRP":
                base, _ = _run(pathlib.Path(ref["run_dir"]), seq_.times)
                apart = np.nonzero(np.linalg.norm(est - base, axis=1) > 1e-3)[0] + off
                line += f", leaves MDS at frame {apart[0]}" if len(apart) else ", same as MDS"
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
