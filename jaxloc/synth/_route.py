"""Route export: the driven route's road centreline, geo-referenced, as GeoJSON and GPX.

The map frame (x east, y north, metres) is a local transverse Mercator projection
centred at the configured origin (scale 1 there), so map metres are ground metres to
better than 1e-5 over a city. The exported route is what a routing service returns: the
centreline vertices at intersections and along curves only (no lane offset, no fillets),
starting where the vehicle starts and running a little past the end of the sequence.
"""

from __future__ import annotations

import json
import os

import gpxpy
import gpxpy.gpx
import numpy as np
import pyproj

from jaxloc.io import atomic_write_text
from jaxloc.synth._config import GeoConfig
from jaxloc.synth._drive import Drive

__all__ = ["map_projection", "map_to_lonlat", "lonlat_to_map", "route_centreline", "write_route_geojson", "write_route_gpx"]


def map_projection(geo: GeoConfig) -> str:
    """PROJ string of the map frame."""
    return f"+proj=tmerc +lat_0={geo.origin_lat!r} +lon_0={geo.origin_lon!r} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"


def _transformer(geo: GeoConfig, inverse: bool) -> pyproj.Transformer:
    src, dst = pyproj.CRS.from_proj4(map_projection(geo)), pyproj.CRS.from_epsg(4326)
    if inverse:
        src, dst = dst, src
    return pyproj.Transformer.from_crs(src, dst, always_xy=True)


def map_to_lonlat(xy: np.ndarray, geo: GeoConfig) -> np.ndarray:
    """(…, 2) map metres (east, north) → (…, 2) degrees (lon, lat), WGS84."""
    xy = np.asarray(xy, np.float64)
    lon, lat = _transformer(geo, False).transform(xy[..., 0], xy[..., 1])
    return np.stack([lon, lat], -1)


def lonlat_to_map(lonlat: np.ndarray, geo: GeoConfig) -> np.ndarray:
    """(…, 2) degrees (lon, lat) → (…, 2) map metres (east, north)."""
    ll = np.asarray(lonlat, np.float64)
    x, y = _transformer(geo, True).transform(ll[..., 0], ll[..., 1])
    return np.stack([x, y], -1)


def route_centreline(drive: Drive, run_on_m: float = 150.0) -> np.ndarray:
    """(V, 2) route vertices (map frame) from the start to ``run_on_m`` past the last frame."""
    c = drive.centreline
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    # the centreline's arclength runs alongside the driven path's (lane offset aside)
    s_end = drive.s[-1] * (s[-1] / drive.path_s[-1]) + run_on_m
    if s_end >= s[-1]:
        return c.copy()
    k = int(np.searchsorted(s, s_end))
    end = np.array([np.interp(s_end, s, c[:, 0]), np.interp(s_end, s, c[:, 1])])
    return np.concatenate([c[:k], end[None]])


def _fmt(lonlat: np.ndarray) -> list[list[float]]:
    return [[round(float(lon), 8), round(float(lat), 8)] for lon, lat in lonlat]


def write_route_geojson(path: str | os.PathLike, lonlat: np.ndarray, properties: dict | None = None) -> None:
    """A FeatureCollection with one LineString, coordinates ``[lon, lat]`` (GeoJSON order)."""
    doc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": dict(properties or {}),
                "geometry": {"type": "LineString", "coordinates": _fmt(lonlat)},
            }
        ],
    }
    atomic_write_text(path, json.dumps(doc, indent=1, sort_keys=True) + "\n")


def write_route_gpx(path: str | os.PathLike, lonlat: np.ndarray, name: str = "jaxloc synth route") -> None:
    """A GPX 1.1 route (``<rte><rtept lat lon>``)."""
    gpx = gpxpy.gpx.GPX()
    rte = gpxpy.gpx.GPXRoute(name=name)
    for lon, lat in _fmt(lonlat):
        rte.points.append(gpxpy.gpx.GPXRoutePoint(latitude=lat, longitude=lon))
    gpx.routes.append(rte)
    atomic_write_text(path, gpx.to_xml(version="1.1"))
