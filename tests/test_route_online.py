"""The route as a soft prior: route fixes against closed forms, the online alignment
recovering a known similarity and lane offset, decimation and the off-route gate."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest

from jaxloc import grp
from jaxloc.grp import RoutePriorConfig

P = RoutePriorConfig(enabled=True).to_params()


def _l_route():
    """A road going north 120 m, then a right-angle turn (radius ~12 m after smoothing) east 120 m."""
    xy = np.array([[0.0, 0.0], [0.0, 120.0], [120.0, 120.0]])
    return grp.prepare_route(xy, 0.5, 6.0), xy


def _pose(x, z, psi):
    """Camera on the ground at (x, z) with heading psi (rad, from +z toward +x)."""
    return jaxlie.SE3.from_rotation_and_translation(jaxlie.SO3.from_y_radians(psi), jnp.array([x, 0.0, z]))


def test_route_fix_on_a_straight_road_is_the_closed_form():
    route, _ = _l_route()
    # 1.75 m right of the northbound road, 3° off its heading, 40 m along
    fix = grp.route_fix(P, route, jnp.array([1.75, 40.0]), math.radians(3.0))
    assert bool(fix.found) and not bool(fix.at_end)
    np.testing.assert_allclose(float(fix.lateral), 1.75, atol=1e-4)
    np.testing.assert_allclose(float(fix.s), 40.0, atol=1e-3)
    np.testing.assert_allclose(np.asarray(fix.foot), [0.0, 40.0], atol=1e-3)
    np.testing.assert_allclose(float(fix.heading_error), math.radians(3.0), atol=1e-5)
    # heading outside the gate (the car drives across the road): no match
    assert not bool(grp.route_fix(P, route, jnp.array([1.75, 40.0]), math.radians(90.0)).found)
    # too far from the road
    assert not bool(grp.route_fix(P, route, jnp.array([40.0, 40.0]), 0.0).found)
    # past the end of the eastbound leg
    assert bool(grp.route_fix(P, route, jnp.array([121.0, 118.0]), math.pi / 2).at_end)


def test_route_fix_on_a_circle_matches_the_radial_distance():
    R = 30.0
    a = np.linspace(0.0, np.pi, 400)
    xy = np.stack([R - R * np.cos(a), R * np.sin(a)], 1)  # a right turn from heading 0 to pi
    route = grp.prepare_route(xy, 0.25, 0.0)
    for ang, off in ((0.6, 1.5), (1.4, -2.0), (2.2, 0.7)):
        # radius R - off about the centre (R, 0): off > 0 is the centre side, the right of a right turn
        c = np.array([R - (R - off) * np.cos(ang), (R - off) * np.sin(ang)])
        fix = grp.route_fix(P, route, jnp.asarray(c, jnp.float32), ang)
        np.testing.assert_allclose(float(fix.lateral), off, atol=0.02)
        np.testing.assert_allclose(float(fix.heading), ang, atol=0.02)
        np.testing.assert_allclose(float(fix.s), R * ang, atol=0.05)


def _drive_points(xy, spacing, offset):
    """Positions `offset` m to the right of the polyline `xy` every `spacing` m, with headings."""
    dense = grp.densify(xy, 0.05)
    d = np.diff(dense, axis=0)
    psi = np.arctan2(d[:, 0], d[:, 1])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(d, axis=1))])[:-1]
    keep = np.searchsorted(s, np.arange(0.0, s[-1] - 1.0, spacing))
    right = np.stack([np.cos(psi), -np.sin(psi)], 1)
    return dense[:-1][keep] + offset * right[keep], psi[keep]


def _similarity(theta, shift, scale, pts):
    return np.asarray(grp.rotate_ground(theta, pts)) * scale + shift


@pytest.mark.parametrize(("theta_deg", "shift", "scale", "offset", "fit_scale"), [
    (3.0, (0.0, 0.0), 1.0, 1.75, False),
    (-2.0, (4.0, -3.0), 1.0, -1.5, False),
    (1.0, (0.0, 0.0), 1.02, 1.75, True),
])  # fmt: skip
def test_online_alignment_recovers_the_route_misalignment(theta_deg, shift, scale, offset, fit_scale):
    """Keyframes driven `offset` right of the true road; the route given to the step is
    the road moved by a known similarity about its start. Fed keyframe by keyframe, the
    fit maps the route back onto the road: lateral residuals at the keyframes vanish."""
    route_true, xy = _l_route()
    th = math.radians(theta_deg)
    xy_wrong = _similarity(th, np.asarray(shift), scale, xy)
    p = RoutePriorConfig(
        enabled=True, align_online=True, align_scale=fit_scale, align_sigma_shift_m=20.0, align_sigma_log_scale=0.1, align_effective_points=64.0
    ).to_params()
    route = grp.prepare_route(xy_wrong, 0.5, 6.0)
    road = np.asarray(route_true.points)[: int(route_true.count)]  # the smoothed road (the car cuts the corner)
    pts, psi = _drive_points(road, 1.0, offset)
    st = grp.alignment_init(64, 2.0)
    update = jax.jit(grp.alignment_update)
    for c, h in zip(pts, psi):
        st = update(p, route, st, _pose(c[0], c[1], h))
    fixed = grp.aligned_route(route, st)
    lat = np.array([float(grp.route_fix(p, fixed, jnp.asarray(c, jnp.float32), h).lateral) for c, h in zip(pts, psi)])
    err = lat - float(st.offset)
    legs = np.linalg.norm(pts - np.array([0.0, 120.0]), axis=1) > 20.0
    print(f"theta {math.degrees(float(st.theta)):.3f} deg, shift {np.asarray(st.shift)}, scale {math.exp(float(st.log_scale)):.4f}, "
          f"offset {float(st.offset):.3f}, |lat - offset| max {np.abs(err[legs]).max():.3f} on the legs, {np.abs(err).max():.3f} at the corner")  # fmt: skip
    assert bool(st.on_route)
    assert int(st.count) <= 64 and float(st.spacing) >= 4.0  # decimated over 240 m
    # the rotation is observable and inverted. On an L, a lane offset on both legs is a
    # diagonal shift except at the corner, and a scale about the start moves the corner
    # along the first leg (unobservable) and across the second (a shift): only what the
    # road's geometry determines is asserted, the residuals
    np.testing.assert_allclose(math.degrees(float(st.theta)), -theta_deg, atol=0.25)
    np.testing.assert_allclose(err[legs], 0.0, atol=0.15)
    assert np.abs(err).max() < 1.0


def test_gate_switches_the_prior_off_on_a_wrong_branch_and_back_on():
    """The route turns right at the corner; the car goes straight on for 40 m, then comes
    back onto the route (a detour): the prior goes off within 3 keyframes of leaving
    and on again once 4 keyframes fit."""
    route, _ = _l_route()
    st = grp.alignment_init(64, 2.0)
    update = jax.jit(grp.alignment_update)
    flags = []
    path = [(1.75, z, 0.0) for z in np.arange(0.0, 150.0, 2.0)]  # straight on past the turn at z=120
    for x, z, h in path:
        st = update(P, route, st, _pose(x, z, h))
        flags.append(bool(st.on_route))
    flags = np.array(flags)
    z = np.array([q[1] for q in path])
    assert flags[z < 100].all()  # on the road before the junction
    assert not flags[z > 140].any()  # off it 20 m after the junction
    # back onto the route's eastbound leg, driving east
    for x in np.arange(30.0, 60.0, 2.0):
        st = update(P, route, st, _pose(x, 118.25, math.pi / 2))
    assert bool(st.on_route)


def test_confidence_scale_spans_one_to_one_plus_gain():
    s = [float(grp.confidence_scale(P, c, 0.015, 0.038)) for c in (0.0, 0.015, 0.0265, 0.038, 0.5)]
    g = float(P.low_confidence_gain)
    np.testing.assert_allclose(s, [1 + g, 1 + g, 1 + g / 2, 1.0, 1.0], rtol=1e-6)


def test_route_prior_config_is_checked():
    for key, bad in (("robust", "l2"), ("align_points", 7), ("sigma_lateral_m", 0.0)):
        with pytest.raises(ValueError, match=key):
            RoutePriorConfig(**{key: bad})


def test_turn_allowance_is_the_closed_form():
    """On a straight there is no heading allowance; on the straight after a bend it is
    `turn_drift` × the bend's angle while the bend is within `turn_memory_m` behind, and
    nothing after; inside a bend of radius R (spread a/R over ±`sigma_along_m` = a) it is
    scaled by σ² / (σ² + (a/R)²)."""
    route, _ = _l_route()  # the bend at s ≈ 120 m, smoothed over a few metres
    sig, a, f, mem = float(P.sigma_heading_rad), float(P.sigma_along_m), float(P.turn_drift), float(P.turn_memory_m)
    fix = grp.route_fix(P, route, jnp.array([1.75, 40.0]), 0.0)  # northbound, 80 m before the bend
    np.testing.assert_allclose(float(fix.heading_allowance), 0.0, atol=1e-6)
    fix = grp.route_fix(P, route, jnp.array([15.0, 118.25]), math.pi / 2)  # eastbound, 15 m after it
    np.testing.assert_allclose(float(fix.heading_allowance), f * math.pi / 2, rtol=1e-3)
    fix = grp.route_fix(P, route, jnp.array([mem + 20.0, 118.25]), math.pi / 2)  # the bend out of memory
    np.testing.assert_allclose(float(fix.heading_allowance), 0.0, atol=1e-6)

    R = 30.0  # a right turn of 180° on a circle
    ang = np.linspace(0.0, np.pi, 400)
    circle = grp.prepare_route(np.stack([R - R * np.cos(ang), R * np.sin(ang)], 1), 0.25, 0.0)
    for q in (1.6, 2.4):  # more than turn_memory_m = 30 m into the bend: a turn of mem / R behind
        c = np.array([R - R * np.cos(q), R * np.sin(q)])
        fix = grp.route_fix(P, circle, jnp.asarray(c, jnp.float32), q)
        fade = sig**2 / (sig**2 + (a / R) ** 2)
        np.testing.assert_allclose(float(fix.heading_allowance), f * mem / R * fade, rtol=5e-3)

    # the gate and the robust loss read the error beyond the allowance
    fix = grp.route_fix(P, route, jnp.array([15.0, 118.25]), math.pi / 2 - math.radians(12.0))
    np.testing.assert_allclose(float(fix.heading_error), -math.radians(12.0), atol=1e-4)
    np.testing.assert_allclose(float(grp.heading_excess(P, fix)), max(math.radians(12.0) - f * math.pi / 2, 0.0) / sig, atol=1e-4)
    assert not bool(grp.off_route_heading(P, fix))  # 12° < 10° + 18° after a 90° bend
    fix = grp.route_fix(P, route, jnp.array([1.75, 40.0]), math.radians(12.0))
    np.testing.assert_allclose(float(grp.heading_excess(P, fix)), math.radians(12.0) / sig, rtol=1e-4)
    assert bool(grp.off_route_heading(P, fix))  # on a long straight 12° is off this road


def test_route_prior_weights_are_the_robust_weights_once():
    """The BA's route prior (the step's `_route_prior`): the heading residual's weight is
    √(Cauchy weight of the heading error beyond the allowance) / its σ, the cross-track
    one √(Cauchy of the cross-track error × Cauchy of the whole heading error) / σ_lat."""
    from jaxloc import slam
    from jaxloc.geometry import Pinhole, StereoRig
    from jaxloc.slam._step import _route_prior

    cfg = slam.MethodConfig(source="oracle", height=64, width=192, route_prior=RoutePriorConfig(enabled=True))
    rig = StereoRig(Pinhole(160.0, 160.0, 95.5, 31.5), 0.24, 64, 192)
    pipe = slam.make_pipeline(cfg, rig, source=slam.OracleSource(rig=rig.downsampled(8), eta=jnp.asarray(1e-3, jnp.float32)))
    params = cfg.to_params()
    route, _ = _l_route()
    align = grp.alignment_init(64, 2.0)
    # three poses: on the northbound straight 6° and 0.8 m off; 15 m after the bend 14°
    # and 1.5 m off (inside the gate widened by the bend); northbound 14° off (outside it)
    poses = [(0.8, 40.0, math.radians(6.0)), (15.0, 118.5, math.pi / 2 + math.radians(14.0)), (0.0, 60.0, math.radians(14.0))]
    T = jaxlie.SE3(jnp.stack([_pose(*q).wxyz_xyz for q in poses]))
    prior, on = _route_prior(pipe, params, route, align, T, jnp.ones(3, bool), jnp.asarray(1.0))
    np.testing.assert_array_equal(np.asarray(on), [True, True, False])
    rp = params.route_prior
    cauchy = lambda e: 1.0 / (1.0 + (e / float(rp.robust_scale)) ** 2)  # noqa: E731
    sig, sig_lat, allow = float(rp.sigma_heading_rad), float(rp.sigma_lateral_m), float(rp.turn_drift) * math.pi / 2
    for k, (e_head, e_lat, allowance) in enumerate(((math.radians(6.0), 0.8, 0.0), (math.radians(14.0), 1.5, allow))):
        head = cauchy(max(e_head - allowance, 0.0) / sig)
        np.testing.assert_allclose(float(prior.w_heading[k]), math.sqrt(head) / sig, rtol=2e-3)
        np.testing.assert_allclose(float(prior.w_lateral[k]), math.sqrt(cauchy(e_head / sig) * cauchy(e_lat / sig_lat)) / sig_lat, rtol=2e-3)
    assert float(prior.w_heading[2]) == 0.0 and float(prior.w_lateral[2]) == 0.0
