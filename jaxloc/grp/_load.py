"""Route file → aligned :class:`Route` for one sequence, with the bad-route checks.

A route starts where the vehicle starts (a routing request from the start position
returns it), a few metres off the driven lane at most. When the start's geo-position is
known (``meta.json`` ``start_latlon`` or ``--start-latlon``) it fixes the start: the
local projection is centred there, the route keeps its offset from it, and a route
starting more than `max_start_distance_m` away is rejected (or, with the fallback, left
out with a warning: the run is plain MDS). Without it, the route's first point is taken
as the vehicle's start (alignment translates it onto the start pose) and no distance
check is possible.
"""

from __future__ import annotations

import dataclasses
import math
import os
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

from jaxloc.errors import JaxlocError
from jaxloc.geometry import ground_heading, ground_xy
from jaxloc.grp._align import GroundAlignment, align_route, initial_heading
from jaxloc.grp._config import GrpConfig
from jaxloc.grp._projection import LocalProjection, geodesic_distance_m
from jaxloc.grp._readers import read_route_latlon
from jaxloc.grp._route import Route, prepare_route

# host-side, once per run: one compiled call instead of dozens of eager dispatches
_align_route = jax.jit(align_route)
_initial_heading = jax.jit(initial_heading)

__all__ = ["RouteGeo", "LoadedRoute", "load_route", "load_route_for_sequence", "empty_route", "check_route_start"]


@dataclasses.dataclass(frozen=True)
class RouteGeo:
    """Host-side (float64) link between the SLAM ground plane and WGS84.

    `projection` maps (lat, lon) to local (east, north) metres; the alignment fields
    (`theta` rad, `anchor_local`, `anchor_world` m, `scale`) map local to world ``(x, z)``.
    `start_distance_m` is the route start's distance from the known start position
    (None without one).
    """

    source: str
    projection: LocalProjection
    theta: float
    anchor_local: tuple[float, float]
    anchor_world: tuple[float, float]
    scale: float
    start_latlon: tuple[float, float] | None
    start_distance_m: float | None

    def _rot(self, theta: float, d: np.ndarray) -> np.ndarray:
        c, s = math.cos(theta), math.sin(theta)
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)

    def latlon_to_world(self, latlon: np.ndarray) -> np.ndarray:
        """(M, 2) (lat, lon) deg → (M, 2) world ground ``(x, z)`` (m)."""
        d = self.projection.to_local(latlon) - np.asarray(self.anchor_local)
        return np.asarray(self.anchor_world) + self.scale * self._rot(self.theta, d)

    def world_to_latlon(self, xz: np.ndarray) -> np.ndarray:
        """(M, 2) world ground ``(x, z)`` (m) → (M, 2) (lat, lon) deg (for GeoJSON output)."""
        d = (np.asarray(xz, np.float64).reshape(-1, 2) - np.asarray(self.anchor_world)) / self.scale
        return self.projection.to_latlon(np.asarray(self.anchor_local) + self._rot(-self.theta, d))


class LoadedRoute(NamedTuple):
    """The aligned route (a scan constant) and its geo link (host side)."""

    route: Route
    geo: RouteGeo


def empty_route(size: int = 2, dtype=jnp.float32) -> Route:
    """A route with no valid points (count 0): the GRP never predicts with it (MDS runs)."""
    z = jnp.zeros(size, dtype)
    return Route(jnp.zeros((size, 2), dtype), z, z, z, z, jnp.asarray(0, jnp.int32))


def check_route_start(
    path: str, latlon: np.ndarray, start_latlon: tuple[float, float], cfg: GrpConfig
) -> tuple[float, str | None]:
    """Distance (m) of the route start from `start_latlon`, and the problem if too far.

    A start beyond `swap_check_km` whose lat/lon-swapped reading would start within
    `max_start_distance_m` raises :class:`JaxlocError` saying the order is swapped (the
    fallback does not hide a broken file).
    """
    d = geodesic_distance_m(latlon[0], start_latlon)
    if d <= cfg.max_start_distance_m:
        return d, None
    if d > cfg.swap_check_km * 1e3:
        sw = latlon[0, ::-1]
        if abs(sw[0]) <= 90.0:
            d_sw = geodesic_distance_m(sw, start_latlon)
            if d_sw <= cfg.max_start_distance_m:
                raise JaxlocError(
                    path,
                    f"route starts {d / 1e3:.0f} km from the start position but {d_sw:.1f} m with latitude and "
                    "longitude exchanged: the coordinates are swapped (GeoJSON order is [lon, lat])",
                )
    return d, (
        f"route starts {d:.1f} m from the start position {tuple(round(v, 7) for v in start_latlon)}, "
        f"more than max_start_distance_m={cfg.max_start_distance_m:g}"
    )


def _start_pose_world(T_world_cam0: jaxlie.SE3 | None):
    if T_world_cam0 is None:
        return np.zeros(2), 0.0
    return np.asarray(ground_xy(T_world_cam0), np.float64), float(ground_heading(T_world_cam0))


def load_route(
    path: str | os.PathLike,
    cfg: GrpConfig,
    *,
    start_latlon: tuple[float, float] | None = None,
    T_world_cam0: jaxlie.SE3 | None = None,
    start_heading: float | None = None,
    scale: float = 1.0,
    fallback: bool = False,
) -> LoadedRoute | None:
    """Read, project, densify, smooth and align a route file.

    - `start_latlon`: the vehicle's start (lat, lon) deg, when known (enables the
      distance and swap checks and fixes the start).
    - `T_world_cam0`: the start pose (default identity: world = first camera frame).
    - `start_heading`: the vehicle's initial driving direction on the ground plane
      (rad, from +z toward +x); default the start pose's optical-axis heading. Pass
      :func:`initial_heading` of the first metres of VO positions to align to driving.
    - `scale`: SLAM units per metre (monocular); 1 for stereo.
    - `fallback`: a too-distant start warns and returns None instead of raising.

    Raises :class:`JaxlocError` for unreadable files, fewer than 2 points, a swapped
    lat/lon order and (without `fallback`) a start beyond `max_start_distance_m`.
    """
    path = os.fspath(path)
    latlon = read_route_latlon(path, cfg.polyline_precision, start_latlon)
    start_distance = None
    if start_latlon is not None:
        start_latlon = (float(start_latlon[0]), float(start_latlon[1]))
        start_distance, problem = check_route_start(path, latlon, start_latlon, cfg)
        if problem is not None:
            if not fallback:
                raise JaxlocError(path, problem + "; use --route-fallback to run without the route")
            warnings.warn(f"{path}: {problem}; running without the route (MDS)", stacklevel=2)
            return None
    projection = LocalProjection(*(start_latlon if start_latlon is not None else (latlon[0, 0], latlon[0, 1])))
    local = projection.to_local(latlon)
    try:
        route = prepare_route(local, cfg.spacing_m, cfg.smooth_window_m, cfg.max_points, zigzag_m=cfg.zigzag_m)
    except ValueError as e:
        raise JaxlocError(path, str(e)) from None
    n = int(route.count)
    pts = np.asarray(route.points[:n], np.float64)
    h_route, moved = _initial_heading(jnp.asarray(pts), cfg.direction_distance_m)
    if not bool(moved):
        raise JaxlocError(path, "route has no extent (all points coincide)")
    anchor_local = np.zeros(2) if start_latlon is not None else pts[0]
    anchor_world, h_pose = _start_pose_world(T_world_cam0)
    h_vehicle = h_pose if start_heading is None else float(start_heading)
    theta = math.remainder(h_vehicle - float(h_route), 2 * math.pi)
    alignment = GroundAlignment.from_start(anchor_local, float(h_route), anchor_world, h_vehicle, scale)
    geo = RouteGeo(
        source=path,
        projection=projection,
        theta=theta,
        anchor_local=(float(anchor_local[0]), float(anchor_local[1])),
        anchor_world=(float(anchor_world[0]), float(anchor_world[1])),
        scale=float(scale),
        start_latlon=start_latlon,
        start_distance_m=start_distance,
    )
    return LoadedRoute(_align_route(route, alignment), geo)


def load_route_for_sequence(
    route_path: str | os.PathLike,
    start: jaxlie.SE3 | tuple[float, float] | None,
    cfg: GrpConfig,
    fallback: bool = False,
    *,
    start_heading: float | None = None,
    scale: float = 1.0,
) -> LoadedRoute | None:
    """The `jaxloc run` entry point: `start` is the start pose (SE3), its (lat, lon), or None.

    With `fallback` (``--route-fallback``) a route starting too far away gives a warning
    and None (run as MDS); every other problem is a :class:`JaxlocError`.
    """
    if isinstance(start, jaxlie.SE3):
        return load_route(route_path, cfg, T_world_cam0=start, start_heading=start_heading, scale=scale, fallback=fallback)
    return load_route(route_path, cfg, start_latlon=start, start_heading=start_heading, scale=scale, fallback=fallback)
