"""Route files → WGS84 (lat, lon) vertices, each format's quirks in one place.

Formats (docs/formats.md, "Routes"): GeoJSON ``LineString`` / ``MultiLineString``
or a ``Feature`` / ``FeatureCollection`` holding one (``[lon, lat]`` order), GPX tracks or
routes (gpxpy), an OSRM route response (``routes[0].geometry`` as an encoded polyline of
precision 5 or 6, or as GeoJSON), and CSV with a ``lat,lon`` header. Every problem is a
:class:`jaxloc.errors.JaxlocError` naming the file.
"""

from __future__ import annotations

import csv
import io
import json
import os
import warnings

import numpy as np

from jaxloc.errors import JaxlocError

__all__ = ["read_route_latlon", "decode_polyline"]


def _check_latlon(path: str, latlon: np.ndarray, order_hint: str) -> np.ndarray:
    """Validate (M, 2) (lat, lon) degrees; out-of-range latitudes mean swapped columns."""
    if latlon.ndim != 2 or latlon.shape[1] != 2:
        raise JaxlocError(path, "route coordinates must be pairs of numbers")
    if len(latlon) < 2:
        raise JaxlocError(path, f"a route needs at least 2 points, found {len(latlon)}")
    if not np.all(np.isfinite(latlon)):
        raise JaxlocError(path, "route coordinates contain NaN or infinite values")
    lat, lon = latlon[:, 0], latlon[:, 1]
    if np.any(np.abs(lat) > 90.0):
        if np.all(np.abs(lon) <= 90.0) and np.all(np.abs(lat) <= 180.0):
            raise JaxlocError(
                path, f"latitudes beyond ±90°: the coordinates look swapped (expected {order_hint} order)"
            )
        raise JaxlocError(path, "latitudes beyond ±90°: not WGS84 degrees")
    if np.any(np.abs(lon) > 180.0):
        raise JaxlocError(path, "longitudes beyond ±180°: not WGS84 degrees")
    return latlon


def _geojson_lines(path: str, obj) -> list[list]:
    """All LineString coordinate lists in a GeoJSON object, in document order."""
    if not isinstance(obj, dict) or "type" not in obj:
        raise JaxlocError(path, "not a GeoJSON object (no 'type')")
    t = obj["type"]
    if t == "FeatureCollection":
        out = []
        for f in obj.get("features") or []:
            if isinstance(f, dict) and f.get("geometry") is not None:
                out += _geojson_lines(path, f["geometry"])
        return out
    if t == "Feature":
        geom = obj.get("geometry")
        return [] if geom is None else _geojson_lines(path, geom)
    if t == "GeometryCollection":
        return [c for g in obj.get("geometries") or [] for c in _geojson_lines(path, g)]
    if t == "LineString":
        return [obj.get("coordinates")]
    if t == "MultiLineString":
        # consecutive parts of one path: concatenated in order
        return [[c for part in obj.get("coordinates") or [] for c in part]]
    return []


def _lonlat_pairs(path: str, coords) -> np.ndarray:
    try:
        arr = np.array([[float(c[0]), float(c[1])] for c in coords], dtype=np.float64)
    except (TypeError, ValueError, IndexError, KeyError):
        raise JaxlocError(path, "GeoJSON coordinates must be [lon, lat] number pairs") from None
    return arr.reshape(-1, 2)


def _read_geojson(path: str, obj) -> np.ndarray:
    lines = [c for c in _geojson_lines(path, obj) if c]
    if not lines:
        raise JaxlocError(path, "no LineString geometry in the GeoJSON")
    if len(lines) > 1:
        warnings.warn(f"{path}: {len(lines)} LineStrings found, using the first", stacklevel=3)
    lonlat = _lonlat_pairs(path, lines[0])
    return _check_latlon(path, lonlat[:, ::-1].copy(), "GeoJSON [lon, lat]")


def decode_polyline(path: str, encoded: str, precision: int) -> np.ndarray:
    """Decode an encoded polyline (Google/OSRM algorithm, `precision` 5 or 6) to (M, 2) (lat, lon)."""
    import polyline

    try:
        pts = polyline.decode(encoded, precision)
    except Exception as e:  # the package raises plain ValueError/IndexError on garbage
        raise JaxlocError(path, f"cannot decode the encoded polyline: {e}") from None
    return np.asarray(pts, np.float64).reshape(-1, 2)


def _plausible(latlon: np.ndarray) -> bool:
    return bool(np.all(np.abs(latlon[:, 0]) <= 90.0) and np.all(np.abs(latlon[:, 1]) <= 180.0))


def _read_osrm(path: str, obj: dict, precision: int, near_latlon) -> np.ndarray:
    if obj.get("code") not in (None, "Ok"):
        raise JaxlocError(path, f"OSRM response code {obj.get('code')!r}: {obj.get('message', 'no route')}")
    routes = obj.get("routes") or obj.get("trips")
    route = routes[0] if isinstance(routes, list) and routes else obj if "geometry" in obj else None
    if not isinstance(route, dict) or "geometry" not in route:
        raise JaxlocError(path, "OSRM response has no routes[0].geometry")
    geom = route["geometry"]
    if isinstance(geom, dict):
        return _read_geojson(path, geom)
    if not isinstance(geom, str):
        raise JaxlocError(path, "OSRM geometry must be an encoded polyline string or GeoJSON")
    if precision:
        latlon = decode_polyline(path, geom, precision)
    else:
        # The response does not say which precision was requested. Precision-6 data
        # decoded at 5 is 10x too large (often out of range); with a known start position
        # the candidate that starts nearer wins.
        cands = [(p, decode_polyline(path, geom, p)) for p in (6, 5)]
        cands = [(p, c) for p, c in cands if len(c) and _plausible(c)]
        if not cands:
            raise JaxlocError(path, "encoded polyline decodes to coordinates out of range at precision 5 and 6")
        if near_latlon is not None and len(cands) > 1:
            from jaxloc.grp._projection import geodesic_distance_m

            cands.sort(key=lambda pc: geodesic_distance_m(pc[1][0], near_latlon))
            latlon = cands[0][1]
        elif len(cands) > 1:
            latlon = cands[1][1]  # OSRM's default is precision 5
        else:
            latlon = cands[0][1]
    return _check_latlon(path, latlon, "encoded polyline (lat, lon)")


def _read_gpx(path: str, text: str) -> np.ndarray:
    import gpxpy
    import gpxpy.gpx

    try:
        gpx = gpxpy.parse(text)
    except Exception as e:  # gpxpy raises GPXXMLSyntaxException / GPXException
        raise JaxlocError(path, f"invalid GPX: {' '.join(str(e).split())[:200]}") from None
    pts = [(p.latitude, p.longitude) for trk in gpx.tracks for seg in trk.segments for p in seg.points]
    if not pts:
        pts = [(p.latitude, p.longitude) for rte in gpx.routes for p in rte.points]
    if not pts:
        raise JaxlocError(path, "GPX file has no track points (<trkpt>) or route points (<rtept>)")
    return _check_latlon(path, np.asarray(pts, np.float64), "GPX lat/lon")


_LAT_NAMES = ("lat", "latitude")
_LON_NAMES = ("lon", "lng", "long", "longitude")


def _read_csv(path: str, text: str) -> np.ndarray:
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    if header is None:
        raise JaxlocError(path, "empty CSV route file")
    names = [h.strip().lower() for h in header]
    i_lat = next((i for i, n in enumerate(names) if n in _LAT_NAMES), None)
    i_lon = next((i for i, n in enumerate(names) if n in _LON_NAMES), None)
    if i_lat is None or i_lon is None:
        raise JaxlocError(path, f"CSV route needs a 'lat,lon' header, found {header}")
    rows = []
    for k, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        try:
            rows.append((float(row[i_lat]), float(row[i_lon])))
        except (ValueError, IndexError):
            raise JaxlocError(path, f"line {k}: lat/lon are not numbers: {row}") from None
    return _check_latlon(path, np.asarray(rows, np.float64).reshape(-1, 2), "CSV lat,lon")


def read_route_latlon(
    path: str | os.PathLike, polyline_precision: int = 0, near_latlon: tuple[float, float] | None = None
) -> np.ndarray:
    """Read a route file into (M, 2) float64 ``(lat, lon)`` degrees (WGS84), in travel order.

    The format comes from the extension (``.gpx``, ``.csv``) or, for ``.json`` /
    ``.geojson`` / anything else, from the content (an object with ``routes``/``trips``/
    ``code`` is an OSRM response, one with ``type`` GeoJSON). `polyline_precision` 0
    detects the precision of an OSRM encoded polyline, using `near_latlon` (the start
    position, when known) to break a tie. Raises :class:`JaxlocError` for a missing,
    unreadable or malformed file, fewer than 2 points, or coordinates out of range
    (naming a swapped lat/lon order when that explains it).
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8-sig") as f:
            text = f.read()
    except FileNotFoundError:
        raise JaxlocError(path, "route file not found") from None
    except IsADirectoryError:
        raise JaxlocError(path, "route path is a directory, expected a file") from None
    except UnicodeDecodeError:
        raise JaxlocError(path, "route file is not UTF-8 text") from None
    except OSError as e:
        raise JaxlocError(path, f"cannot read route file: {e.strerror}") from None
    ext = os.path.splitext(path)[1].lower()
    if ext == ".gpx" or (ext not in (".csv", ".txt") and text.lstrip().startswith("<")):
        return _read_gpx(path, text)
    if ext in (".csv", ".txt"):
        return _read_csv(path, text)
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise JaxlocError(path, f"invalid JSON at line {e.lineno} column {e.colno}: {e.msg}") from None
    if isinstance(obj, dict) and ("routes" in obj or "trips" in obj or "code" in obj or "waypoints" in obj):
        return _read_osrm(path, obj, polyline_precision, near_latlon)
    if isinstance(obj, dict) and "geometry" in obj and isinstance(obj["geometry"], str):
        return _read_osrm(path, obj, polyline_precision, near_latlon)  # a bare OSRM route object
    return _read_geojson(path, obj)
