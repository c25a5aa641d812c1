"""The route as a fixed-size pytree, its host-side preparation and arc-length lookup.

Ground coordinates are the SLAM world's ``(x, z)`` (m) once aligned (see
:mod:`jaxloc.grp._align`), or a local east/north frame before: ``(x, z) ≅ (east, north)``
keeps the handedness, so a heading measured from +z toward +x is a compass bearing.
"""

from __future__ import annotations

import heapq
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from jaxloc.geometry import ground_forward

__all__ = ["Route", "prepare_route", "drop_zigzags", "densify", "smooth", "route_headings", "route_at"]


class Route(eqx.Module):
    """A densified, smoothed route padded to a fixed length N (a scan constant).

    **Fields:**

    - `points`: (N, 2) ground positions ``(x, z)`` (m). Rows ``>= count`` repeat the
      last valid point.
    - `heading`: (N,) heading (rad, from +z toward +x) of the route direction at each
      point, *unwrapped* (continuous along the route, so it can be interpolated).
    - `s`: (N,) arc length from the start (m), non-decreasing; padding repeats the end.
    - `curvature`: (N,) signed curvature dψ/ds (1/m), positive for a right turn.
    - `heading_sigma`: (N,) standard deviation (rad) of the route's own heading: a
      polyline's heading between two vertices is their chord's, and vertices off the
      road by ε each turn a chord of length L by ``atan(√2 ε / L)`` (see
      :func:`prepare_route`).
    - `count`: () number of valid points (≥ 2).
    """

    points: Float[Array, "N 2"]
    heading: Float[Array, " N"]
    s: Float[Array, " N"]
    curvature: Float[Array, " N"]
    heading_sigma: Float[Array, " N"]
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


def _distance_to_chord(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (m) of points `p` (..., 2) from the segments a–b (broadcast)."""
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def drop_zigzags(xy: np.ndarray, tolerance_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The polyline (M, 2) without its zig-zags.

    A vertex where the line turns, while neither neighbour turns the same way, and that
    lies within `tolerance_m` (m) of its neighbours' chord is drawing noise, not road
    geometry: it is dropped (the one nearest its chord first, until none is left), and
    every vertex dropped stays within `tolerance_m` of the chord that replaces it. A
    curve or a corner drawn with several vertices turns one way at consecutive
    vertices and is kept whatever their spacing; collinear vertices (no turn) and the
    end points are kept.

    Returns the kept vertices (K, 2) and, per kept segment (K − 1,), whether it
    replaced dropped vertices (its heading is then the chord of two noisy vertices).
    ``tolerance_m <= 0`` drops nothing.
    """
    P = _dedupe(np.asarray(xy, np.float64))
    M = len(P)
    prev, nxt = np.arange(M) - 1, np.arange(M) + 1
    alive = np.ones(M, bool)
    after: list[list[np.ndarray]] = [[] for _ in range(M)]  # dropped vertices between v and nxt[v]
    version = np.zeros(M, int)

    def turn(v):  # no turn at the end points, nor at collinear ones (float noise)
        if v <= 0 or v >= M - 1:
            return 0.0
        a, b = P[v] - P[prev[v]], P[nxt[v]] - P[v]
        t = math.atan2(a[0] * b[1] - a[1] * b[0], float(np.dot(a, b)))  # signed: only signs are compared
        return t if abs(t) > 1e-9 else 0.0

    def candidate(v):  # the distance that ranks v, or None
        if not (0 < v < M - 1) or not alive[v]:
            return None
        t = turn(v)
        if t == 0.0 or t * turn(prev[v]) > 0.0 or t * turn(nxt[v]) > 0.0:
            return None  # straight on, or one turn of a curve
        inside = np.stack([P[v]] + after[prev[v]] + after[v])
        d = float(np.max(_distance_to_chord(inside, P[prev[v]], P[nxt[v]])))
        return d if d <= tolerance_m else None

    heap: list[tuple[float, int, int]] = []

    def push(v):
        version[v] += 1
        d = candidate(v)
        if d is not None:
            heapq.heappush(heap, (d, v, int(version[v])))

    if tolerance_m > 0.0:
        for v in range(1, M - 1):
            push(v)
    while heap:  # the vertex nearest its chord first (the first of equals)
        _, v, ver = heapq.heappop(heap)
        if ver != version[v] or not alive[v]:
            continue
        p, n = prev[v], nxt[v]
        after[p] = after[p] + [P[v]] + after[v]
        nxt[p], prev[n], alive[v] = n, p, False
        for u in (prev[p], p, n, nxt[n]):  # the turns and chords a drop changes
            if 0 < u < M - 1 and alive[u]:
                push(u)
    keep = np.flatnonzero(alive)
    return P[keep].copy(), np.array([len(after[v]) > 0 for v in keep[:-1]], bool)


def _chord_sigma(vertices: np.ndarray, merged: np.ndarray, s_dense: np.ndarray, tolerance_m: float) -> np.ndarray:
    """The route's heading σ (rad) at each arc length of `s_dense` (a resampling of
    polyline `vertices`, mapped onto it by proportion: smoothing shortens it slightly):
    ``atan(√2 ε / L)`` on a segment of length L that replaced dropped vertices
    (`merged`), ε = `tolerance_m`; zero on the others (drawn as the road runs)."""
    s_v = _arc_length(vertices)
    seg = np.maximum(np.diff(s_v), 1e-9)
    u = np.asarray(s_dense, np.float64) * (s_v[-1] / max(float(s_dense[-1]), 1e-12))
    k = np.clip(np.searchsorted(s_v, u, side="right") - 1, 0, len(seg) - 1)
    return np.where(merged[k], np.arctan(math.sqrt(2.0) * max(tolerance_m, 0.0) / seg[k]), 0.0)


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
    xy: np.ndarray,
    spacing_m: float = 0.5,
    smooth_window_m: float = 6.0,
    max_points: int = 0,
    dtype=jnp.float32,
    zigzag_m: float = 0.0,
) -> Route:
    """De-zig-zag, densify, smooth and pad a ground polyline (M, 2) ``(x, z)`` (m) into a
    :class:`Route`.

    A routing service draws a straight street as a zig-zag of vertices a few metres
    apart, each off the road by a few decimetres, and their chords turn by several
    degrees where the road does not. With vertices off the road by up to `zigzag_m`,
    the vertices of such zig-zags within twice that of their neighbours' chord are
    dropped (:func:`drop_zigzags`); the chords that replace them
    are the route's headings there, uncertain by `heading_sigma` = ``atan(√2 · zigzag_m /
    L)`` for a chord of length L (0 elsewhere, and everywhere with `zigzag_m` 0). The
    route is then densified to `spacing_m`, smoothed by a moving average
    `smooth_window_m` long, re-densified (smoothing shortens corners), and padded to
    `max_points` (0 = next power of two ≥ its length, at least 256). Raises
    ``ValueError`` for fewer than two distinct points or when the route needs more than
    `max_points`.
    """
    xy = _dedupe(np.asarray(xy, np.float64))
    if len(xy) < 2:
        raise ValueError("a route needs at least 2 distinct points")
    # a vertex off the road by ε between two off it by ε the other way is 2ε from their chord
    xy, merged = drop_zigzags(xy, 2.0 * zigzag_m)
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
    sigma = _chord_sigma(xy, merged, s, zigzag_m)
    pad = size - n
    return Route(
        points=jnp.asarray(np.concatenate([dense, np.repeat(dense[-1:], pad, 0)]), dtype),
        heading=jnp.asarray(np.concatenate([heading, np.full(pad, heading[-1])]), dtype),
        s=jnp.asarray(np.concatenate([s, np.full(pad, s[-1])]), dtype),
        curvature=jnp.asarray(np.concatenate([curvature, np.zeros(pad)]), dtype),
        heading_sigma=jnp.asarray(np.concatenate([sigma, np.full(pad, sigma[-1])]), dtype),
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
