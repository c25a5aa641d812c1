"""A clip bank from real, unlabeled stereo video, labelled by classical teachers.

    .venv/bin/python train/make_real_bank.py runs/real96 ../shared/data/kitti_raw_0926_0001 \
        ../shared/data/kitti_raw_0926_extract --height 96 --width 320

Each sequence is tracked by the project's ORB-VO at native resolution (its poses are the
clips' ``T_world_cam``; on KITTI it drifts 0.14 m over 60 m, so within an 8-frame clip
the relative poses are accurate to centimetres). Each frame's depth is OpenCV SGBM at
native resolution, left–right checked (:func:`jaxloc.classical.stereo_disparity`), and
resized to the working resolution. A pixel keeps its depth only where it is also
*static and right*: where DIS flow to the next frame is forward–backward consistent, the
flow that the depth and the ORB pose induce must agree with it to `--static-tol` px
(moving cars, wrong depth and occlusion edges fail this). Pixels DIS cannot check keep
their depth. The clips are written in the format of :func:`jaxloc.synth.render_bank`,
so :class:`jaxloc.synth.ClipBank` draws stereo and temporal pairs (labels induced by
depth and pose, with the occlusion test) and BA windows from them, weather on the fly.

These labels are only as good as SGBM and ORB-VO; that is the point: the network
learns real textures, real exposure and real rain-free geometry from its teachers, and
the losses through BA and the confidence learn to discount where they disagree.
Evaluation clips (``kitti_clip``) must never be given to this script.
"""

from __future__ import annotations

import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc.baselines import OrbVoConfig, open_for_orb, run_orb_vo
from jaxloc.classical import ClassicalConfig, dense_flow, stereo_disparity
from jaxloc.cli import Parser, script
from jaxloc.data import open_sequence
from jaxloc.errors import JaxlocError
from jaxloc.geometry import induced_flow, se3_from_matrix
from jaxloc.slam import invdepth_at
from jaxloc.synth import write_clip


def _depths(seq_native, seq_work, cfg: ClassicalConfig) -> tuple[np.ndarray, np.ndarray]:
    """(n, H, W) inverse depth (1/m) at the working size and its validity, from native SGBM."""
    n = len(seq_work)
    H, W = seq_work.height, seq_work.width
    fb_native = float(seq_native.rig.cam.fx) * float(seq_native.rig.baseline)
    inv = np.zeros((n, H, W), np.float32)
    for k in range(n):
        disp, valid = stereo_disparity(*seq_native.frame(k), cfg)
        depth = np.where(valid, fb_native / np.maximum(disp, 1e-6), 0.0)
        inv[k] = invdepth_at(depth, H, W)  # 0 unless every native pixel of the cell has a checked disparity
    return inv, inv > 0


def _static_check(seq_work, inv, ok, poses, tol_px: float, cfg: ClassicalConfig) -> np.ndarray:
    """Drop depth where the depth+pose flow to the next frame disagrees with checked DIS flow."""
    n = len(inv)
    cam = seq_work.rig.cam
    T = se3_from_matrix(jnp.asarray(poses, jnp.float32))
    out = ok.copy()
    for k in range(n):
        j = k + 1 if k + 1 < n else k - 1
        flow, fb_ok = dense_flow(seq_work.frame(k)[0], seq_work.frame(j)[0], cfg)
        rigid, _ = induced_flow(cam, jax.tree.map(lambda x: x[k], T), jax.tree.map(lambda x: x[j], T), jnp.asarray(inv[k]))
        err = np.linalg.norm(np.asarray(rigid) - flow, axis=-1)
        out[k] &= ~(fb_ok & (err > tol_px))
    return out


@script
def main(argv: list[str] | None = None) -> None:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("sequences", nargs="+")
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--frames", type=int, default=8, help="frames per clip")
    ap.add_argument("--step", type=int, default=4, help="first frames of successive clips are this far apart")
    ap.add_argument("--static-tol", type=float, default=1.5, help="px at the working size")
    a = ap.parse_args(argv)
    root = pathlib.Path(a.out)
    root.mkdir(parents=True, exist_ok=True)
    cfg = ClassicalConfig()
    k_clip = 0
    for path in a.sequences:
        native = open_sequence(path)
        work = open_sequence(path, size=(a.height, a.width))
        orb = run_orb_vo(open_for_orb(path, OrbVoConfig()))
        if orb.tracking_failed or len(orb.frame_index) != len(work):
            raise JaxlocError(path, f"ORB-VO tracked {len(orb.frame_index)} of {len(work)} frames; split the sequence")
        poses = orb.poses
        inv, ok = _depths(native, work, cfg)
        ok = _static_check(work, inv, ok, poses, a.static_tol, cfg)
        cam = work.rig.cam
        intr = np.array([float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy)], np.float32)
        for s in range(0, len(work) - a.frames + 1, a.step):
            idx = np.arange(s, s + a.frames)
            imgs = np.stack([np.stack(work.frame(int(i))) for i in idx])  # (F, 2, H, W)
            write_clip(
                root, k_clip, images=imgs, T_world_cam=poses[idx].astype(np.float32), invdepth=inv[idx],
                valid=ok[idx], intrinsics=intr, baseline=float(work.rig.baseline),
                dynamic_id=np.full(inv[idx].shape, -1, np.int8), T_world_obj=np.tile(np.eye(4, dtype=np.float32), (a.frames, 1, 1, 1)),
                times=(work.times[idx] - work.times[idx[0]]).astype(np.float32), frame_index=idx.astype(np.int32),
                facing=np.zeros(a.frames, np.float32),
            )  # fmt: skip
            k_clip += 1
        print(f"{path}: {len(work)} frames, {ok.mean():.2f} of pixels with depth, clips so far {k_clip}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
