"""``jaxloc info SEQ_DIR``: what a sequence folder holds (format, frames, rig, GT)."""

from __future__ import annotations

import argparse
import json
import sys
import warnings

import numpy as np

from jaxloc.data import FORMATS, SequenceWarning, open_sequence


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "info",
        help="describe a stereo sequence folder",
        description="Print a stereo sequence's format, frame count, resolution, intrinsics, baseline, "
        "duration and ground-truth path length.",
    )
    p.add_argument("seq_dir", metavar="SEQ_DIR", help="KITTI-layout folder, RobotCar traversal, EuRoC sequence or ROS bag")
    p.add_argument("--format", choices=FORMATS, default=None, help="force a loader instead of detecting it")
    p.add_argument("--start", type=int, default=0, help="first frame (default 0)")
    p.add_argument("--stride", type=int, default=1, help="use every STRIDE-th frame")
    p.add_argument("--max-frames", type=int, default=None, help="at most this many frames")
    p.add_argument("--size", type=int, nargs=2, metavar=("H", "W"), default=None, help="working resolution")
    p.add_argument("--scale", type=float, default=None, help="working resolution as a factor of the native one")
    p.add_argument("--multiple-of", type=int, default=1, help="crop the working size to a multiple of this")
    p.add_argument("--models-dir", default=None, help="RobotCar: the SDK's camera models folder")
    from jaxloc.cli._bag import add_bag_arguments

    add_bag_arguments(p)
    p.add_argument("--check", action="store_true", help="decode every frame (finds corrupt or missing images)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")


def run(args: argparse.Namespace) -> int:
    # Loader warnings (skipped frames, no LUT) become "jaxloc: warning:" lines after the
    # report; on an error only the one error line is printed.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", SequenceWarning)
        code = _run(args)
    for w in caught:
        if issubclass(w.category, SequenceWarning):
            print(f"jaxloc: warning: {w.message}", file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return code


def _run(args: argparse.Namespace) -> int:
    from jaxloc.cli._bag import bag_options

    options = bag_options(args, args.format)
    if args.models_dir is not None:
        options["models_dir"] = args.models_dir
    seq = open_sequence(
        args.seq_dir,
        format=args.format,
        start=args.start,
        stride=args.stride,
        max_frames=args.max_frames,
        size=tuple(args.size) if args.size else None,
        scale=args.scale,
        multiple_of=args.multiple_of,
        **options,
    )
    if args.check:
        for i in range(len(seq)):
            seq.frame(i)
    cam = seq.rig.cam
    fx, fy, cx, cy, b = (float(np.asarray(v)) for v in (cam.fx, cam.fy, cam.cx, cam.cy, seq.rig.baseline))
    gt_len = seq.gt_path_length()
    info = {
        "path": str(seq.path),
        "format": seq.format,
        "frames": len(seq),
        "width": seq.width,
        "height": seq.height,
        "native_width": seq.native_rig.width,
        "native_height": seq.native_rig.height,
        "fx": fx,
        "fy": fy,
        "cx": cx,
        "cy": cy,
        "baseline_m": b,
        "duration_s": seq.duration,
        "fps": (len(seq) - 1) / seq.duration if seq.duration > 0 else None,
        "gt": str(seq.gt_path) if seq.has_gt else None,
        "gt_path_length_m": gt_len,
        "route": str(seq.route_path) if seq.route_path else None,
        "meta": seq.meta,
        "notes": list(seq.notes),
        "checked": bool(args.check),
    }
    if args.json:
        print(json.dumps(info, indent=2, sort_keys=True))
        return 0
    native = ""
    if (seq.width, seq.height) != (seq.native_rig.width, seq.native_rig.height):
        native = f" (native {seq.native_rig.width}x{seq.native_rig.height})"
    lines = [
        ("path", info["path"]),
        ("format", seq.format),
        ("frames", f"{len(seq)}" + (f" (from frame {args.start}, stride {args.stride})" if args.start or args.stride > 1 else "")),
        ("resolution", f"{seq.width}x{seq.height}{native}"),
        ("fx fy", f"{fx:.3f} {fy:.3f} px"),
        ("cx cy", f"{cx:.3f} {cy:.3f} px"),
        ("baseline", f"{b:.3f} m"),
        ("duration", f"{seq.duration:.3f} s" + (f" ({info['fps']:.2f} Hz)" if info["fps"] else "")),
        ("gt", f"{seq.gt_path.name}, path length {gt_len:.3f} m" if seq.has_gt else "none"),
        ("route", seq.route_path.name if seq.route_path else "none"),
    ]
    lines += [("note", n) for n in seq.notes]
    if args.check:
        lines.append(("check", f"all {len(seq)} frames decoded"))
    w = max(len(k) for k, _ in lines)
    sys.stdout.write("".join(f"{k:<{w}}  {v}\n" for k, v in lines))
    return 0
