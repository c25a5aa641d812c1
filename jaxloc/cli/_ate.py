"""``jaxloc ate GT EST``: absolute trajectory error, as the paper reports it.

GT is a sequence directory of any layout ``jaxloc info`` opens (KITTI ``poses.txt`` +
``times.txt``, an EuRoC ``mav0`` or its parent, a RobotCar traversal: its ground truth at
the frames), a TUM file, a KITTI poses file (with ``times.txt`` next to it) or an EuRoC
CSV; EST is a TUM file (or any of those). The estimate is paired with GT by timestamp,
aligned (Sim3 by default) and the RMSE of the position error is printed, in metres, as
the last line on stdout; a human-readable summary goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from jaxloc.data import read_trajectory, write_tum
from jaxloc.io import atomic_write_text
from jaxloc.metrics import ALIGN_KINDS, ate, rpe


def _seconds(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {s!r}") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"expected a finite number of seconds >= 0, got {s!r}")
    return v


def _offset(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {s!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number of seconds, got {s!r}")
    return v


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "ate",
        help="absolute trajectory error (m) of an estimate against ground truth",
        description=__doc__.split("\n\n", 1)[1],
    )
    p.add_argument("gt", metavar="GT", help="ground truth: sequence dir, TUM, KITTI poses or EuRoC CSV")
    p.add_argument("est", metavar="EST", help="estimate: TUM file (t tx ty tz qx qy qz qw)")
    p.add_argument(
        "--align",
        choices=ALIGN_KINDS,
        default="sim3",
        help="alignment of EST to GT before measuring: sim3 = 7 DoF Umeyama (default), se3, none",
    )
    p.add_argument(
        "--2d",
        dest="two_d",
        action="store_true",
        help="error on the ground plane (x-z; drop the camera's down axis y after aligning in 3-D)",
    )
    p.add_argument("--max-diff", type=_seconds, default=0.01, metavar="S", help="max time difference to pair poses (s, default 0.01)")
    p.add_argument("--offset", type=_offset, default=0.0, metavar="S", help="time offset added to EST (s, default 0)")
    p.add_argument("--json", metavar="FILE", help="also write the statistics (ATE and RPE) as JSON")
    p.add_argument("--save-aligned", metavar="FILE", help="write the paired, aligned estimate as TUM")
    p.add_argument("--models-dir", default=None, help="RobotCar GT folder: the SDK's camera models folder")


def run(args: argparse.Namespace) -> int:
    import warnings

    from jaxloc.cli._gt import print_warnings, sequence_options
    from jaxloc.data import SequenceWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", SequenceWarning)
        gt = read_trajectory(args.gt, **sequence_options(args))
        est = read_trajectory(args.est, **sequence_options(args))
    print_warnings(caught)
    res = ate(gt, est, args.align, args.two_d, max_diff=args.max_diff, offset=args.offset)
    kind = "2-D (x-z)" if args.two_d else "3-D"
    scale = f", scale {res.alignment.scale:.6g}" if args.align == "sim3" else ""
    print(
        f"ATE {kind} after {args.align} alignment: rmse {res.rmse:.6f} m, mean {res.mean:.6f}, "
        f"median {res.median:.6f}, max {res.max:.6f} over {res.n} of {len(est)} poses "
        f"(GT path {res.gt.path_length():.2f} m{scale})",
        file=sys.stderr,
    )
    if args.json:
        out = {"ate": res.as_dict(), "gt": str(args.gt), "est": str(args.est), "max_diff_s": args.max_diff}
        if res.n >= 2:
            out["rpe"] = rpe(gt, est, max_diff=args.max_diff, offset=args.offset).as_dict()
        atomic_write_text(args.json, json.dumps(out, indent=2) + "\n")
    if args.save_aligned:
        write_tum(args.save_aligned, res.est_aligned)
    print(f"{res.rmse:.6f}")
    return 0
