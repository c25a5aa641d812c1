"""``jaxloc gt SEQ_DIR --out gt.tum``: a sequence's ground truth as a TUM file.

The poses are those ``jaxloc run`` scores against (``jaxloc ate`` reads them too): the
left camera's T_world_cam at every frame's timestamp, the first frame at the origin, for
every layout ``jaxloc info`` opens (KITTI, RobotCar, EuRoC). TUM is what evo and most
SLAM tools read, e.g. ``evo_ape tum gt.tum run/trajectory.tum -as``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import warnings

from jaxloc.errors import JaxlocError


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "gt",
        help="write a sequence's ground truth as TUM (t tx ty tz qx qy qz qw)",
        description=__doc__.split("\n\n", 1)[1],
    )
    p.add_argument("seq_dir", metavar="SEQ_DIR", help="KITTI-layout folder, RobotCar traversal or EuRoC sequence")
    p.add_argument("--out", required=True, help="TUM file to write")
    p.add_argument("--models-dir", default=None, help="RobotCar: the SDK's camera models folder")


def sequence_options(args) -> dict:
    """Loader options of the commands that open a sequence for its ground truth."""
    return {} if getattr(args, "models_dir", None) is None else {"models_dir": args.models_dir}


def print_warnings(caught) -> None:
    from jaxloc.data import SequenceWarning

    for w in caught:
        if issubclass(w.category, SequenceWarning):
            print(f"jaxloc: warning: {w.message}", file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


def run(args: argparse.Namespace) -> int:
    from jaxloc.data import SequenceWarning, sequence_ground_truth, write_tum

    out = pathlib.Path(args.out)
    if out.is_dir():
        raise JaxlocError(out, "is a directory (--out is the TUM file to write)")
    if out.parent.exists() and not out.parent.is_dir():
        raise JaxlocError(out, f"{out.parent} is not a directory")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", SequenceWarning)
        gt = sequence_ground_truth(args.seq_dir, **sequence_options(args))
    print_warnings(caught)
    try:
        write_tum(out, gt)
    except OSError as e:
        raise JaxlocError(out, f"cannot write: {e.strerror or e}") from None
    print(f"wrote {out}: {len(gt)} poses, path length {gt.path_length():.3f} m", file=sys.stderr)
    return 0
