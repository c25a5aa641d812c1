"""The synthetic city as an OpenStreetMap extract, and the drive's route routed on it.

``map.osm`` holds one OSM node per intersection and per interior vertex of a curved
road, and one two-way ``highway=residential`` way per road (its centreline), all
geo-referenced with the map frame's projection (:func:`jaxloc.synth.map_projection`),
so ``jaxloc route map.osm`` sees the streets the renderer drew.

:func:`routed_route` asks :func:`jaxloc.osm.route_on_graph` for the route a routing
service would return for the drive: from the vehicle's start to the goal (the end of
the exported centreline route, past the last frame). When the shortest path takes other
streets than the drive does, the drive's streets are passed as via points (one at the
middle of each road segment it uses, the first and last excepted), as a user asks a
router to go a given way. The result follows junction geometry and has no lane offset.
"""

from __future__ import annotations

import os

import numpy as np

from jaxloc.synth._city import City
from jaxloc.synth._config import GeoConfig
from jaxloc.synth._drive import Drive
from jaxloc.synth._route import lonlat_to_map, map_to_lonlat, route_centreline

__all__ = ["write_city_osm", "routed_route", "cross_track_m"]


def write_city_osm(path: str | os.PathLike, city: City, geo: GeoConfig) -> None:
    """Write `city`'s road network as ``.osm`` XML (module docstring), atomically."""
    from jaxloc.osm import OsmWay, write_osm_xml

    xy = [np.asarray(city.nodes, np.float64)]
    n = len(city.nodes)
    ways = []
    for e, (a, b) in enumerate(city.edges):
        inner = np.asarray(city.edge_points[e], np.float64)[1:-1]
        ids = list(range(n, n + len(inner)))
        xy.append(inner)
        n += len(inner)
        tags = {"highway": "residential", "oneway": "no", "lanes": "2", "name": f"Road {e}", "width": f"{2 * float(city.edge_road_half[e]):.1f}"}
        ways.append(OsmWay((int(a), *ids, int(b)), tags))
    lonlat = map_to_lonlat(np.concatenate(xy), geo)
    write_osm_xml(path, lonlat[:, ::-1], ways, generator="jaxloc synth")


def cross_track_m(points_xy: np.ndarray, polyline_xy: np.ndarray) -> np.ndarray:
    """(N,) distance (m) of each point to the nearest point of a polyline (V, 2)."""
    p = np.asarray(points_xy, np.float64)[:, None]
    a, b = polyline_xy[:-1][None], polyline_xy[1:][None]
    d = b - a
    t = np.clip(((p - a) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-12), 0, 1)
    return np.linalg.norm(p - (a + t[..., None] * d), axis=-1).min(1)


def routed_route(osm_path: str | os.PathLike, drive: Drive, geo: GeoConfig, follow_m: float) -> tuple[np.ndarray, int]:
    """((V, 2) lon/lat route, number of via points) routed on `osm_path` for `drive`.

    `follow_m`: largest distance (m) of the driven path from a route that follows it
    (the lane offset plus what the car's fillet cuts off at a corner); a plain start ->
    goal route farther than this from the drive is replaced by the via-point route.
    """
    from jaxloc.osm import load_drive_graph, route_on_graph

    graph = load_drive_graph(osm_path)
    goal_xy = route_centreline(drive)
    ends = map_to_lonlat(np.stack([drive.xy[0], goal_xy[-1]]), geo)[:, ::-1]
    r = route_on_graph(graph, ends)
    if cross_track_m(drive.xy, lonlat_to_map(r.latlon[:, ::-1], geo)).max() <= follow_m:
        return r.latlon[:, ::-1], 0
    seg = goal_xy[1:] - goal_xy[:-1]
    mids = (goal_xy[1:-2] + goal_xy[2:-1]) / 2 if len(goal_xy) > 3 else np.zeros((0, 2))
    mids = mids[np.linalg.norm(seg[1:-1], axis=1) > 1.0] if len(mids) else mids
    vias = map_to_lonlat(mids, geo)[:, ::-1] if len(mids) else np.zeros((0, 2))
    r = route_on_graph(graph, np.concatenate([ends[:1], vias, ends[1:]]))
    return r.latlon[:, ::-1], int(len(vias))
