"""A drivable road graph from an OSM XML extract (osmnx, offline)."""

from __future__ import annotations

import dataclasses
import os
import pathlib
import xml.etree.ElementTree as ET

import networkx as nx
import numpy as np

from jaxloc.errors import JaxlocError

__all__ = ["DriveGraph", "load_drive_graph", "DRIVABLE_HIGHWAYS"]

# `highway=` values a car may use: osmnx's "drive" network keeps every highway except
# abandoned|bridleway|bus_guideway|construction|corridor|cycleway|elevator|escalator|
# footway|no|path|pedestrian|planned|platform|proposed|raceway|razed|service|steps|track
# (osmnx _overpass._get_network_filter); that leaves these (OSM wiki "Key:highway").
DRIVABLE_HIGHWAYS = frozenset(
    {
        "motorway", "motorway_link", "trunk", "trunk_link", "primary", "primary_link", "secondary", "secondary_link",
        "tertiary", "tertiary_link", "unclassified", "residential", "living_street", "road", "busway",
    }
)  # fmt: skip
# Tags that close a way to cars (the same osmnx filter: access!~private, motor_vehicle!~no,
# motorcar!~no, area!~yes).
_CLOSED = {"access": {"private", "no"}, "motor_vehicle": {"no"}, "motorcar": {"no"}, "area": {"yes"}}


@dataclasses.dataclass(frozen=True, eq=False)
class DriveGraph:
    """The drivable part of an extract.

    **Fields:** `graph`: osmnx ``MultiDiGraph`` (nodes ``x`` = lon, ``y`` = lat deg; edges
    one per direction a car may drive, ``length`` m; not simplified, so every edge is the
    straight segment between two OSM nodes); `path`: the extract.
    """

    graph: nx.MultiDiGraph
    path: pathlib.Path


def _values(v) -> list[str]:
    # osmnx keeps a list when merged ways disagree; tags may hold "a;b" lists (OSM convention)
    vs = v if isinstance(v, list) else [v]
    return [s.strip() for x in vs if isinstance(x, str) for s in x.split(";")]


def _drivable(data: dict) -> bool:
    if not any(h in DRIVABLE_HIGHWAYS for h in _values(data.get("highway"))):
        return False
    return not any(any(v in closed for v in _values(data.get(tag))) for tag, closed in _CLOSED.items())


def load_drive_graph(path: str | os.PathLike) -> DriveGraph:
    """Read an ``.osm`` XML extract and keep the ways a car may drive (one-way respected).

    Raises :class:`JaxlocError` naming the file when it is missing, not OSM XML, or holds
    no drivable road.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise JaxlocError(path, "no such OSM file")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise JaxlocError(path, f"not valid OSM XML: {e}") from None
    except OSError as e:
        raise JaxlocError(path, f"cannot read: {e.strerror or e}") from None
    if root.tag != "osm":
        raise JaxlocError(path, f"not an OSM extract: the root element is <{root.tag}>, expected <osm>")
    if root.find("way") is None:
        raise JaxlocError(path, "empty extract: no ways")
    try:
        import osmnx as ox
    except ModuleNotFoundError:
        raise JaxlocError(path, "routing needs osmnx and networkx: pip install 'jaxloc[osm]'") from None
    extra = ["motor_vehicle", "motorcar"]
    kept = list(ox.settings.useful_tags_way)
    ox.settings.useful_tags_way = kept + [t for t in extra if t not in kept]
    try:
        # Not simplified: edges stay single OSM segments, so a point can be snapped onto
        # one and the edge split there; retain_all: a disconnected part is "no path", not gone.
        G = ox.graph_from_xml(path, bidirectional=False, simplify=False, retain_all=True)
    except Exception as e:  # osmnx raises ValueError / KeyError etc. on bad content
        raise JaxlocError(path, f"cannot build a road graph: {type(e).__name__}: {e}") from None
    finally:
        ox.settings.useful_tags_way = kept
    drop = [(u, v, k) for u, v, k, d in G.edges(keys=True, data=True) if not _drivable(d)]
    G.remove_edges_from(drop)
    G.remove_nodes_from([n for n in list(G.nodes) if G.degree(n) == 0])
    if G.number_of_edges() == 0:
        raise JaxlocError(path, f"no drivable road in the extract (highway= one of {', '.join(sorted(DRIVABLE_HIGHWAYS))})")
    xy = np.array([[d["x"], d["y"]] for _, d in G.nodes(data=True)], np.float64)
    if not np.isfinite(xy).all():
        raise JaxlocError(path, "node coordinates are not finite numbers")
    return DriveGraph(G, path)
