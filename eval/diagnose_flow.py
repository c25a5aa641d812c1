"""Where the correspondences lose: the network's and OpenCV's flow against a reference, and
frame-to-frame PnP on each mix of them.

    .venv/bin/python eval/diagnose_flow.py SEQ_DIR [--height 96 --width 320] [--weights W]
        [--iters 6] [--max-frames N] [--reference-from CLEAR_DIR] [--no-pnp]

The sequence needs ground-truth poses. Its **reference** correspondences on the VO's 1/8
grid are the flow those poses induce through a depth per cell: the rendered depth
(``depth_0/``, synthetic sequences), else OpenCV SGBM (left-right checked) at twice the
working resolution, kept where most of the cell's 16 × 16 pixels have a disparity and
they agree (standard deviation ≤ 0.3 px at the doubled size, so no cell straddles a depth
edge). A static scene is assumed: a moving vehicle is an error of every source alike.
For a ``jaxloc weather`` version, `--reference-from` the clear folder it was made from:
the reference depth is then measured on the clear images (the same frames and poses).
On real images the reference is SGBM too, so the classical stereo's errors are
correlated with it and read smaller than they are; the temporal comparison has no such
tie (the reference flow comes from the poses).

Two tables, on frame pairs (i, i + 1):

1. **Accuracy by motion**: per bin of the reference's flow length (1/8 px), the median
   length of the error and its median component along the reference flow (> 0: the
   source overshoots, < 0: it falls short) for the learned network (``predict_flow``
   from zero flow, `--iters` updates, every cell) and for the classical source (DIS,
   forward-backward checked and pooled per cell, the cells it keeps), and for the network
   started near the answer instead ("warm": the flow the true motion induces through the
   reference depth, and through SGBM's or the nearest cell's where the reference has
   none, as the VO's tracking starts from a prediction through its depth; a bias there
   is the update operator's own, not a start too far away); the same for the stereo
   disparity per bin of the reference disparity (signed: > 0 reads nearer).
2. **PnP on the grid** (unless `--no-pnp`): each frame's pose from the previous one by
   RANSAC-PnP (OpenCV, 1 px at the working size) on the cells' 3-D points from a stereo
   source and their targets from a temporal source, chained; ATE (m, 7-DoF) and the
   alignment's scale, for every mix of {reference, classical, learned}. No window, no
   BA: what the correspondences alone allow, to set beside ``jaxloc run``'s ATE with
   the same source (the pipeline's share of the error).
"""


import dataclasses
import pathlib

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from scipy import ndimage

from jaxloc import net
from jaxloc.classical import ClassicalConfig, block_targets, dense_flow, stereo_disparity
from jaxloc.cli import Parser, script
from jaxloc.data import Trajectory, open_sequence
from jaxloc.errors import JaxlocError
from jaxloc.metrics import ate
from jaxloc.slam import invdepth_at, read_depth

CELL = 8
FLOW_BINS = ((0.0, 0.25), (0.25, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, np.inf))  # 1/8 px
DISP_BINS = ((0.0, 0.25), (0.25, 0.5), (0.5, 1.0), (1.0, np.inf))  # 1/8 px
# a reference cell: at least this share of its pixels with an SGBM disparity at the
# doubled size, and their spread at most this (px at the doubled size)
REF_MIN_VALID = 0.5
REF_MAX_SPREAD_PX = 0.3
MAX_DEPTH_M = 80.0  # PnP ignores points farther than this (sub-pixel disparities)
PNP_PX = 1.0  # RANSAC inlier threshold, px at the working size
SOURCES = ("reference", "classical", "learned")


@dataclasses.dataclass(frozen=True)
class Field:
    """One source's correspondences of a frame pair on the (h, w) grid, in 1/8 px.

    `flow` (h, w, 2) from frame i to i + 1 and `disparity` (h, w) of frame i (left u
    minus right u, > 0), each with a mask of the cells the source gives (`flow_ok`,
    `disp_ok`).
    """

    flow: np.ndarray
    flow_ok: np.ndarray
    disparity: np.ndarray
    disp_ok: np.ndarray


@dataclasses.dataclass(frozen=True)
class Grid:
    """The 1/8 grid's camera: intrinsics at the working size, baseline, cell centres."""

    fx: float
    fy: float
    cx: float
    cy: float
    baseline: float
    h: int
    w: int

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Working-size pixel coordinates (u, v) of the cells' centres: cell k covers
        pixels 8k .. 8k + 7, so its centre is 8k + 3.5."""
        ys, xs = np.mgrid[: self.h, : self.w].astype(np.float64)
        return xs * CELL + 3.5, ys * CELL + 3.5


def induced_flow(grid: Grid, invdepth: np.ndarray, T_j_i: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flow (h, w, 2, 1/8 px) of the cells of frame i into frame j for inverse depths
    `invdepth` (h, w, 1/m, > 0 where known) and the relative pose `T_j_i` (4 × 4, frame i
    to frame j); and where it is defined (known depth, in front of camera j)."""
    u, v = grid.centres()
    ok = invdepth > 0
    z = 1.0 / np.where(ok, invdepth, 1.0)
    X = np.stack([(u - grid.cx) / grid.fx * z, (v - grid.cy) / grid.fy * z, z], -1)
    Y = X @ T_j_i[:3, :3].T + T_j_i[:3, 3]
    front = Y[..., 2] > 1e-6
    zj = np.where(front, Y[..., 2], 1.0)
    uj = grid.fx * Y[..., 0] / zj + grid.cx
    vj = grid.fy * Y[..., 1] / zj + grid.cy
    return np.stack([(uj - u) / CELL, (vj - v) / CELL], -1), ok & front


def pooled_disparity(disp: np.ndarray, valid: np.ndarray, block: int, min_valid: float, max_spread: float | None = None):
    """Per block × block cell: the mean of the valid disparities (px of `disp`'s image) and
    whether the cell counts (at least `min_valid` of its pixels valid and, with
    `max_spread`, their standard deviation at most that). In float64: the VO's own
    pooling (:func:`jaxloc.classical.block_targets`) is float32, and RANSAC-PnP at a 1 px
    threshold turns that rounding into a different inlier set."""
    H, W = disp.shape
    h, w = H // block, W // block
    d = disp[: h * block, : w * block].reshape(h, block, w, block).astype(np.float64)
    m = valid[: h * block, : w * block].reshape(h, block, w, block)
    n = m.sum((1, 3))
    mean = (d * m).sum((1, 3)) / np.maximum(n, 1)
    ok = n >= min_valid * block * block
    if max_spread is not None:
        var = ((d - mean[:, None, :, None]) ** 2 * m).sum((1, 3)) / np.maximum(n, 1)
        ok &= np.sqrt(var) <= max_spread
    return mean, ok & (mean > 0)


def bin_errors(err: np.ndarray, ref: np.ndarray, bins) -> list[dict]:
    """Per bin of ``|ref|``: count, median ``|err|`` and median of the error's component
    along ``ref`` (vectors (n, 2)); for scalars (n,), the signed median error."""
    vec = err.ndim == 2
    mag = np.linalg.norm(ref, axis=1) if vec else ref
    rows = []
    for lo, hi in bins:
        m = (mag >= lo) & (mag < hi)
        if not m.any():
            rows.append(dict(lo=lo, hi=hi, n=0, abs=np.nan, bias=np.nan))
            continue
        if vec:
            along = (err[m] * ref[m]).sum(1) / np.maximum(mag[m], 1e-12)
            rows.append(dict(lo=lo, hi=hi, n=int(m.sum()), abs=float(np.median(np.linalg.norm(err[m], axis=1))), bias=float(np.median(along))))
        else:
            rows.append(dict(lo=lo, hi=hi, n=int(m.sum()), abs=float(np.median(np.abs(err[m]))), bias=float(np.median(err[m]))))
    return rows


def pnp_step(grid: Grid, disparity: np.ndarray, disp_ok: np.ndarray, flow: np.ndarray, flow_ok: np.ndarray) -> np.ndarray | None:
    """``T_j_i`` (4 × 4) from RANSAC-PnP on the cells with both a disparity (1/8 px) and a
    flow (1/8 px), or None where fewer than 6 cells or RANSAC fails."""
    u, v = grid.centres()
    disp_px = disparity * CELL
    ok = disp_ok & flow_ok & (disp_px > 0)
    z = grid.fx * grid.baseline / np.where(ok, disp_px, 1.0)
    ok &= z < MAX_DEPTH_M
    if ok.sum() < 6:
        return None
    X = np.stack([(u - grid.cx) / grid.fx * z, (v - grid.cy) / grid.fy * z, z], -1)[ok]
    x = np.stack([u + flow[..., 0] * CELL, v + flow[..., 1] * CELL], -1)[ok]
    K = np.array([[grid.fx, 0, grid.cx], [0, grid.fy, grid.cy], [0, 0, 1]])
    cv2.setRNGSeed(0)
    good, rvec, tvec, _ = cv2.solvePnPRansac(X, x, K, None, reprojectionError=PNP_PX, iterationsCount=200)
    if not good:
        return None
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec[:, 0]
    return T


class Sources:
    """The three sources' fields for frame pairs of one sequence."""

    def __init__(self, path: str, height: int, width: int, max_frames: int | None, weights: str | None, iters: int, reference_from: str | None = None):
        self.seq = open_sequence(path, size=(height, width), multiple_of=CELL, max_frames=max_frames)
        if self.seq.poses is None:
            raise JaxlocError(path, "no ground-truth poses: the reference flow is induced by them")
        if len(self.seq) < 3:
            raise JaxlocError(path, f"{len(self.seq)} frames: at least 3 are needed")
        self.path = pathlib.Path(path)
        cam = self.seq.rig.cam
        self.grid = Grid(float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy), float(self.seq.rig.baseline), self.seq.height // CELL, self.seq.width // CELL)
        ref_path = pathlib.Path(reference_from) if reference_from else self.path
        self.depth_dir = ref_path / "depth_0"
        self.rendered = self.depth_dir.is_dir()
        if not self.rendered:
            self.hi = open_sequence(ref_path, size=(2 * self.seq.height, 2 * self.seq.width), multiple_of=2 * CELL, max_frames=max_frames)
            if len(self.hi) != len(self.seq):
                raise JaxlocError(ref_path, f"{len(self.hi)} frames where {path} has {len(self.seq)}: not the same frames")
        self.reference_path = ref_path
        model, _ = net.load_weights(weights) if weights else net.load_default()
        self._predict = jax.jit(lambda a, b: net.predict_flow(model, a, b, iters))

        def warm(a, b, coords1):
            fm = model.encode_features(jnp.stack([a, b]))
            hidden, ctx = model.encode_context(a[None])
            it = net.run_updates(model, model.corr_pyramid(fm[:1], fm[1:]), hidden, ctx, coords1[None], iters)
            return it.targets[-1][0]

        self._warm = jax.jit(warm)
        self.classical = ClassicalConfig()
        self._frames: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def frame(self, i: int):
        if i not in self._frames:
            self._frames = {k: f for k, f in self._frames.items() if k >= i - 1}
            self._frames[i] = self.seq.frame(i)
        return self._frames[i]

    def reference_invdepth(self, i: int) -> np.ndarray:
        """Inverse depth (h, w) of frame i's cells, 0 where the reference has none."""
        g = self.grid
        if self.rendered:
            raw = int(self.seq.indices[i])
            return invdepth_at(read_depth(self.depth_dir / f"{raw:06d}.png"), g.h, g.w).astype(np.float64)
        L, R = self.hi.frame(i)
        d, ok = stereo_disparity(L, R, self.classical)
        mean, good = pooled_disparity(d, ok, 2 * CELL, REF_MIN_VALID, REF_MAX_SPREAD_PX)
        return np.where(good, mean / 2.0 / (g.fx * g.baseline), 0.0)  # px at the doubled size / 2

    def fields(self, i: int) -> dict[str, Field]:
        """The three sources' fields of the pair (i, i + 1)."""
        g = self.grid
        (Li, Ri), (Lj, _) = self.frame(i), self.frame(i + 1)
        T_j_i = np.linalg.inv(self.seq.poses[i + 1]) @ self.seq.poses[i]
        xs, ys = np.meshgrid(np.arange(g.w), np.arange(g.h))
        grid = np.stack([xs, ys], -1)
        inv = self.reference_invdepth(i)
        flow, fok = induced_flow(g, inv, T_j_i)
        ref = Field(flow, fok, inv * g.fx * g.baseline / CELL, inv > 0)

        f, fv = dense_flow(Li, Lj, self.classical)
        tgt, conf = block_targets(f, fv, self.classical.min_valid_frac)
        d, dv = stereo_disparity(Li, Ri, self.classical)
        dmean, dok = pooled_disparity(d, dv, CELL, self.classical.min_valid_frac)
        cls = Field(tgt - grid, conf > 0, dmean / CELL, dok)

        _, _, f8 = self._predict(jnp.stack([jnp.asarray(Li), jnp.asarray(Li)]), jnp.stack([jnp.asarray(Ri), jnp.asarray(Lj)]))
        f8 = np.asarray(f8, np.float64)
        every = np.ones((g.h, g.w), bool)
        lrn = Field(f8[1], every, -f8[0, ..., 0], every)
        # the warm start is a whole field, as the VO's (the flow its poses induce through
        # its depth): the reference depth, else the working size's SGBM, else the nearest
        # of those, all through the true motion; a field of isolated true cells in zeros
        # would be no start the network ever meets
        inv_start = np.where(inv > 0, inv, np.where(dok, dmean / (g.fx * g.baseline), 0.0))
        have = inv_start > 0
        if have.any() and not have.all():
            _, (iy, ix) = ndimage.distance_transform_edt(~have, return_indices=True)
            inv_start = inv_start[iy, ix]
        flow_start, ok_start = induced_flow(g, inv_start, T_j_i)
        start = grid + np.where(ok_start[..., None], flow_start, 0.0)
        w8 = np.asarray(self._warm(jnp.asarray(Li), jnp.asarray(Lj), jnp.asarray(start, jnp.float32)), np.float64) - grid
        warm = Field(w8, every, lrn.disparity, every)
        return dict(reference=ref, classical=cls, learned=lrn, warm=warm)

    def pairs(self):
        for i in range(len(self.seq) - 1):
            yield self.fields(i)


def accuracy(src: Sources, fields: list[dict[str, Field]]) -> dict:
    """Table 1's rows: errors of the learned and classical sources per motion bin."""
    out = {}
    for name in ("learned", "warm", "classical"):
        ef, rf, ed, rd = [], [], [], []
        for fl in fields:
            ref, s = fl["reference"], fl[name]
            m = ref.flow_ok & s.flow_ok
            ef.append((s.flow - ref.flow)[m])
            rf.append(ref.flow[m])
            md = ref.disp_ok & s.disp_ok
            ed.append((s.disparity - ref.disparity)[md])
            rd.append(ref.disparity[md])
        out[name] = dict(
            flow=bin_errors(np.concatenate(ef), np.concatenate(rf), FLOW_BINS),
            disparity=bin_errors(np.concatenate(ed), np.concatenate(rd), DISP_BINS),
        )
    return out


def pnp_table(src: Sources, fields: list[dict[str, Field]]) -> list[dict]:
    """Table 2's rows: ATE of the chained PnP poses for every (stereo, temporal) mix."""
    seq = src.seq
    gt = Trajectory.from_matrices(seq.times, seq.poses, "ground truth")
    rows = []
    for stereo in SOURCES:
        for temporal in SOURCES:
            T = np.eye(4)
            poses, lost = [T.copy()], 0
            for fl in fields:
                s, t = fl[stereo], fl[temporal]
                step = pnp_step(src.grid, s.disparity, s.disp_ok, t.flow, t.flow_ok)
                if step is None:  # keep the last motion (a constant-velocity guess)
                    lost += 1
                    step = np.linalg.inv(poses[-1]) @ poses[-2] if len(poses) > 1 else np.eye(4)
                T = T @ np.linalg.inv(step)
                poses.append(T.copy())
            est = Trajectory.from_matrices(seq.times, np.array(poses), f"pnp {stereo}/{temporal}")
            r = ate(gt, est)
            rows.append(dict(stereo=stereo, temporal=temporal, ate=float(r.rmse), scale=float(r.alignment.scale), failed=lost))
    return rows


def _fmt(x: float, digits: int = 3) -> str:
    return "-" if not np.isfinite(x) else f"{x:+.{digits}f}"


def report(acc: dict, pnp: list[dict] | None, src: Sources) -> str:
    kind = "rendered depth" if src.rendered else "SGBM at twice the working size"
    if src.reference_path != src.path:
        kind += f" of {src.reference_path}"
    lines = [
        f"{src.path}: {len(src.seq)} frames at {src.seq.height}x{src.seq.width}; reference depth: {kind}",
        "",
        "Temporal flow, frame i -> i+1 (1/8 px): median |error| and median error along the reference flow",
        "",
        "| reference flow | learned n | learned abs | learned along | warm abs | warm along | classical n | classical abs | classical along |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for a, c, b in zip(acc["learned"]["flow"], acc["warm"]["flow"], acc["classical"]["flow"]):
        rng = f"[{a['lo']:g}, {a['hi']:g})"
        lines.append(f"| {rng} | {a['n']} | {a['abs']:.3f} | {_fmt(a['bias'])} | {c['abs']:.3f} | {_fmt(c['bias'])} | {b['n']} | {b['abs']:.3f} | {_fmt(b['bias'])} |")
    lines += [
        "",
        "Stereo disparity (1/8 px): median |error| and median signed error (> 0: reads nearer)",
        "",
        "| reference disparity | learned n | learned abs | learned signed | classical n | classical abs | classical signed |",
        "|---|---|---|---|---|---|---|",
    ]
    for a, b in zip(acc["learned"]["disparity"], acc["classical"]["disparity"]):
        rng = f"[{a['lo']:g}, {a['hi']:g})"
        lines.append(f"| {rng} | {a['n']} | {a['abs']:.3f} | {_fmt(a['bias'])} | {b['n']} | {b['abs']:.3f} | {_fmt(b['bias'])} |")
    if pnp is not None:
        lines += ["", "Frame-to-frame RANSAC-PnP on the grid, chained: ATE (m, 7-DoF)", "", "| stereo | temporal | ATE (m) | scale | failed steps |", "|---|---|---|---|---|"]
        for r in pnp:
            lines.append(f"| {r['stereo']} | {r['temporal']} | {r['ate']:.4f} | {r['scale']:.3f} | {r['failed']} |")
    return "\n".join(lines)


@script
def main(argv: list[str] | None = None) -> int:
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("sequence", help="a sequence folder with ground-truth poses")
    p.add_argument("--height", type=int, default=96)
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--weights", default=None, help="network weights (.eqx; default: the shipped ones)")
    p.add_argument("--iters", type=int, default=6, help="update iterations of the network from zero flow")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--reference-from", default=None, help="the clear folder a weather version was made from (the reference depth's images)")
    p.add_argument("--no-pnp", action="store_true", help="only the accuracy tables")
    a = p.parse_args(argv)
    if a.iters < 1:
        p.error(f"--iters must be >= 1, got {a.iters}")
    src = Sources(a.sequence, a.height, a.width, a.max_frames, a.weights, a.iters, a.reference_from)
    fields = list(src.pairs())
    print(report(accuracy(src, fields), None if a.no_pnp else pnp_table(src, fields), src))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
