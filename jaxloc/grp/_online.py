"""The route as a soft prior: where a pose lies on the road, and the route re-aligned online.

A routing-service polyline knows the road, not where on it the car is. What it gives is
the cross-track position (up to the lane the car drives in) and the heading; the
along-track position it does not give. This module holds the two host-free pieces the
step needs for that prior:

- :func:`route_fix`: the nearest route point among those whose heading is within a gate
  of the pose's (the gate picks the branch where the route passes a place twice), the
  foot point on its tangent, the signed cross-track offset and the heading error.
- :class:`RouteAlignment`, :func:`alignment_update`: the start-only alignment drifts
  with the VO's heading error, so each keyframe the route-to-world ground similarity
  (rotation, shift, optionally scale) and the car's lane offset are re-estimated from a
  history of keyframe positions by robust point-to-line least squares. A gate on the
  newest keyframes' residuals switches the prior off where the car has left the route
  (a wrong branch, the end of the route, a detour) until it is back on it.

Everything is a pure transition over fixed-size arrays, jittable inside the scan.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from jaxloc.config import build_params, param_field, static_field
from jaxloc.geometry import ground_heading, ground_right, ground_xy, wrap_angle
from jaxloc.grp._align import GroundAlignment, align_route
from jaxloc.grp._match import foot_point
from jaxloc.grp._route import Route, route_at

__all__ = [
    "RoutePriorConfig", "RoutePriorParams", "RouteFix", "route_fix", "RouteAlignment", "alignment_init",
    "aligned_route", "alignment_update", "confidence_scale", "off_route_heading", "heading_excess",
]  # fmt: skip

# Gauss-Newton iterations of the alignment fit per keyframe: each re-matches the history
# on the route moved by the last one; the start is last keyframe's estimate, a few cm
# away, so two or three iterations converge (tests/test_route_prior.py).
_ALIGN_ITERS = 3
# the gate looks at the newest keyframes: off the route when at least _GATE_OFF of the
# last _GATE keyframes are outliers, back on when none of them is
_GATE = 4
_GATE_OFF = 3


class RoutePriorParams(eqx.Module):
    """Array-valued route-prior numbers: the ``"param"`` fields of :class:`RoutePriorConfig`
    (documented there; angles in radians here)."""

    sigma_lateral_m: Float[Array, ""]
    sigma_heading_rad: Float[Array, ""]
    robust_scale: Float[Array, ""]
    low_confidence_gain: Float[Array, ""]
    gate_heading_rad: Float[Array, ""]
    gate_distance_m: Float[Array, ""]
    end_margin_m: Float[Array, ""]
    align_online: Bool[Array, ""]
    align_scale: Bool[Array, ""]
    align_spacing_m: Float[Array, ""]
    align_sigma_m: Float[Array, ""]
    align_sigma_theta_rad: Float[Array, ""]
    align_sigma_shift_m: Float[Array, ""]
    align_sigma_offset_m: Float[Array, ""]
    align_sigma_log_scale: Float[Array, ""]
    align_effective_points: Float[Array, ""]
    off_route_m: Float[Array, ""]
    off_route_heading_rad: Float[Array, ""]
    sigma_along_m: Float[Array, ""]
    turn_drift: Float[Array, ""]
    turn_memory_m: Float[Array, ""]
    anchor_sigma_lateral_m: Float[Array, ""]
    anchor_sigma_yaw_rad: Float[Array, ""]


@dataclasses.dataclass(frozen=True)
class RoutePriorConfig:
    """The ``route_prior:`` config section: the route as a soft constraint in BA.

    Static (a different value is a different program): `enabled` (route-prior residuals
    in the windowed BA and, with `in_tracking`, in the motion-only BA of every frame),
    `robust` ("cauchy" or "huber", the loss the residuals' IRLS weights come from),
    `align_points` (positions kept for the online alignment; when full, every other one
    is dropped and the spacing doubles, so the history always spans the whole drive).

    Numbers (role ``"param"``):

    - `sigma_lateral_m`, `sigma_heading_deg`: standard deviations of the cross-track and
      heading residuals at full correspondence confidence.
    - `robust_scale`: the robust loss's scale in units of σ (Cauchy: a 2σ residual gets
      half the weight).
    - `low_confidence_gain`: the prior's information is multiplied by
      ``1 + gain · clip((high − c) / (high − low), 0, 1)``, c the frame's correspondence
      confidence and low/high the heuristics' `confidence_low`/`confidence_high`: where
      the images say less (rain, night), the road says more.
    - `gate_heading_deg`: a pose matches only route points whose heading is within this
      (the branch choice); `gate_distance_m`: and only within this distance (no match,
      no prior).
    - `end_margin_m`: a pose matched within this of the route's last point has run off
      its end: no prior.
    - `align_online`: re-estimate the alignment at every keyframe; `align_scale`: the
      scale too (a map in another unit; off for stereo, metric by construction).
    - `align_spacing_m`: initial spacing of the alignment history (m).
    - `align_sigma_m`: Cauchy scale (m) of the alignment fit's cross-track residuals.
    - `align_sigma_theta_deg`, `align_sigma_shift_m`, `align_sigma_offset_m`,
      `align_sigma_log_scale`: the fit's prior standard deviations of the rotation, the
      shift and the log scale about zero (the start alignment), and of the lane offset
      about the start pose's: they resolve what one straight road leaves open (shift
      across it against lane offset, shift along it).
    - `align_effective_points`: the stored history weighs as at most this many
      independent keyframes (their VO errors are one correlated drift).
    - `off_route_m`, `off_route_heading_deg`: a keyframe whose cross-track residual
      (after the lane offset) or heading error exceeds these, or that matches no route
      point, is an outlier; when most of the newest keyframes are, the car has left the
      route and the prior is off until they all fit again.
    - `turn_drift`, `turn_memory_m`, `sigma_along_m`: a VO comes out of a bend with a
      heading error in proportion to the bend (the learned one falls short of large
      flows by 10–20 %, docs/results.md, "Where the correspondences lose"). For
      `turn_memory_m` after a bend, heading errors up to `turn_drift` × the route's
      heading change over that distance are expected of a car that is on the route
      (:class:`RouteFix`'s `heading_allowance`): they widen the off-route heading gate
      by as much, and the robust loss weighs only the part of a heading error beyond
      them, so the prior takes the error out instead of giving up on the road. Inside
      the bend the allowance is not credited: there the car may be `sigma_along_m`
      along the road from its match (the route does not observe it), so the route
      heading it truly has is uncertain by half the heading change over ±`sigma_along_m`
      (the spread s), and the allowance is scaled by ``σ² / (σ² + s²)``, σ =
      `sigma_heading_deg`: a route drawn a few metres off through a bend reads as a
      heading error there, and crediting it would keep the prior pulling on it.
    - `anchor_sigma_lateral_m`, `anchor_sigma_yaw_deg`: the window's oldest keyframe is
      not held but anchored (:class:`jaxloc.ba.RoutePrior`): per keyframe BA it may move
      across the track and turn by about these while the route holds it; along the
      track, in height, pitch and roll (what the route does not observe) it is held.
    """

    enabled: bool = static_field(False)
    robust: str = static_field("cauchy")
    in_tracking: bool = static_field(True)
    align_points: int = static_field(64)
    sigma_lateral_m: float = param_field(1.0)
    sigma_heading_deg: float = param_field(3.0, name="sigma_heading_rad", convert=math.radians)
    robust_scale: float = param_field(2.0)
    low_confidence_gain: float = param_field(3.0)
    gate_heading_deg: float = param_field(30.0, name="gate_heading_rad", convert=math.radians)
    gate_distance_m: float = param_field(15.0)
    end_margin_m: float = param_field(2.0)
    align_online: bool = param_field(False)
    align_scale: bool = param_field(False)
    align_spacing_m: float = param_field(2.0)
    align_sigma_m: float = param_field(1.0)
    align_sigma_theta_deg: float = param_field(5.0, name="align_sigma_theta_rad", convert=math.radians)
    align_sigma_shift_m: float = param_field(3.0)
    align_sigma_offset_m: float = param_field(3.0)
    align_sigma_log_scale: float = param_field(0.05)
    align_effective_points: float = param_field(4.0)
    off_route_m: float = param_field(5.0)
    off_route_heading_deg: float = param_field(10.0, name="off_route_heading_rad", convert=math.radians)
    sigma_along_m: float = param_field(2.0)
    turn_drift: float = param_field(0.2)
    turn_memory_m: float = param_field(30.0)
    anchor_sigma_lateral_m: float = param_field(0.1)
    anchor_sigma_yaw_deg: float = param_field(0.5, name="anchor_sigma_yaw_rad", convert=math.radians)

    def __post_init__(self):
        if self.robust not in ("cauchy", "huber"):
            raise ValueError(f"robust must be cauchy or huber, got {self.robust!r}")
        if self.align_points < 8 or self.align_points % 2:
            raise ValueError(f"align_points must be even and >= 8, got {self.align_points}")
        for name in ("sigma_lateral_m", "sigma_heading_deg", "robust_scale", "gate_heading_deg", "gate_distance_m",
                     "align_spacing_m", "align_sigma_m", "align_sigma_theta_deg", "align_sigma_shift_m",
                     "align_sigma_offset_m", "align_sigma_log_scale", "off_route_m", "off_route_heading_deg",
                     "anchor_sigma_lateral_m", "anchor_sigma_yaw_deg"):  # fmt: skip
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("low_confidence_gain", "end_margin_m", "sigma_along_m", "turn_drift", "turn_memory_m"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")

    def to_params(self, dtype=jnp.float32) -> RoutePriorParams:
        return build_params(self, RoutePriorParams, dtype)


def confidence_scale(params: RoutePriorParams, confidence, low, high) -> Float[Array, ""]:
    """The information factor ``1 + gain · clip((high − c) / (high − low), 0, 1)``."""
    u = jnp.clip((high - confidence) / jnp.maximum(high - low, 1e-9), 0.0, 1.0)
    return 1.0 + params.low_confidence_gain * u


class RouteFix(eqx.Module):
    """Where a ground pose lies relative to the route.

    **Fields:** `foot` (2,) the foot point on the route (world x, z); `heading` () the
    route heading there (rad); `s` () its arc length (m); `lateral` () the pose's signed
    offset from it, positive to the right of the route direction (m); `heading_error`
    () pose heading minus route heading, wrapped (rad); `heading_allowance` () the
    heading error expected of a car on the route after the bend behind it, `turn_drift`
    × the route's heading change over the last `turn_memory_m` (rad), not credited
    inside a bend (see :class:`RoutePriorConfig`); `heading_sigma` () the standard
    deviation of the heading residual: `sigma_heading_rad` and the route's own heading
    error (:class:`Route`'s `heading_sigma`) in quadrature;
    `found` () a route point within the heading and distance
    gates exists; `at_end` () the foot point is within the end margin of the route's
    last point (the car may have run off it).
    """

    foot: Float[Array, "2"]
    heading: Float[Array, ""]
    s: Float[Array, ""]
    lateral: Float[Array, ""]
    heading_error: Float[Array, ""]
    heading_allowance: Float[Array, ""]
    heading_sigma: Float[Array, ""]
    found: Bool[Array, ""]
    at_end: Bool[Array, ""]


def off_route_heading(params: RoutePriorParams, fix: RouteFix) -> Bool[Array, "*batch"]:
    """The pose's heading says it is not on this road: its error exceeds
    `off_route_heading_rad` widened by the bend behind it (`heading_allowance`)."""
    return jnp.abs(fix.heading_error) > params.off_route_heading_rad + fix.heading_allowance


def heading_excess(params: RoutePriorParams, fix: RouteFix) -> Float[Array, "*batch"]:
    """The heading error beyond what the bend behind explains, in units of the
    residual's `heading_sigma`: what the robust loss weighs (zero within `heading_allowance`)."""
    return jnp.maximum(jnp.abs(fix.heading_error) - fix.heading_allowance, 0.0) / fix.heading_sigma


def route_fix(
    params: RoutePriorParams, route: Route, p_xy: Float[ArrayLike, "2"], heading: Float[ArrayLike, ""]
) -> RouteFix:
    """Match ground position `p_xy` ``(x, z)`` with `heading` (rad) on `route`: the nearest
    route point among those within `gate_heading_rad` of the heading, refined to the foot
    point on the route between its neighbours."""
    p = jnp.asarray(p_xy, route.points.dtype)
    heading = jnp.asarray(heading, p.dtype)
    valid = route.valid_mask()
    d2 = jnp.sum((route.points - p) ** 2, axis=-1)
    cand = valid & (jnp.abs(wrap_angle(heading - route.heading)) <= params.gate_heading_rad)
    i = jnp.argmin(jnp.where(cand, d2, jnp.inf))
    found = jnp.any(cand) & (d2[i] <= params.gate_distance_m**2) & (route.count >= 2)
    last = jnp.maximum(route.count - 1, 0)
    s, foot, psi_s, lateral = foot_point(route, p, i)
    psi_at = lambda d: route_at(route, s + d)[1]  # noqa: E731 (unwrapped: differences are turns)
    spread = 0.5 * jnp.abs(psi_at(params.sigma_along_m) - psi_at(-params.sigma_along_m))
    # in the bend itself the along-track uncertainty (the spread) explains a heading
    # error as well as the VO's drift does; crediting the drift there would keep the
    # prior on a route drawn a few metres off (tests/test_route_faults.py, the route
    # shifted 5 m: ATE 0.43 m faded, 1.08 m unfaded, 0.32 m without the route), so it
    # fades in as the route straightens
    fade = params.sigma_heading_rad**2 / (params.sigma_heading_rad**2 + spread**2)
    allowance = params.turn_drift * jnp.abs(psi_s - psi_at(-params.turn_memory_m)) * fade
    route_sigma = jnp.interp(s, route.s, route.heading_sigma)
    return RouteFix(
        foot=foot,
        heading=psi_s,
        s=s,
        lateral=lateral,
        heading_error=wrap_angle(heading - psi_s),
        heading_allowance=allowance,
        # where the route's vertices are exact this is sigma_heading_rad to the bit
        heading_sigma=jnp.where(route_sigma > 0, jnp.sqrt(params.sigma_heading_rad**2 + route_sigma**2), params.sigma_heading_rad),
        found=found,
        at_end=s >= route.s[last] - params.end_margin_m,
    )


class RouteAlignment(eqx.Module):
    """The online route alignment (a scan state; M = `align_points`).

    The route given to the step was aligned at the start (:mod:`jaxloc.grp._align`);
    this is a correction on top, ``p' = a + shift + exp(log_scale) R(θ) (p − a)`` with
    pivot ``a`` the route's first point, plus the car's lane offset.

    **Fields:**

    - `points` (M, 2), `heading` (M,): the keyframe history the fit reads (world ground
      positions and headings), `count` (), `spacing` () (m, doubles at each decimation).
    - `theta` (), `shift` (2,), `log_scale` (): the correction; `offset` () the lane
      offset (m, positive right of the route); `offset0` () the first keyframe's
      cross-track offset, where the lane offset's regulariser is centred (the start
      pose is the one the VO has not yet drifted from, and no prior has moved).
    - `recent_bad` (4,): outlier flags of the newest keyframes (the gate's input);
      `recent_fit` (4, 5): the correction (θ, shift, log scale, offset) before each of
      their updates, the one reverted to when the gate goes off; `on_route` (): the
      prior is on.
    - `residual` (): the newest keyframe's cross-track residual after the offset (m).
    """

    points: Float[Array, "M 2"]
    heading: Float[Array, " M"]
    count: Int[Array, ""]
    spacing: Float[Array, ""]
    theta: Float[Array, ""]
    shift: Float[Array, "2"]
    log_scale: Float[Array, ""]
    offset: Float[Array, ""]
    offset0: Float[Array, ""]
    recent_bad: Bool[Array, " G"]
    recent_fit: Float[Array, "G 5"]
    on_route: Bool[Array, ""]
    residual: Float[Array, ""]


def alignment_init(size: int = 64, spacing: float = 2.0, dtype=jnp.float32) -> RouteAlignment:
    """No history, no correction, the prior on (the start alignment is trusted)."""
    z = jnp.zeros((), dtype)
    return RouteAlignment(
        points=jnp.zeros((size, 2), dtype),
        heading=jnp.zeros(size, dtype),
        count=jnp.asarray(0, jnp.int32),
        spacing=jnp.asarray(spacing, dtype),
        theta=z,
        shift=jnp.zeros(2, dtype),
        log_scale=z,
        offset=z,
        offset0=z,
        recent_bad=jnp.zeros(_GATE, bool),
        recent_fit=jnp.zeros((_GATE, 5), dtype),
        on_route=jnp.asarray(True),
        residual=z,
    )


def _correction(route: Route, theta, shift, log_scale) -> GroundAlignment:
    a = route.points[0]
    return GroundAlignment(theta=theta, anchor_local=a, anchor_world=a + shift, log_scale=log_scale)


def aligned_route(route: Route, state: RouteAlignment) -> Route:
    """`route` moved by the state's correction (an O(N) map, cheap beside one BA)."""
    return align_route(route, _correction(route, state.theta, state.shift, state.log_scale))


def _push(state: RouteAlignment, p, psi) -> RouteAlignment:
    M = state.points.shape[0]
    last = jnp.maximum(state.count - 1, 0)
    far = (state.count == 0) | (jnp.linalg.norm(p - state.points[last]) >= state.spacing)
    full = state.count >= M

    def decimated(x):  # every other position kept, in order, in the first half
        x2 = x[0::2]
        return jnp.concatenate([x2, jnp.zeros_like(x2)], axis=0)

    pts, hd = state.points, state.heading
    count, spacing = state.count, state.spacing
    do_dec = far & full
    pts = jnp.where(do_dec, decimated(pts), pts)
    hd = jnp.where(do_dec, decimated(hd), hd)
    count = jnp.where(do_dec, M // 2, count)
    spacing = jnp.where(do_dec, 2.0 * spacing, spacing)
    k = jnp.minimum(count, M - 1)
    pts = jnp.where(far, pts.at[k].set(p), pts)
    hd = jnp.where(far, hd.at[k].set(psi), hd)
    count = jnp.where(far, count + 1, count)
    return eqx.tree_at(lambda s: (s.points, s.heading, s.count, s.spacing), state, (pts, hd, count.astype(jnp.int32), spacing))


def _vector(state: RouteAlignment) -> Float[Array, "5"]:
    return jnp.concatenate([state.theta[None], state.shift, state.log_scale[None], state.offset[None]])


def _with_vector(state: RouteAlignment, x) -> RouteAlignment:
    return eqx.tree_at(lambda s: (s.theta, s.shift, s.log_scale, s.offset), state, (x[0], x[1:3], x[3], x[4]))


def _fit(params: RoutePriorParams, route: Route, state: RouteAlignment) -> RouteAlignment:
    """Robust Gauss–Newton on (θ, shift, log scale, offset) over the stored history.

    Every stored keyframe enters with a Cauchy weight of its residual (scale
    `align_sigma_m`): a route that is off by a few metres everywhere is still pulled
    onto the road (equal small weights solve the same least squares), while the few
    keyframes of a detour weigh little against the many on the route.
    """
    M = state.points.shape[0]
    use = jnp.arange(M) < state.count
    x = _vector(state)
    inv_var = jnp.stack([
        1.0 / params.align_sigma_theta_rad**2,
        1.0 / params.align_sigma_shift_m**2,
        1.0 / params.align_sigma_shift_m**2,
        jnp.where(params.align_scale, 1.0 / params.align_sigma_log_scale**2, 1e8),
        1.0 / params.align_sigma_offset_m**2,
    ])  # fmt: skip

    def iteration(x, _):
        r = align_route(route, _correction(route, x[0], x[1:3], x[3]))
        fix = jax.vmap(lambda p, h: route_fix(params, r, p, h))(state.points, state.heading)
        e = fix.lateral - x[4]
        w = use & fix.found & ~fix.at_end
        w = w / (1.0 + (e / params.align_sigma_m) ** 2) / params.align_sigma_m**2  # Cauchy IRLS weight
        # the history counts as at most `align_effective_points` observations: the VO's
        # errors at consecutive keyframes are one drift, not independent, and a fit that
        # trusted them all would follow the drift the prior is there to remove
        w = w * jnp.minimum(1.0, params.align_effective_points / jnp.maximum(jnp.sum(w > 0), 1))
        right = ground_right(fix.heading)
        v = fix.foot - (route.points[0] + x[1:3])  # from the moved pivot
        # the route moved by (dθ about the pivot, shift d, scale ds) moves the foot point by
        # dθ·(v_z, −v_x) + d + ds·v; the lateral offset falls by its right component
        J = -jnp.stack([jnp.sum(right * jnp.stack([v[:, 1], -v[:, 0]], -1), -1), right[:, 0], right[:, 1], jnp.sum(right * v, -1), jnp.ones_like(e)], -1)
        H = jnp.einsum("m,ma,mb->ab", w, J, J) + jnp.diag(inv_var)
        g = jnp.einsum("m,ma,m->a", w, J, e) + inv_var * (x - x0)
        dx = jnp.linalg.solve(H, -g)
        return jnp.where(jnp.all(jnp.isfinite(dx)), x + dx, x), None

    x0 = jnp.zeros(5, x.dtype).at[4].set(state.offset0)
    x, _ = jax.lax.scan(iteration, x, None, length=_ALIGN_ITERS)
    return _with_vector(state, jnp.where(params.align_online & (state.count >= 3), x, _vector(state)))


def alignment_update(params: RoutePriorParams, route: Route, state: RouteAlignment, T_world_cam: jaxlie.SE3) -> RouteAlignment:
    """After a keyframe's pose is final: judge it against the route, store it, refit, gate.

    The keyframe is stored and, while the prior is on, the alignment refitted; then, on
    the refitted route, it is an outlier when it matches no route point, has run off the route's end, or its
    cross-track residual (after the lane offset) or heading error exceeds `off_route_m`
    / `off_route_heading_rad`. The prior goes off when at least 3 of the last 4
    keyframes are outliers (the alignment then reverts to the fit from before them) and
    comes back when none is.
    """
    p = ground_xy(T_world_cam)
    psi = ground_heading(T_world_cam)

    def judge(st):
        fix = route_fix(params, aligned_route(route, st), p, psi)
        e = fix.lateral - st.offset
        bad = ~fix.found | fix.at_end | (jnp.abs(e) > params.off_route_m) | off_route_heading(params, fix)
        return bad, jnp.where(fix.found, e, 0.0)

    first = state.count == 0
    fix0 = route_fix(params, route, p, psi)
    off0 = jnp.where(first & fix0.found, fix0.lateral, state.offset0)
    state = eqx.tree_at(lambda s: (s.offset0, s.offset), state, (off0, jnp.where(first, off0, state.offset)))
    x_before = _vector(state)
    pushed = _push(state, p, psi)
    # off the route the fit is frozen: a detour's keyframes would otherwise drag the
    # route along the road after them (along-track only the regulariser holds it)
    state = jax.tree.map(lambda a, b: jnp.where(state.on_route, a, b), _fit(params, route, pushed), pushed)
    bad, e = judge(state)
    bad = bad & (state.count >= 3)  # before the first fit the start alignment is trusted
    recent = jnp.concatenate([state.recent_bad[1:], bad[None]])
    fits = jnp.concatenate([state.recent_fit[1:], x_before[None]])
    n_bad = recent.sum()
    on = jnp.where(state.on_route, n_bad < _GATE_OFF, n_bad == 0)
    # going off: back to the fit from before the newest keyframes, which has not
    # followed them off the road
    state = _with_vector(state, jnp.where(state.on_route & ~on, fits[0], _vector(state)))
    return eqx.tree_at(lambda s: (s.recent_bad, s.recent_fit, s.on_route, s.residual), state, (recent, fits, on, e))
