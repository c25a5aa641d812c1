"""Write an OpenStreetMap XML extract (API 0.6 layout: ``<node>`` then ``<way>``)."""

from __future__ import annotations

import dataclasses
import os
import xml.etree.ElementTree as ET

import numpy as np

from jaxloc.io import atomic_write_text

__all__ = ["OsmWay", "write_osm_xml"]


@dataclasses.dataclass(frozen=True)
class OsmWay:
    """A way: `nodes` (indices into the node array, in order) and `tags` (e.g. ``highway``)."""

    nodes: tuple[int, ...]
    tags: dict


def write_osm_xml(path: str | os.PathLike, latlon: np.ndarray, ways: list[OsmWay], generator: str = "jaxloc") -> None:
    """Write nodes (M, 2) (lat, lon) deg (ids 1..M) and `ways` (ids 1..) as ``.osm`` XML,
    with a ``<bounds>`` element; atomically. Readers such as osmnx and JOSM open it."""
    latlon = np.asarray(latlon, np.float64).reshape(-1, 2)
    root = ET.Element("osm", version="0.6", generator=generator)
    lo, hi = latlon.min(0), latlon.max(0)
    ET.SubElement(root, "bounds", minlat=f"{lo[0]:.9f}", minlon=f"{lo[1]:.9f}", maxlat=f"{hi[0]:.9f}", maxlon=f"{hi[1]:.9f}")
    for i, (la, lon) in enumerate(latlon, 1):
        # 1e-9 deg = 0.1 mm: the geometry survives the text round trip
        ET.SubElement(root, "node", id=str(i), visible="true", version="1", lat=f"{la:.9f}", lon=f"{lon:.9f}")
    for j, w in enumerate(ways, 1):
        way = ET.SubElement(root, "way", id=str(j), visible="true", version="1")
        for n in w.nodes:
            ET.SubElement(way, "nd", ref=str(int(n) + 1))
        for k, v in w.tags.items():
            ET.SubElement(way, "tag", k=str(k), v=str(v))
    ET.indent(root)
    atomic_write_text(path, '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n")
