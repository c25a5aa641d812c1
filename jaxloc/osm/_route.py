"""Shortest drivable route through waypoints on an OSM road graph, written as GeoJSON/GPX.

Like a routing service: each waypoint is snapped to the nearest point of the nearest
drivable segment (perpendicular foot, not the nearest OSM node), that segment is split
there (both directions of a two-way road, one of a one-way street), and consecutive
waypoints are joined by networkx's shortest path by length on the directed graph. The
route so starts and ends on the road next to the requested points and follows each
road's geometry vertex by vertex (junction corners, no lane offset).
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib

import networkx as nx
import numpy as np

from jaxloc.errors import JaxlocError
from jaxloc.grp import LocalProjection
from jaxloc.io import atomic_write_text
from jaxloc.osm._graph import DriveGraph

__all__ = ["OsmRoute", "route_on_graph", "write_route"]

# Farthest a waypoint may lie from a drivable road (m): a GNSS fix or a map click is
# within a few metres of its street; 50 m beyond means the wrong place or extract.
MAX_SNAP_M = 50.0


@dataclasses.dataclass(frozen=True)
class OsmRoute:
    """A routed polyline: `latlon` (M, 2) deg, `length_m` its WGS84 length, `snap_m` (P,)
    waypoint-to-road distances (m), `extract` the OSM file."""

    latlon: np.ndarray
    length_m: float
    snap_m: np.ndarray
    extract: pathlib.Path


def _snap(G: nx.MultiDiGraph, xy: dict, p: np.ndarray):
    """Nearest directed edge to local point `p`: ((u, v, k), foot (2,), fraction t, distance m)."""
    edges = list(G.edges(keys=True))
    A = np.array([xy[u] for u, _, _ in edges])
    B = np.array([xy[v] for _, v, _ in edges])
    d = B - A
    L2 = np.maximum((d * d).sum(1), 1e-18)
    t = np.clip(((p - A) * d).sum(1) / L2, 0.0, 1.0)
    foot = A + t[:, None] * d
    dist = np.linalg.norm(p - foot, axis=1)
    i = int(np.argmin(dist))
    return edges[i], foot[i], float(t[i]), float(dist[i])


def _split(G: nx.MultiDiGraph, xy: dict, edge, foot: np.ndarray, t: float, name) -> object:
    """Insert node `name` at `foot` on `edge` (and on its reverse twin); returns the node
    to route from/to (an end node when the foot is at one)."""
    u, v, k = edge
    if t <= 1e-9:
        return u
    if t >= 1 - 1e-9:
        return v
    data = dict(G.edges[u, v, k])
    twins = [(v, u, kk) for kk, d in (G.get_edge_data(v, u) or {}).items() if d.get("osmid") == data.get("osmid")]
    G.add_node(name)
    xy[name] = foot
    for (a, b, kk), frac in [((u, v, k), t)] + [(e, 1.0 - t) for e in twins]:
        d = dict(G.edges[a, b, kk])
        L = float(d.get("length", np.linalg.norm(xy[b] - xy[a])))
        G.remove_edge(a, b, kk)
        G.add_edge(a, name, **{**d, "length": frac * L})
        G.add_edge(name, b, **{**d, "length": (1.0 - frac) * L})
    return name


def route_on_graph(drive: DriveGraph, waypoints_latlon, max_snap_m: float = MAX_SNAP_M, labels=None) -> OsmRoute:
    """The shortest drivable route through `waypoints_latlon` ((P, 2) deg, P >= 2: start,
    vias, goal), see the module docstring.

    `labels` name the waypoints in errors (default ``--from``, ``--via``, ``--to``).
    Raises :class:`JaxlocError` (naming the extract) for a waypoint farther than
    `max_snap_m` from any drivable road and for a pair with no directed path.
    """
    pts = np.asarray(waypoints_latlon, np.float64).reshape(-1, 2)
    if len(pts) < 2:
        raise ValueError("a route needs a start and a goal")
    if labels is None:
        labels = ["--from"] + ["--via"] * (len(pts) - 2) + ["--to"]
    G = drive.graph.copy()
    proj = LocalProjection(*pts[0])
    ids = list(G.nodes)
    local = proj.to_local(np.array([[G.nodes[n]["y"], G.nodes[n]["x"]] for n in ids]))
    xy = dict(zip(ids, local))
    snapped, dists = [], []
    for i, (p, label) in enumerate(zip(proj.to_local(pts), labels)):
        edge, foot, t, dist = _snap(G, xy, p)
        if dist > max_snap_m:
            raise JaxlocError(
                drive.path,
                f"{label} {pts[i, 0]:.6f},{pts[i, 1]:.6f} is {dist:.0f} m from the nearest drivable road (at most {max_snap_m:g} m)",
            )
        snapped.append(_split(G, xy, edge, foot, t, ("jaxloc-waypoint", i)))
        dists.append(dist)
    nodes = [snapped[0]]
    for i in range(len(snapped) - 1):
        a, b = snapped[i], snapped[i + 1]
        if a == b:
            continue
        try:
            nodes += nx.shortest_path(G, a, b, weight="length")[1:]
        except nx.NetworkXNoPath:
            raise JaxlocError(
                drive.path, f"no drivable path from {labels[i]} to {labels[i + 1]} (one-way streets respected)"
            ) from None
    if len(nodes) < 2:
        raise JaxlocError(drive.path, "start and goal snap to the same point of the road: the route is empty")
    latlon = proj.to_latlon(np.array([xy[n] for n in nodes]))
    # Reported on the WGS84 ellipsoid: osmnx's edge lengths are great-circle on a sphere
    # (0.2 % short east-west at 49° N), good for ranking paths, not for the number.
    from pyproj import Geod

    length = float(Geod(ellps="WGS84").line_length(latlon[:, 1], latlon[:, 0]))
    return OsmRoute(latlon, length, np.asarray(dists), drive.path)


def write_route(path: str | os.PathLike, route: OsmRoute) -> None:
    """Write `route` as GeoJSON (a ``Feature`` with a ``LineString`` in ``[lon, lat]``)
    or GPX (one track), chosen by the suffix; atomically."""
    path = pathlib.Path(path)
    suffix = path.suffix.lower()
    if suffix in (".geojson", ".json"):
        feature = {
            "type": "Feature",
            "properties": {"source": "jaxloc route (OpenStreetMap shortest path)", "extract": route.extract.name, "length_m": round(route.length_m, 3)},
            "geometry": {"type": "LineString", "coordinates": [[float(lo), float(la)] for la, lo in route.latlon]},
        }
        atomic_write_text(path, json.dumps(feature) + "\n")
    elif suffix == ".gpx":
        import gpxpy.gpx

        gpx = gpxpy.gpx.GPX()
        track = gpxpy.gpx.GPXTrack(name=f"jaxloc route on {route.extract.name}")
        seg = gpxpy.gpx.GPXTrackSegment([gpxpy.gpx.GPXTrackPoint(float(la), float(lo)) for la, lo in route.latlon])
        track.segments.append(seg)
        gpx.tracks.append(track)
        atomic_write_text(path, gpx.to_xml())
    else:
        raise JaxlocError(path, f"unknown route format {suffix or '(no suffix)'!r}: use .geojson or .gpx")

