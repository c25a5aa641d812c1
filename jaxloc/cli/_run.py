"""``jaxloc run SEQ_DIR --config METHOD.yaml``: localize one sequence.

The contract: docs/design.md, "Command-line contract"; outputs: docs/formats.md, "Run folder".
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import warnings

import numpy as np


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "run",
        help="run a localization method on a stereo sequence",
        description="Run a method (configs/mds*.yaml) on a sequence; writes trajectory.tum, frames.csv, "
        "metrics.json, trajectory.png (and trajectory.geojson with a route) to --out.",
    )
    p.add_argument("seq_dir", metavar="SEQ_DIR", help="sequence folder (KITTI layout, RobotCar, EuRoC) or ROS bag")
    p.add_argument("--config", required=True, help="method YAML, e.g. configs/mds_cgrp_h.yaml")
    p.add_argument("--route", default=None, help="route file (GeoJSON, GPX, OSRM JSON, CSV); default: the sequence's")
    p.add_argument("--route-fallback", action="store_true", help="a route that does not fit: warn and run as MDS")
    p.add_argument("--start-latlon", default=None, metavar="LAT,LON", help="geo-position of the start")
    p.add_argument("--out", default=None, help="output folder (default runs/<sequence>/<config name>); must be empty or new")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty --out, replacing its run files")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config value")
    p.add_argument("--start", type=int, default=0, help="first frame")
    p.add_argument("--stride", type=int, default=1, help="use every STRIDE-th frame")
    p.add_argument("--max-frames", type=int, default=None, help="at most this many frames")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--rerun", default=None, metavar="FILE.rrd", help="log the run to a Rerun recording (jaxloc[viz])")
    p.add_argument("--rerun-spawn", action="store_true", help="log the run to a Rerun viewer started for it")
    from jaxloc.cli._bag import add_bag_arguments

    add_bag_arguments(p)


def _latlon(text: str):
    from jaxloc.errors import JaxlocError

    try:
        lat, lon = (float(v) for v in text.split(","))
    except ValueError:
        raise JaxlocError("--start-latlon", f"expected LAT,LON in degrees, got {text!r}") from None
    return lat, lon


def run(args: argparse.Namespace) -> int:
    from jaxloc.cli._bag import bag_options
    from jaxloc.data import SequenceWarning
    from jaxloc.io import check_output_dir
    from jaxloc.slam import load_method_config
    from jaxloc.slam import PARTIAL_NAME, open_for_method, resolve_route, run_method

    out = pathlib.Path(args.out) if args.out else pathlib.Path("runs") / pathlib.Path(args.seq_dir).resolve().name / pathlib.Path(args.config).stem
    # before anything is computed; what an interrupted run left may be overwritten
    check_output_dir(out, reuse=args.overwrite, leftovers=(PARTIAL_NAME,))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", SequenceWarning)
        warnings.simplefilter("always", UserWarning)
        cfg = load_method_config(args.config, args.set)
        seq = open_for_method(
            args.seq_dir, cfg, start=args.start, stride=args.stride, max_frames=args.max_frames, **bag_options(args)
        )
        start = _latlon(args.start_latlon) if args.start_latlon else None
        loaded = resolve_route(seq, cfg, args.route, args.route_fallback, start)
        if args.route is not None and not cfg.uses_route:
            from jaxloc.grp import read_route_latlon

            read_route_latlon(args.route)  # a route asked for is read, so a bad file is an error here too
            warnings.warn(f"{args.route}: the config uses no route (GRP anticipation and the route prior are off); "
                          "the route is not used", UserWarning, stacklevel=1)  # fmt: skip
    for w in caught:
        print(f"jaxloc: warning: {w.message}", file=sys.stderr)
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=len(seq), unit="frame", desc=cfg.name, file=sys.stderr, dynamic_ncols=True)

    def progress(n):
        if bar is not None:
            bar.update(n - bar.n)

    viewer = None
    if args.rerun or args.rerun_spawn:
        from jaxloc.viz import RerunLog

        if args.rerun and not args.rerun.endswith(".rrd"):
            from jaxloc.errors import JaxlocError

            raise JaxlocError(args.rerun, "a Rerun recording file must end in .rrd")
        route_xz = None if loaded is None else np.asarray(loaded.route.points)[: int(loaded.route.count)]
        name = f"{cfg.name} on {pathlib.Path(args.seq_dir).name}"
        viewer = RerunLog(seq, path=args.rerun, spawn=args.rerun_spawn, route_xz=route_xz, name=name)
    try:
        metrics = run_method(seq, cfg, out, loaded, config_path=args.config, progress=progress, viewer=viewer)
    except BaseException:
        if viewer is not None:
            viewer.close(complete=False)  # what was logged stays in FILE.rrd.partial
        raise
    finally:
        if bar is not None:  # closed before an error is printed, so the error is the last line
            bar.close()
    if viewer is not None:
        viewer.close()
    summary = {k: metrics[k] for k in ("method", "frames", "keyframes", "ms_per_frame", "compile_s") if k in metrics}
    for k in ("ate_m", "ate_2d_m", "rpe_m"):
        if k in metrics:
            summary[k] = metrics[k]
    print(json.dumps(summary))
    print(f"wrote {out}", file=sys.stderr)
    failed, frames = metrics["failures"], metrics["frames"]
    if 2 * failed > frames:
        from jaxloc.cli.main import EXIT_MOSTLY_FAILED

        print(f"jaxloc: warning: {out}: {failed} of {frames} frames failed (bad input or tracking lost); "
              "their poses are the motion model's", file=sys.stderr)  # fmt: skip
        return EXIT_MOSTLY_FAILED
    return 0
