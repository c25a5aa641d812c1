"""``jaxloc weather SEQ_DIR --preset P --seed N --out DIR``: rain on a recorded sequence.

Applies the project's weather models (:func:`jaxloc.image.corrupt_stereo`) to every
frame of any sequence jaxloc opens, at its native resolution, and writes a new sequence
in jaxloc's layout: the same rig, timestamps and ground truth, ``route.geojson`` copied,
``meta.json`` extended by the preset, the seed and the source. Both cameras are corrupted
consistently: lens drops are fixed per camera and drift with time (the windscreen),
streaks and sensor noise are fresh per frame, fog thickens with the depth OpenCV SGBM
measures on the pair (holes and sky: the farthest measured depth). Deterministic in
(preset, seed); refuses to write into a folder that is not empty.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import sys

import numpy as np

# Fog depth of pixels without a checked disparity (sky, holes): the farthest measured
# depth, capped, since an unmatched pixel is mostly sky or far texture-less façade.
_MAX_FOG_DEPTH_M = 80.0


def add_parser(subparsers) -> None:
    from jaxloc.synth import preset_names

    p = subparsers.add_parser(
        "weather",
        help="apply a weather preset (rain, night rain, fog...) to a recorded sequence",
        description="Write a copy of a stereo sequence with the project's weather models applied to both "
        "cameras (drops fixed on the lens, streaks and noise per frame, depth-dependent fog).",
    )
    p.add_argument("seq_dir", metavar="SEQ_DIR", help="KITTI-layout folder, RobotCar traversal or EuRoC sequence")
    p.add_argument("--preset", required=True, choices=preset_names(), help="weather preset")
    p.add_argument("--seed", type=int, default=1, help="weather seed (default 1): same seed, same drops")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (must not exist or be empty)")
    p.add_argument("--max-frames", type=int, default=None, help="at most this many frames")


def _fog_depth(left: np.ndarray, right: np.ndarray, fx: float, baseline: float) -> np.ndarray:
    """Depth for the fog model: SGBM where checked; elsewhere the normalised-convolution
    fill of the checked depths (so the unmatched band at the left border, where the
    right camera does not see, gets its neighbours' depth, not a fog wall), and the
    farthest measured depth where nothing is near (sky)."""
    import cv2

    from jaxloc.classical import stereo_disparity

    disp, ok = stereo_disparity(left, right)
    depth = np.where(ok, np.minimum(fx * baseline / np.maximum(disp, 1e-3), _MAX_FOG_DEPTH_M), 0.0).astype(np.float32)
    far = min(float(depth.max()) if ok.any() else _MAX_FOG_DEPTH_M, _MAX_FOG_DEPTH_M)
    sigma = 0.03 * max(left.shape)
    num = cv2.GaussianBlur(depth, (0, 0), sigma)
    den = cv2.GaussianBlur(ok.astype(np.float32), (0, 0), sigma)
    fill = np.where(den > 0.05, num / np.maximum(den, 1e-6), far)
    return np.where(ok, depth, fill).astype(np.float32)


def run(args: argparse.Namespace) -> int:
    import jax.numpy as jnp

    from jaxloc.data import SequenceWriter, open_sequence
    from jaxloc.synth import apply_weather, preset_config

    from jaxloc.io import check_output_dir

    out = pathlib.Path(args.out)
    check_output_dir(out, reuse=False, flags="")  # a weather copy is never written over
    cfg = preset_config(args.preset)
    seq = open_sequence(args.seq_dir, max_frames=args.max_frames)
    fx, b = float(seq.rig.cam.fx), float(seq.rig.baseline)
    meta = dict(seq.meta or {})
    meta.update({"weather": {"preset": args.preset, "seed": int(args.seed), "source": str(seq.path)}})
    poses = seq.poses
    with SequenceWriter(out, seq.rig, meta=meta) as w:
        for k in range(len(seq)):
            left, right = seq.frame(k)
            depth = _fog_depth(left, right, fx, b)
            l2, r2 = apply_weather(
                cfg, args.seed, np.array([k]), np.array([seq.times[k] - seq.times[0]]), jnp.asarray(left[None]),
                jnp.asarray(right[None]), np.zeros(1, np.float32), jnp.asarray(depth[None]),
            )  # fmt: skip
            pose = None if poses is None else poses[k]
            w.add(np.asarray(l2[0]), np.asarray(r2[0]), float(seq.times[k]), pose)
    route = seq.route_path
    if route is not None and pathlib.Path(route).is_file():
        shutil.copyfile(route, out / pathlib.Path(route).name)
    print(f"jaxloc weather: {len(seq)} frames of {seq.path} in {args.preset} (seed {args.seed}) -> {out}", file=sys.stderr)
    print(json.dumps({"frames": len(seq), "preset": args.preset, "seed": int(args.seed), "out": str(out)}))
    return 0
