"""``jaxloc blur SEQ_DIR``: per-frame Haar-wavelet blur extent of a sequence.

Writes ``frame,time,blur_extent,per`` rows (CSV, written atomically) and prints the
sequence mean blur extent as the last line of stdout (Tong et al. 2004; see
:mod:`jaxloc.image._blur_index`). Frames are scored at the sequence's native
resolution unless ``--size`` / ``--scale`` asks otherwise (the index depends on it).
"""

from __future__ import annotations

import argparse
import io
import math

import numpy as np

from jaxloc.errors import JaxlocError


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "blur",
        help="Haar-wavelet blur extent of every frame of a sequence",
        description="Score each frame with the blur index of Tong et al. (2004): BlurExtent (0 sharp .. 1 "
        "blurred) and Per (fraction of sharp edge structures). Writes a CSV and prints the mean "
        "BlurExtent last.",
    )
    p.add_argument("seq_dir", metavar="SEQ_DIR", help="KITTI-layout folder, RobotCar traversal or EuRoC sequence")
    p.add_argument("--out", metavar="CSV", default=None, help="per-frame CSV (frame,time,blur_extent,per)")
    p.add_argument("--stride", type=int, default=1, help="score every STRIDE-th frame (default 1)")
    p.add_argument("--start", type=int, default=0, help="first frame (default 0)")
    p.add_argument("--max-frames", type=int, default=None, help="at most this many frames")
    p.add_argument("--camera", choices=("left", "right"), default="left", help="which camera to score")
    p.add_argument("--size", type=int, nargs=2, metavar=("H", "W"), default=None, help="score at this resolution")
    p.add_argument("--scale", type=float, default=None, help="score at this factor of the native resolution")
    p.add_argument("--threshold", type=float, default=None, help="edge threshold on the 0..255 scale (default 35)")


def _fmt(x: float) -> str:
    return "nan" if not math.isfinite(x) else f"{x:.6f}"


def run(args: argparse.Namespace) -> int:
    from jaxloc.data import open_sequence
    from jaxloc.image import BLUR_THRESHOLD, blur_index_frames, mean_blur_extent
    from jaxloc.io import atomic_write_text

    seq = open_sequence(
        args.seq_dir,
        start=args.start,
        stride=args.stride,
        max_frames=args.max_frames,
        size=tuple(args.size) if args.size else None,
        scale=args.scale,
    )
    if len(seq) == 0:
        raise JaxlocError(args.seq_dir, "no frames selected")
    if seq.height < 16 or seq.width < 16:
        raise JaxlocError(args.seq_dir, f"frames of {seq.height}x{seq.width} are too small for the blur index (>= 16x16)")
    threshold = BLUR_THRESHOLD if args.threshold is None else float(args.threshold)
    if not threshold > 0:
        raise JaxlocError("--threshold", f"must be positive, got {args.threshold}")
    cam = 0 if args.camera == "left" else 1
    index = blur_index_frames((seq.frame(i)[cam] for i in range(len(seq))), threshold=threshold)
    be = np.asarray(index.blur_extent, dtype=np.float64)
    per = np.asarray(index.per, dtype=np.float64)
    rows = [(int(seq.indices[i]), float(seq.times[i]), float(be[i]), float(per[i])) for i in range(len(seq))]
    mean = mean_blur_extent(be)
    if args.out is not None:
        buf = io.StringIO()
        buf.write("frame,time,blur_extent,per\n")
        for frame, t, b, p in rows:
            buf.write(f"{frame},{t:.6f},{_fmt(b)},{_fmt(p)}\n")
        atomic_write_text(args.out, buf.getvalue())
    undefined = int(np.sum(~np.isfinite(be)))
    print(
        f"frames: {len(rows)}  camera: {args.camera}  size: {seq.height}x{seq.width}  threshold: {threshold:g}"
        "  (last line: mean blur extent)"
    )
    if undefined:
        print(f"frames without Roof/G-step edges (blur extent undefined, skipped in the mean): {undefined}")
    if args.out is not None:
        print(f"per-frame values: {args.out}")
    print(_fmt(mean))  # the mean blur extent, alone on the last line (for scripts)
    return 0
