"""Matching a keyframe pose on the route: heading filter, then nearest point.

Paper §III (GRP): candidates are the route points whose heading is within 1° of the
keyframe's, the match is the nearest candidate by Euclidean distance. The heading
filter is what picks the right branch where the route passes a place twice (a U-turn,
a crossing). With a fixed N this is a masked argmin; no candidate within the narrow
tolerance widens it (flagged), and none within the wide one falls back to the nearest
point of all (flagged too). The heading-filtered point then only selects the branch:
the match is the nearest point within `match_refine_m` of arc length of it, since a
smoothed route's heading lags the vehicle's where the curvature changes.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from jaxloc.geometry import ground_forward, ground_right, wrap_angle
from jaxloc.grp._config import GrpParams
from jaxloc.grp._route import Route, route_at

__all__ = ["RouteMatch", "match_route"]


class RouteMatch(eqx.Module):
    """Where a pose lies on the route.

    **Fields:**

    - `index`: () matched route point.
    - `index_heading`: () the nearest heading-compatible point (the branch choice).
    - `s`: () arc length (m) of the foot point, refined between the neighbours of `index`.
    - `distance`: () Euclidean distance (m) from the pose to route point `index`.
    - `lateral`: () signed offset (m) of the pose from the route at `s`, positive to the
      right of the route direction.
    - `heading_error`: () pose heading minus route heading at `index`, wrapped (rad).
    - `widened`: () no route point was within the narrow heading tolerance.
    - `fallback`: () none within the wide tolerance either (nearest of all points).
    """

    index: Int[Array, ""]
    index_heading: Int[Array, ""]
    s: Float[Array, ""]
    distance: Float[Array, ""]
    lateral: Float[Array, ""]
    heading_error: Float[Array, ""]
    widened: Bool[Array, ""]
    fallback: Bool[Array, ""]


def foot_point(route: Route, p_xy: Float[Array, "2"], i: Int[Array, ""]):
    """The foot point of `p_xy` near route point `i`: its arc length ``s`` on the
    tangent at `i`, kept between the neighbouring samples, and the interpolated route
    position, heading and signed lateral offset (m, positive right) there.

    The one refinement both matchers share (:func:`match_route`, and the route prior's
    :func:`jaxloc.grp.route_fix`): a sample spacing of 0.5 m would otherwise quantise the
    along-track position by as much.
    """
    last = jnp.maximum(route.count - 1, 0)
    lo = route.s[jnp.maximum(i - 1, 0)]
    hi = route.s[jnp.minimum(i + 1, last)]
    s = jnp.clip(route.s[i] + jnp.dot(p_xy - route.points[i], ground_forward(route.heading[i])), lo, hi)
    foot, psi_s, _ = route_at(route, s)  # s is within the route: plain interpolation
    return s, foot, psi_s, jnp.dot(p_xy - foot, ground_right(psi_s))


def match_route(
    params: GrpParams, route: Route, p_xy: Float[ArrayLike, "2"], heading: Float[ArrayLike, ""]
) -> RouteMatch:
    """Match a ground position `p_xy` ``(x, z)`` (m, world) with `heading` (rad) on `route`."""
    p_xy = jnp.asarray(p_xy, route.points.dtype)
    heading = jnp.asarray(heading, route.points.dtype)
    valid = route.valid_mask()
    d2 = jnp.sum((route.points - p_xy) ** 2, axis=-1)
    dpsi = jnp.abs(wrap_angle(heading - route.heading))
    narrow = valid & (dpsi <= params.heading_tol_rad)
    wide = valid & (dpsi <= params.heading_tol_wide_rad)
    any_narrow, any_wide = jnp.any(narrow), jnp.any(wide)
    cand = jnp.where(any_narrow, narrow, jnp.where(any_wide, wide, valid))
    i0 = jnp.argmin(jnp.where(cand, d2, jnp.inf))
    # the heading filter picks the branch; the nearest point along that branch wins
    near = valid & (jnp.abs(route.s - route.s[i0]) <= params.match_refine_m)
    i = jnp.argmin(jnp.where(near, d2, jnp.inf)).astype(jnp.int32)
    s, _, _, lateral = foot_point(route, p_xy, i)
    return RouteMatch(
        index=i,
        index_heading=i0.astype(jnp.int32),
        s=s,
        distance=jnp.sqrt(d2[i]),
        lateral=lateral,
        heading_error=wrap_angle(heading - route.heading[i]),
        widened=~any_narrow,
        fallback=~any_wide,
    )
