"""``jaxloc sweep SEQ_DIR... --config M.yaml --grid KEY=V1,V2,... --out DIR``: a grid over
heuristic / GRP parameters, the configs of a batch over one reading of each sequence."""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

from jaxloc.errors import JaxlocError


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep",
        help="grid sweep over heuristic/GRP/frontend parameters : sweep.csv, heatmap.png, best.yaml",
        description="Evaluate every grid point of --grid on every sequence, the configs of a batch over one "
        "reading of the sequence. Sweepable keys: every number the scanned step reads (the config's param "
        "fields), e.g. confidence bounds, threshold bounds, fixed_threshold, turn_angle_deg (infeasible angle), "
        "curvature_threshold, curvature_baseline_m, max_route_jump_m, cgrp_factor, frontend.cull_threshold "
        "(see jaxloc.evaluate.SWEEP_KEYS).",
    )
    p.add_argument("seq_dirs", metavar="SEQ_DIR", nargs="+")
    p.add_argument("--config", required=True, help="the method to tune, e.g. configs/mds_cgrp_h.yaml")
    p.add_argument("--grid", nargs="+", required=True, metavar="KEY=V1,V2,...", help="grid axes")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config value")
    p.add_argument("--max-frames", type=int, default=None, help="at most this many frames per sequence")
    p.add_argument("--batch", type=int, default=16, help="configs per vmapped scan (default 16)")
    p.add_argument("--ray", default=None, metavar="ADDRESS", help="spread batches over a Ray cluster (auto, host:port, local)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from jaxloc.evaluate import grid_configs, parse_grid, run_sweep, write_sweep_outputs
    from jaxloc.evaluate import unique_names
    from jaxloc.slam import load_method_config

    from jaxloc.io import check_output_dir

    check_output_dir(args.out, reuse=True)  # a file or a read-only folder fails now, not after the sweep
    grid = parse_grid(args.grid)
    if not pathlib.Path(args.config).is_file():
        raise JaxlocError(args.config, "no such method config")
    base = load_method_config(args.config, args.set)
    for s in args.seq_dirs:
        if not pathlib.Path(s).exists():
            raise JaxlocError(s, "no such sequence folder")
        if base.uses_route and not any((pathlib.Path(s) / f).is_file() for f in ("route.geojson", "route.gpx", "route.json")):
            raise JaxlocError(s, f"{base.name} uses the GRP but the sequence has no route file")
    if args.max_frames is not None and args.max_frames < 3:
        raise JaxlocError("--max-frames", f"must be at least 3, got {args.max_frames}")
    points, skipped = grid_configs(base, grid)
    for values, reason in skipped:
        print(f"jaxloc: warning: skipping grid point {dict(values)}: {reason}", file=sys.stderr)
    opts = {"max_frames": args.max_frames} if args.max_frames else {}
    names = unique_names(args.seq_dirs)
    rows = run_sweep(args.seq_dirs, names, points, batch=args.batch, ray_address=args.ray, show_progress=not args.no_progress, open_options=opts)
    summary = write_sweep_outputs(args.out, grid, points, skipped, rows, len(args.seq_dirs), base.name)
    print(json.dumps(summary["best"]))
    print(f"wrote {args.out}/sweep.csv, heatmap.png, best.yaml, summary.json", file=sys.stderr)
    return 0
