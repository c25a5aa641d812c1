"""``jaxloc synth OUT_DIR --preset NAME --frames N --seed S``: render a synthetic rainy drive."""

from __future__ import annotations

import argparse
import dataclasses
import sys

from jaxloc.errors import JaxlocError


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "synth",
        help="render a synthetic stereo drive through a procedural city (jaxloc sequence format)",
        description="Render a synthetic rainy drive: image_0/ image_1/ depth_0/ calib.txt times.txt poses.txt "
        "meta.json route.geojson route.gpx (byte-identical for the same arguments).",
    )
    p.add_argument("out_dir", metavar="OUT_DIR")
    p.add_argument("--preset", default="clear", help="weather preset (clear, light_rain, heavy_rain, night_rain, ...)")
    p.add_argument("--frames", type=int, default=200, help="number of stereo frames (default 200)")
    p.add_argument("--seed", type=int, default=0, help="city, route, traffic and weather seed")
    p.add_argument("--height", type=int, default=None, help="image height (default from the config: 192)")
    p.add_argument("--width", type=int, default=None, help="image width (default from the config: 640)")
    p.add_argument("--config", default=None, help="a configs/synth_*.yaml file")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config value, e.g. drive.fps=10")
    p.add_argument("--route-variant", choices=("main", "alt"), default="main", help="alt: another route in the same city")
    p.add_argument(
        "--route-source", choices=("centreline", "routed"), default="centreline",
        help="route.geojson: the drive's road centreline, or routed on map.osm from start to goal (jaxloc[osm])",
    )
    p.add_argument("--no-moving-objects", action="store_true", help="no lead or oncoming vehicles")
    p.add_argument("--preview", action="store_true", help="also write preview.png")
    p.add_argument("--overwrite", action="store_true", help="replace a sequence already in OUT_DIR")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from jaxloc.config import config_from_dict, load_config, with_overrides
    from jaxloc.synth import SynthConfig, write_synth_sequence

    if args.frames < 1:
        raise JaxlocError("--frames", f"must be at least 1, got {args.frames}")
    if args.seed < 0:
        raise JaxlocError("--seed", f"must be non-negative, got {args.seed}")
    cfg = load_config(SynthConfig, args.config) if args.config else config_from_dict(SynthConfig, {})
    over = list(args.set)
    if args.height is not None:
        over.append(f"camera.height={args.height}")
    if args.width is not None:
        over.append(f"camera.width={args.width}")
    if over:
        cfg = with_overrides(cfg, over)
    if args.no_moving_objects:
        cfg = dataclasses.replace(cfg, traffic=dataclasses.replace(cfg.traffic, moving_objects=False))
    out = write_synth_sequence(
        args.out_dir, cfg, args.preset, args.frames, args.seed, route_variant=args.route_variant, preview=args.preview,
        progress=not args.no_progress and sys.stderr.isatty(), overwrite=args.overwrite,
        route_source=args.route_source,
    )
    print(f"wrote {args.frames} frames to {out}")
    return 0
