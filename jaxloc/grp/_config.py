"""Configuration of the global reference path (GRP): route preparation and anticipation.

:class:`GrpConfig` is the YAML section (a frozen dataclass, see :mod:`jaxloc.config`).
Route preparation runs once, on the host, before the scan (NumPy/pyproj), so its fields
stay Python numbers. Everything the scanned step reads goes through
:meth:`GrpConfig.to_params` into :class:`GrpParams`, an equinox Module of arrays, so a
batch of configurations can be vmapped and the continuous ones differentiated.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from jaxloc.config import build_params, param_field, route_field

__all__ = ["GrpConfig", "GrpParams"]


class GrpParams(eqx.Module):
    """Array-valued anticipation parameters (all scalars, any leading batch for vmap).

    **Fields:**

    - `enabled`: use the GRP prediction where the curvature test passes (MDS: False).
    - `conservative`: CGRP, scale the GRP displacement from the last keyframe by
      `cgrp_factor`.
    - `keep_lateral_offset`: carry the vehicle's signed lateral offset from the route
      (and the arc-length ratio of that offset curve) into the prediction; False puts
      the prediction on the route polyline itself.
    - `heading_tol_rad`, `heading_tol_wide_rad`: match candidates (rad); the wide one is
      the fallback when no route point is within the narrow one.
    - `match_refine_m`: after the heading filter has picked the branch, the match is the
      nearest route point within this arc length (m) of the heading-filtered one (0 =
      the paper's rule alone; a smoothed route lags the true heading where curvature
      changes, which the pure rule turns into metres of along-track error).
    - `curvature_threshold`: Menger curvature (1/m) above which the GRP predicts.
    - `curvature_baseline_m`: 0 = the curvature of the last three keyframes (the
      paper); b > 0 = of three keyframes spanning at least b m (the newest, the newest at
      least b m before it, the one nearest halfway): keyframes forced every 0.25 s are
      ~2 m apart, where a few cm of lateral VO noise already exceed 0.05 1/m (the
      sagitta of a 20 m radius over 2 m is 2.5 cm; over 8 m, 40 cm).
    - `max_route_jump_m`: a GRP prediction whose ground displacement from the last
      keyframe exceeds the speed model's distance by more than this (m) is not used
      (the constant-velocity model predicts): the route match went to the wrong place,
      e.g. once the VO has drifted metres from the route (inf = never rejected).
    - `cgrp_factor`: fraction of the GRP displacement kept by CGRP (0.5 = halved).
    - `max_accel`: |a| bound of the constant-acceleration speed model (m/s²).
    - `max_speed`: speed bound (m/s).
    - `min_dt`: smallest keyframe interval treated as distinct (s).
    """

    enabled: Bool[Array, ""]
    conservative: Bool[Array, ""]
    keep_lateral_offset: Bool[Array, ""]
    heading_tol_rad: Float[Array, ""]
    heading_tol_wide_rad: Float[Array, ""]
    match_refine_m: Float[Array, ""]
    curvature_threshold: Float[Array, ""]
    curvature_baseline_m: Float[Array, ""]
    max_route_jump_m: Float[Array, ""]
    cgrp_factor: Float[Array, ""]
    max_accel: Float[Array, ""]
    max_speed: Float[Array, ""]
    min_dt: Float[Array, ""]


@dataclasses.dataclass(frozen=True)
class GrpConfig:
    """The ``grp:`` config section.

    Route preparation (host side, metres; role ``"route"``, see :mod:`jaxloc.config`):

    - `spacing_m`: densified point spacing, at most this (m). The GRP matches to this resolution.
    - `smooth_window_m`: moving-average window length along the route (m); 0 disables.
    - `zigzag_m`: how far off the road a route's vertex may be drawn (m). Where the
      polyline turns back and forth, vertices within twice this of their neighbours'
      chord are dropped before densifying, and the chord that replaces them is the route's
      heading there, uncertain by ``atan(√2 · zigzag_m / L)`` for a chord of length L
      (:func:`jaxloc.grp.prepare_route`). A routing service's polyline of a straight
      street zig-zags by a few decimetres at vertices a few metres apart (±4° of
      heading where the road turns by less than 1.5°); half a metre, a fraction of a lane, is
      drawing noise, not road geometry. Curves and corners (turns of one sign) are
      kept. 0: the vertices are exact.
    - `max_points`: padded route length N (static shape); 0 = the next power of two
      ≥ the route's own length (≥ 256).
    - `direction_distance_m`: the route's initial direction is the chord from its start
      to the point this far along it (m).
    - `max_start_distance_m`: a route starting farther than this from the start
      position is rejected (m).
    - `swap_check_km`: beyond this distance (km) a route whose swapped lat/lon would
      start near the vehicle is reported as swapped.
    - `polyline_precision`: OSRM encoded polyline precision (5 or 6); 0 = detect.

    Anticipation (scanned, role ``"param"``): every other field, documented at
    :class:`GrpParams` under the same name (`heading_tol_deg` and `heading_tol_wide_deg`
    are in degrees here, ``*_rad`` there).
    """

    enabled: bool = param_field(True)
    conservative: bool = param_field(False)
    keep_lateral_offset: bool = param_field(True)
    spacing_m: float = route_field(0.5)
    smooth_window_m: float = route_field(6.0)
    zigzag_m: float = route_field(0.5)
    max_points: int = route_field(0)
    direction_distance_m: float = route_field(10.0)
    max_start_distance_m: float = route_field(50.0)
    swap_check_km: float = route_field(1000.0)
    polyline_precision: int = route_field(0)
    heading_tol_deg: float = param_field(1.0, name="heading_tol_rad", convert=math.radians)
    heading_tol_wide_deg: float = param_field(10.0, name="heading_tol_wide_rad", convert=math.radians)
    match_refine_m: float = param_field(5.0)
    curvature_threshold: float = param_field(0.05)
    curvature_baseline_m: float = param_field(0.0)
    max_route_jump_m: float = param_field(float("inf"))
    cgrp_factor: float = param_field(0.5)
    max_accel: float = param_field(4.0)
    max_speed: float = param_field(40.0)
    min_dt: float = param_field(1e-3)

    def __post_init__(self):
        if not 0.0 < self.spacing_m <= 5.0:
            raise ValueError(f"spacing_m must be in (0, 5] m, got {self.spacing_m}")
        if self.smooth_window_m < 0.0:
            raise ValueError(f"smooth_window_m must be >= 0, got {self.smooth_window_m}")
        if not 0.0 <= self.zigzag_m <= 10.0:
            raise ValueError(f"zigzag_m must be in [0, 10] m, got {self.zigzag_m}")
        if self.max_points < 0 or (0 < self.max_points < 2):
            raise ValueError(f"max_points must be 0 (auto) or >= 2, got {self.max_points}")
        if self.polyline_precision not in (0, 5, 6):
            raise ValueError(f"polyline_precision must be 0 (detect), 5 or 6, got {self.polyline_precision}")
        if not 0.0 <= self.heading_tol_deg <= self.heading_tol_wide_deg <= 180.0:
            raise ValueError("need 0 <= heading_tol_deg <= heading_tol_wide_deg <= 180")
        if not 0.0 <= self.cgrp_factor <= 1.0:
            raise ValueError(f"cgrp_factor must be in [0, 1], got {self.cgrp_factor}")
        for name in ("direction_distance_m", "max_start_distance_m", "swap_check_km", "max_speed", "min_dt"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.max_accel < 0.0 or self.curvature_threshold < 0.0 or self.match_refine_m < 0.0 or self.curvature_baseline_m < 0.0:
            raise ValueError("max_accel, curvature_threshold, curvature_baseline_m and match_refine_m must be >= 0")

    def to_params(self, dtype=jnp.float32) -> GrpParams:
        """The scanned part as arrays (degrees converted to radians)."""
        return build_params(self, GrpParams, dtype)
