"""The route as a fixed-size pytree, its host-side preparation and arc-length lookup.

Ground coordinates are the SLAM world's ``(x, z)`` (m) once aligned (see
:mod:`jaxloc.grp._align`), or a local east/north frame before: ``(x, z) ≅ (east, north)``
keeps the handedness, so a heading measured from +z toward +x is a compass bearing.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from jaxloc.geometry import ground_forward

__all__ = ["Route", "prepare_route", "densify", "smooth", "route_headings", "route_at"]


class Route(eqx.Module):
    """A densified, smoothed route padded to a fixed length N (a scan constant).

    **Fields:**

    - `points`: (N, 2) ground positions ``(x, z)`` (m). Rows ``>= count`` repeat the
      last valid point.
    - `heading`: (N,) heading (rad, from +z toward +x) of the route direction at each
      point, *unwrapped* (continuous along the route, so it can be interpolated).
    - `s`: (N,) arc length from the start (m), non-decreasing; padding repeats the end.
    - `curvature`: (N,) signed curvature dψ/ds (1/m), positive for a right turn.
    - `count`: () number of valid points (≥ 2).
    """

    points: Float[Array, "N 2"]
    heading: Float[Array, " N"]
    s: Float[Array, " N"]
    curvature: Float[Array, " N"]
    count: Int[Array, ""]

    @property
    def size(self) -> int:
        """Padded length N (static)."""
        return self.points.shape[-2]

    def valid_mask(self) -> Array:
        """(N,) True for the valid points."""
        return jnp.arange(self.size) < self.count

    @property
    def length(self) -> Array:
        """Total arc length (m)."""
        return self.s[..., -1]


def _arc_length(xy: np.ndarray) -> np.ndarray:
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def _dedupe(xy: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Drop consecutive repeated vertices (they have no direction)."""
    keep = np.concatenate([[True], np.linalg.norm(np.diff(xy, axis=0), axis=1) > tol])
    return xy[keep]


def densify(xy: np.ndarray, spacing_m: float) -> np.ndarray:
    """Resample a polyline (M, 2) uniformly by arc length, spacing ≤ `spacing_m` (m).

    Vertices of the input are not kept, the samples are equally spaced along the
    piecewise-linear curve (end points included).
    """
    xy = _dedupe(np.asarray(xy, np.float64))
    s = _arc_length(xy)
    n = max(2, int(math.ceil(s[-1] / spacing_m)) + 1)
    s_new = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(s_new, s, xy[:, 0]), np.interp(s_new, s, xy[:, 1])], axis=1)


def smooth(xy: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average over `window` points (odd; ≤ 1 returns a copy).

    The ends are padded by point reflection (``2·p_0 − p_k``), which keeps the end
    points fixed and the ends straight instead of pulling them inwards.
    """
    xy = np.asarray(xy, np.float64)
    half = int(window) // 2
    if half < 1 or len(xy) < 3:
        return xy.copy()
    half = min(half, len(xy) - 1)
    head = 2.0 * xy[0] - xy[half:0:-1]
    tail = 2.0 * xy[-1] - xy[-2 : -half - 2 : -1]
    padded = np.concatenate([head, xy, tail])
    kernel = np.full(2 * half + 1, 1.0 / (2 * half + 1))
    return np.stack([np.convolve(padded[:, k], kernel, mode="valid") for k in range(2)], axis=1)


def route_headings(xy: np.ndarray) -> np.ndarray:
    """Unwrapped heading (rad, from +z toward +x) at each point of (M, 2) ``(x, z)``.

    Central differences inside, second-order one-sided ones at the ends.
    """
    xy = np.asarray(xy, np.float64)
    d = np.gradient(xy, axis=0, edge_order=2 if len(xy) >= 3 else 1)
    return np.unwrap(np.arctan2(d[:, 0], d[:, 1]))


def prepare_route(
    xy: np.ndarray, spacing_m: float = 0.5, smooth_window_m: float = 6.0, max_points: int = 0, dtype=jnp.float32
) -> Route:
    """Densify, smooth and pad a ground polyline (M, 2) ``(x, z)`` (m) into a :class:`Route`.

    The route is densified to `spacing_m`, smoothed by a moving average `smooth_window_m`
    long, re-densified (smoothing shortens corners), and padded to `max_points` (0 =
    next power of two ≥ its length, at least 256). Raises ``ValueError`` for fewer than
    two distinct points or when the route needs more than `max_points`.
    """
    xy = _dedupe(np.asarray(xy, np.float64))
    if len(xy) < 2:
        raise ValueError("a route needs at least 2 distinct points")
    dense = densify(xy, spacing_m)
    window = int(round(smooth_window_m / spacing_m)) | 1  # odd
    if window > 1:
        dense = densify(smooth(dense, window), spacing_m)
    n = len(dense)
    size = max_points or max(256, 1 << (n - 1).bit_length())
    if n > size:
        raise ValueError(
            f"the route has {n} points at {spacing_m} m spacing, more than max_points={size}; "
            "raise max_points or spacing_m"
        )
    s = _arc_length(dense)
    heading = route_headings(dense)
    curvature = np.gradient(heading, s, edge_order=2 if n >= 3 else 1)
    pad = size - n
    return Route(
        points=jnp.asarray(np.concatenate([dense, np.repeat(dense[-1:], pad, 0)]), dtype),
        heading=jnp.asarray(np.concatenate([heading, np.full(pad, heading[-1])]), dtype),
        s=jnp.asarray(np.concatenate([s, np.full(pad, s[-1])]), dtype),
        curvature=jnp.asarray(np.concatenate([curvature, np.zeros(pad)]), dtype),
        count=jnp.asarray(n, jnp.int32),
    )


def route_at(route: Route, s_query: Float[ArrayLike, ""]) -> tuple[Float[Array, "2"], Float[Array, ""], Float[Array, ""]]:
    """Position (2,) (m), unwrapped heading (rad) and curvature (1/m) at arc length `s_query`.

    Linear interpolation between route points. Beyond the end the route is extended
    straight along its last heading (a route may end before the sequence does); before
    the start it is clamped to the start.
    """
    s_query = jnp.asarray(s_query, route.s.dtype)
    s_end = route.length
    s_in = jnp.clip(s_query, 0.0, s_end)
    x = jnp.interp(s_in, route.s, route.points[:, 0])
    z = jnp.interp(s_in, route.s, route.points[:, 1])
    psi = jnp.interp(s_in, route.s, route.heading)
    kappa = jnp.interp(s_in, route.s, route.curvature)
    beyond = jnp.maximum(s_query - s_end, 0.0)
    psi_end = route.heading[-1]
    p = jnp.stack([x, z]) + beyond * ground_forward(psi_end)
    return p, psi, jnp.where(beyond > 0, 0.0, kappa)
