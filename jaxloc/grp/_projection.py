"""WGS84 ↔ local metres: a transverse Mercator centred at the route start (pyproj).

Local coordinates are ``(east, north)`` (m), used as the ground plane's ``(x, z)`` before
alignment (same handedness: heading from +z toward +x is the compass bearing).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

__all__ = ["LocalProjection", "geodesic_distance_m"]


@functools.lru_cache(maxsize=32)
def _transformers(lat0: float, lon0: float):
    from pyproj import CRS, Transformer

    tm = CRS.from_proj4(f"+proj=tmerc +lat_0={lat0!r} +lon_0={lon0!r} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m")
    fwd = Transformer.from_crs("EPSG:4326", tm, always_xy=True)
    inv = Transformer.from_crs(tm, "EPSG:4326", always_xy=True)
    return fwd, inv


@dataclasses.dataclass(frozen=True)
class LocalProjection:
    """A local transverse Mercator with its origin (scale 1) at ``(lat0, lon0)`` (deg)."""

    lat0: float
    lon0: float

    def __post_init__(self):
        # plain floats: hashable for the transformer cache, and repr() fit for a PROJ string
        object.__setattr__(self, "lat0", float(self.lat0))
        object.__setattr__(self, "lon0", float(self.lon0))

    def to_local(self, latlon: np.ndarray) -> np.ndarray:
        """(M, 2) (lat, lon) deg → (M, 2) (east, north) m."""
        latlon = np.asarray(latlon, np.float64).reshape(-1, 2)
        fwd, _ = _transformers(self.lat0, self.lon0)
        e, n = fwd.transform(latlon[:, 1], latlon[:, 0])
        return np.stack([np.asarray(e), np.asarray(n)], axis=1)

    def to_latlon(self, en: np.ndarray) -> np.ndarray:
        """(M, 2) (east, north) m → (M, 2) (lat, lon) deg."""
        en = np.asarray(en, np.float64).reshape(-1, 2)
        _, inv = _transformers(self.lat0, self.lon0)
        lon, lat = inv.transform(en[:, 0], en[:, 1])
        return np.stack([np.asarray(lat), np.asarray(lon)], axis=1)


def geodesic_distance_m(a_latlon, b_latlon) -> float:
    """WGS84 ellipsoidal distance (m) between two (lat, lon) points (deg)."""
    from pyproj import Geod

    _, _, d = Geod(ellps="WGS84").inv(float(a_latlon[1]), float(a_latlon[0]), float(b_latlon[1]), float(b_latlon[0]))
    return float(d)
