"""``jaxloc route OSM_FILE --from LAT,LON --to LAT,LON [--via LAT,LON ...] --out FILE``."""

from __future__ import annotations

import argparse
import json
import sys


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "route",
        help="shortest drivable route on an OpenStreetMap extract",
        description="Route on an OSM XML extract (offline, osmnx + networkx): shortest path by length over "
        "drivable roads, one-way streets respected, each point snapped to its nearest road (at most 50 m). "
        "Writes GeoJSON or GPX that `jaxloc run --route` reads.",
    )
    p.add_argument("osm_file", metavar="OSM_FILE", help="OpenStreetMap XML extract (.osm)")
    p.add_argument("--from", dest="start", required=True, metavar="LAT,LON", help="start (degrees)")
    p.add_argument("--to", dest="goal", required=True, metavar="LAT,LON", help="goal (degrees)")
    p.add_argument("--via", action="append", default=[], metavar="LAT,LON", help="a point to pass, in order (repeatable)")
    p.add_argument("--out", required=True, help="route file: .geojson or .gpx")


def parse_latlon(text: str, flag: str) -> tuple[float, float]:
    """``"LAT,LON"`` in degrees; a :class:`JaxlocError` naming the flag otherwise."""
    from jaxloc.errors import JaxlocError

    try:
        lat, lon = (float(v) for v in text.split(","))
    except ValueError:
        raise JaxlocError(flag, f"expected LAT,LON in degrees, got {text!r}") from None
    if not (abs(lat) <= 90 and abs(lon) <= 180):
        raise JaxlocError(flag, f"{text!r} is not a WGS84 position (|lat| <= 90, |lon| <= 180)")
    return lat, lon


def run(args: argparse.Namespace) -> int:
    import pathlib

    from jaxloc.errors import JaxlocError

    try:
        from jaxloc.osm import load_drive_graph, route_on_graph, write_route
    except ModuleNotFoundError as e:
        raise JaxlocError(args.osm_file, f"routing needs {e.name}: pip install 'jaxloc[osm]'") from None

    out = pathlib.Path(args.out)
    if out.suffix.lower() not in (".geojson", ".json", ".gpx"):
        raise JaxlocError(out, "unknown route format: use .geojson or .gpx")
    pts = [parse_latlon(args.start, "--from")] + [parse_latlon(v, "--via") for v in args.via] + [parse_latlon(args.goal, "--to")]
    labels = ["--from"] + [f"--via {v}" for v in args.via] + ["--to"]
    graph = load_drive_graph(args.osm_file)
    r = route_on_graph(graph, pts, labels=labels)
    write_route(out, r)
    print(json.dumps({"points": int(len(r.latlon)), "length_m": round(r.length_m, 2), "snap_m": [round(float(d), 2) for d in r.snap_m]}))
    print(f"wrote {out}", file=sys.stderr)
    return 0
