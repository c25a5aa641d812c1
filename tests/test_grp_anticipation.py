"""Matching, motion models, anticipation (GRP vs constant velocity), CGRP, jit/vmap."""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest

from jaxloc import grp
from jaxloc.geometry import ground_heading, ground_xy, menger_curvature, wrap_angle

N = 1024  # every test route is padded to this: one compilation per jitted function
PARAMS = grp.GrpConfig().to_params()
_match = jax.jit(grp.match_route)
_anticipate = jax.jit(grp.anticipate)


def _pose(x, z, psi, y=0.0, pitch=0.0, roll=0.0):
    f = jnp.float32
    R = jaxlie.SO3.from_y_radians(f(psi)) @ jaxlie.SO3.from_x_radians(f(pitch)) @ jaxlie.SO3.from_z_radians(f(roll))
    return jaxlie.SE3.from_rotation_and_translation(R, jnp.array([x, y, z], dtype=jnp.float32))


_init = jax.jit(grp.history_init, static_argnames="size")
_push = jax.jit(grp.history_push)


def _history(poses, times):
    h = _init(poses[0], times[0])
    for T, t in zip(poses[1:], times[1:]):
        h = _push(h, T, t)
    return h


def _always(cfg: grp.GrpConfig) -> grp.GrpParams:
    """Params whose curvature test always passes (GRP on a straight, for closed forms)."""
    return eqx.tree_at(lambda p: p.curvature_threshold, cfg.to_params(), jnp.asarray(-1.0))


def _route(xy, smooth_m=0.0):
    return grp.prepare_route(np.asarray(xy, float), 0.5, smooth_m, N)


# --- Menger curvature and the motion models -----------------------------------------------


def test_menger_curvature_on_a_circle(rng):
    with jax.enable_x64(True):
        for R in (5.0, 12.0, 80.0):
            a = np.sort(rng.uniform(0, 2 * np.pi, 3))
            c = rng.normal(size=2) * 10
            p = c + R * np.stack([np.sin(a), np.cos(a)], 1)
            np.testing.assert_allclose(menger_curvature(*map(jnp.asarray, p)), 1.0 / R, rtol=1e-10)
            # the same through keyframe poses (ground x–z of the camera centres)
            poses = [_pose(float(x), float(z), 0.0, y=1.3) for x, z in p]
            h = _history(poses, [0.0, 0.1, 0.2])
            np.testing.assert_allclose(grp.history_curvature(h), 1.0 / R, rtol=1e-5)
    # collinear -> 0, fewer than three keyframes -> 0
    h = _history([_pose(0, 0, 0), _pose(0, 1, 0), _pose(0, 2, 0)], [0.0, 0.1, 0.2])
    assert float(grp.history_curvature(h)) == 0.0
    h = _history([_pose(0, 0, 0), _pose(1, 1, 0)], [0.0, 0.1])
    assert float(grp.history_curvature(h)) == 0.0


def test_constant_acceleration_speed_is_exact():
    with jax.enable_x64(True):
        params = grp.GrpConfig(max_accel=10.0).to_params(jnp.float64)
        v0, a = 5.0, 1.5
        ts = np.array([0.0, 0.3, 0.55])  # uneven intervals
        s = v0 * ts + 0.5 * a * ts**2
        poses = [jaxlie.SE3.from_translation(jnp.array([0.0, 0.0, si])) for si in s]
        h = _history(poses, ts)
        for tq in (0.55, 0.8, 1.1):
            np.testing.assert_allclose(grp.constant_acceleration_speed(params, h, tq), v0 + a * tq, rtol=1e-12)
            d_true = (v0 * tq + 0.5 * a * tq**2) - s[-1]
            np.testing.assert_allclose(grp.path_distance(params, h, tq), d_true, rtol=1e-12)
        # the acceleration bound: |a| clipped to max_accel
        p2 = grp.GrpConfig(max_accel=0.5).to_params(jnp.float64)
        v_b = (s[2] - s[1]) / (ts[2] - ts[1])
        tm_b = 0.5 * (ts[1] + ts[2])
        np.testing.assert_allclose(grp.constant_acceleration_speed(p2, h, 1.0), v_b + 0.5 * (1.0 - tm_b), rtol=1e-12)
        # two keyframes: constant speed; one: zero
        h2 = _history(poses[:2], ts[:2])
        np.testing.assert_allclose(grp.constant_acceleration_speed(params, h2, 1.0), s[1] / ts[1], rtol=1e-12)
        assert float(grp.constant_acceleration_speed(params, _history(poses[:1], ts[:1]), 1.0)) == 0.0


def test_constant_velocity_is_exact_on_an_arc():
    with jax.enable_x64(True):
        params = grp.GrpConfig().to_params(jnp.float64)
        R, v = 20.0, 8.0  # right turn: heading = s / R

        def on_arc(t):
            s = v * t
            return jaxlie.SE3.from_rotation_and_translation(
                jaxlie.SO3.from_y_radians(s / R), jnp.array([R - R * math.cos(s / R), 0.0, R * math.sin(s / R)])
            )

        h = _history([on_arc(0.0), on_arc(0.2), on_arc(0.45)], [0.0, 0.2, 0.45])
        T = grp.constant_velocity(params, h, 0.8)
        np.testing.assert_allclose(T.as_matrix(), on_arc(0.8).as_matrix(), atol=1e-10)


def test_history_push_and_replace_last():
    P = [_pose(0, float(i), 0) for i in range(5)]
    h = _history(P[:4], [0.0, 0.1, 0.2, 0.3])
    assert int(h.count) == 3
    np.testing.assert_allclose(h.t, [0.1, 0.2, 0.3], atol=1e-7)
    np.testing.assert_allclose(h.T_world_cam.translation()[:, 2], [1, 2, 3], atol=1e-7)
    h2 = grp.history_push(h, P[4], 0.4, replace_last=True)  # the last keyframe was culled
    np.testing.assert_allclose(h2.t, [0.1, 0.2, 0.4], atol=1e-7)
    np.testing.assert_allclose(h2.T_world_cam.translation()[:, 2], [1, 2, 4], atol=1e-7)
    T_last, t_last = grp.history_last(h2)
    assert float(t_last) == pytest.approx(0.4) and float(T_last.translation()[2]) == pytest.approx(4.0)


# --- matching ----------------------------------------------------------------------------


def _u_turn_route():
    # north along x = 0, a U-turn of radius 2 m, back south along x = 4
    a = np.linspace(0, np.pi, 40)
    return np.concatenate(
        [
            np.stack([np.zeros(41), np.linspace(0, 40, 41)], 1),
            np.stack([2 - 2 * np.cos(a), 40 + 2 * np.sin(a)], 1)[1:],
            np.stack([np.full(41, 4.0), np.linspace(40, 0, 41)], 1)[1:],
        ]
    )


def test_matching_u_turn_picks_the_branch_by_heading():
    route = _route(_u_turn_route())
    s_back0 = 40.0 + 2 * np.pi  # arc length where the return leg starts
    # 2.5 m east of the outbound leg, nearer the return leg (1.5 m), but heading north
    m = _match(PARAMS, route, jnp.array([2.5, 20.0]), 0.0)
    assert float(m.s) == pytest.approx(20.0, abs=0.05)
    assert float(m.lateral) == pytest.approx(2.5, abs=1e-3)  # right of a northbound route is east
    assert not bool(m.widened)
    # the same place heading south: the return leg, 1.5 m to its right (west)
    m = _match(PARAMS, route, jnp.array([2.5, 20.0]), math.pi)
    assert float(m.s) == pytest.approx(s_back0 + 20.0, abs=0.1)
    assert float(m.lateral) == pytest.approx(1.5, abs=1e-3)
    # 5° off: no point within 1°, widened to 10°, still the right branch
    m = _match(PARAMS, route, jnp.array([2.5, 20.0]), math.radians(-5.0))
    assert bool(m.widened) and not bool(m.fallback)
    assert float(m.s) == pytest.approx(20.0, abs=0.05)
    # nothing within 10° either: flagged fallback, nearest point overall
    m = _match(PARAMS, route, jnp.array([3.0, 20.0]), math.radians(-90.0))  # west: not on the route
    assert bool(m.fallback) and float(m.s) > s_back0


def test_matching_at_a_crossing():
    # east along z = 0 through the origin, round a block, then north along x = 0 through it
    xy = np.array([[-30.0, 0.0], [30.0, 0.0], [30.0, -30.0], [0.0, -30.0], [0.0, 30.0]])
    route = _route(xy, smooth_m=6.0)
    p = jnp.array([0.4, -0.3])
    east = _match(PARAMS, route, p, math.pi / 2)
    north = _match(PARAMS, route, p, 0.0)
    assert float(east.s) == pytest.approx(30.4, abs=0.1)
    assert float(east.lateral) == pytest.approx(0.3, abs=1e-2)  # right of eastbound is south
    # northbound leg starts at arc length 60 + 30 + 30 = 120 minus what smoothing cut off
    assert 140.0 < float(north.s) < 152.0
    assert float(north.lateral) == pytest.approx(0.4, abs=1e-2)
    # the paper's rule alone (no refinement) still picks the same branches
    p0 = grp.GrpConfig(match_refine_m=0.0).to_params()
    assert abs(float(_match(p0, route, p, math.pi / 2).s) - float(east.s)) < 0.5
    assert abs(float(_match(p0, route, p, 0.0).s) - float(north.s)) < 0.5


# --- anticipation --------------------------------------------------------------------------


def test_pose_on_ground_keeps_height_pitch_and_roll():
    T = _pose(1.0, 2.0, 0.3, y=-1.65, pitch=0.05, roll=-0.02)
    T2 = grp.pose_on_ground(T, jnp.array([5.0, 7.0]), 1.2)
    np.testing.assert_allclose(ground_xy(T2), [5.0, 7.0], atol=1e-6)
    assert float(T2.translation()[1]) == pytest.approx(-1.65)
    assert float(ground_heading(T2)) == pytest.approx(1.2, abs=1e-5)
    # the rotation relative to its own yaw is unchanged
    tilt = lambda X, psi: (jaxlie.SO3.from_y_radians(-psi) @ X.rotation()).as_matrix()  # noqa: E731
    np.testing.assert_allclose(tilt(T2, 1.2), tilt(T, 0.3), atol=1e-6)


def _straight_drive_history(offset=1.5):
    """Keyframes driving north along x = 0 at 10 m/s, route along x = -offset."""
    poses = [_pose(0.0, 10.0 * t, 0.0, y=0.2) for t in (0.0, 0.2, 0.4)]
    route = _route(np.array([[-offset, -5.0], [-offset, 200.0]]))
    return _history(poses, [0.0, 0.2, 0.4]), route


def test_grp_on_an_offset_straight_route():
    h, route = _straight_drive_history()
    pred = _anticipate(_always(grp.GrpConfig()), route, h, 0.65)
    assert bool(pred.used_grp)
    np.testing.assert_allclose(pred.T_world_cam.translation(), [0.0, 0.2, 6.5], atol=2e-4)
    assert float(pred.speed) == pytest.approx(10.0, rel=1e-5)
    assert float(pred.match.lateral) == pytest.approx(1.5, abs=1e-4)
    # without the lateral offset, the prediction lies on the route line
    pred = _anticipate(_always(grp.GrpConfig(keep_lateral_offset=False)), route, h, 0.65)
    np.testing.assert_allclose(pred.T_world_cam.translation(), [-1.5, 0.2, 6.5], atol=2e-4)
    # the default threshold: straight -> motion model, and GRP disabled -> motion model
    for p in (PARAMS, _always(grp.GrpConfig(enabled=False))):
        pred = _anticipate(p, route, h, 0.65)
        assert not bool(pred.used_grp)
        np.testing.assert_allclose(pred.T_world_cam.as_matrix(), pred.T_world_cam_motion.as_matrix())
    # an empty route (MDS run) never predicts
    pred = _anticipate(_always(grp.GrpConfig()), grp.empty_route(N), h, 0.65)
    assert not bool(pred.used_grp)


def test_cgrp_halves_the_displacement():
    h, route = _straight_drive_history()
    full = _anticipate(_always(grp.GrpConfig(keep_lateral_offset=False)), route, h, 0.65)
    half = _anticipate(_always(grp.GrpConfig(conservative=True, keep_lateral_offset=False)), route, h, 0.65)
    T_last, _ = grp.history_last(h)
    d_full = (T_last.inverse() @ full.T_world_cam).log()
    d_half = (T_last.inverse() @ half.T_world_cam).log()
    np.testing.assert_allclose(d_half, 0.5 * d_full, atol=2e-5)
    np.testing.assert_allclose(
        half.T_world_cam.translation() - T_last.translation(),
        0.5 * (full.T_world_cam.translation() - T_last.translation()),
        atol=2e-3,  # a geodesic, not a straight half: close for small rotations
    )


def test_curvature_switch_at_threshold():
    # three keyframes on circles of radius 15 (0.067 1/m) and 25 (0.04 1/m)
    route = _route(np.array([[0.0, -5.0], [0.0, 100.0]]))
    for R, expect in ((15.0, True), (25.0, False)):
        poses = [_pose(R - R * math.cos(s / R), R * math.sin(s / R), s / R) for s in (0.0, 2.0, 4.0)]
        pred = _anticipate(PARAMS, route, _history(poses, [0.0, 0.2, 0.4]), 0.6)
        assert float(pred.curvature) == pytest.approx(1 / R, rel=1e-3)
        assert bool(pred.used_grp) is expect


def test_anticipate_jitted_and_vmapped_over_two_configs():
    h, route = _straight_drive_history()
    params = [_always(grp.GrpConfig()), grp.GrpConfig(conservative=True, heading_tol_deg=0.5, max_accel=1.0).to_params()]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *params)
    batched = jax.jit(jax.vmap(grp.anticipate, in_axes=(0, None, None, None)))(stacked, route, h, 0.65)
    assert batched.used_grp.tolist() == [True, False]
    for k, p in enumerate(params):
        single = _anticipate(p, route, h, 0.65)
        np.testing.assert_allclose(batched.T_world_cam.wxyz_xyz[k], single.T_world_cam.wxyz_xyz, atol=1e-6)
    # several future frames at once, along the route
    many = jax.jit(grp.anticipate_frames)(params[0], route, h, jnp.array([0.5, 0.6, 0.7]))
    np.testing.assert_allclose(many.T_world_cam.translation()[:, 2], [5.0, 6.0, 7.0], atol=1e-3)


def test_speed_model_differentiable_in_its_parameters():
    # with the acceleration clipped, d v(t) / d max_accel = t - (midpoint of the last interval)
    poses = [_pose(0.0, z, 0.0) for z in (0.0, 1.0, 3.0)]
    h = _history(poses, [0.0, 0.2, 0.4])  # 5 m/s then 10 m/s: a = 25 m/s², clipped to 4
    g = eqx.filter_grad(lambda p: grp.constant_acceleration_speed(p, h, 0.6))(PARAMS)
    assert float(g.max_accel) == pytest.approx(0.6 - 0.3, rel=1e-5)
    assert float(g.max_speed) == 0.0


# --- the synthetic drive with a turn ------------------------------------------------------

R_TURN, L1, L3 = 12.0, 40.0, 40.0
ARC = np.pi / 2 * R_TURN


def _centreline(s):
    """Straight north, a 90° right turn of radius 12 m, straight east: (x, z) and heading."""
    s = np.asarray(s, float)
    a = s - L1
    x = np.where(s < L1, 0.0, np.where(a < ARC, R_TURN - R_TURN * np.cos(a / R_TURN), R_TURN + (a - ARC)))
    z = np.where(s < L1, s, np.where(a < ARC, L1 + R_TURN * np.sin(np.clip(a, 0, ARC) / R_TURN), L1 + R_TURN))
    psi = np.where(s < L1, 0.0, np.where(a < ARC, a / R_TURN, np.pi / 2))
    return np.stack([x, z], -1), psi


def _speed(s):
    """10 m/s, braking at 2.5 m/s² to 6 m/s at the turn entry, accelerating at 2 m/s² from the apex."""
    v0, vt, ab, aa = 10.0, 6.0, 2.5, 2.0
    s_brake, s_apex = L1 - (v0**2 - vt**2) / (2 * ab), L1 + ARC / 2
    brake = np.sqrt(np.maximum(v0**2 - 2 * ab * (s - s_brake), vt**2))
    accel = np.minimum(np.sqrt(vt**2 + 2 * aa * np.maximum(s - s_apex, 0.0)), v0)
    return np.where(s < s_brake, v0, np.where(s < L1, brake, np.where(s < s_apex, vt, accel)))


def test_grp_beats_constant_velocity_at_the_turn():
    """Ground-truth keyframes every 0.25 s (the max-gap rule) of an analytic drive; the route
    is the centreline offset 1.5 m to the left, with vertices every 3 m along the curve (as
    a routing service returns), densified and smoothed as usual."""
    total = L1 + ARC + L3
    ss = np.linspace(0, total, 100001)
    tt = np.concatenate([[0], np.cumsum(np.diff(ss) / _speed(ss[:-1]))])
    t = np.arange(0, tt[-1], 0.25)
    s = np.interp(t, tt, ss)
    xy, psi = _centreline(s)
    T = jaxlie.SE3.from_rotation_and_translation(
        jaxlie.SO3.from_y_radians(jnp.asarray(psi, jnp.float32)),
        jnp.asarray(np.stack([xy[:, 0], np.full(len(s), 0.1), xy[:, 1]], -1), jnp.float32),
    )
    sr = np.concatenate([[0.0], np.arange(L1, L1 + ARC, 3.0), [L1 + ARC, total + 20]])
    rxy, rpsi = _centreline(sr)
    route = grp.prepare_route(rxy - 1.5 * np.stack([np.cos(rpsi), -np.sin(rpsi)], -1), 0.5, 6.0, N)

    def body(h, inp):
        W, tk = inp
        return grp.history_push(h, jaxlie.SE3(W), tk), grp.anticipate(PARAMS, route, h, tk)

    run = jax.jit(lambda W, tk: jax.lax.scan(body, grp.history_init(jaxlie.SE3(W[0]), tk[0]), (W[1:], tk[1:]))[1])
    pred = run(T.wxyz_xyz, jnp.asarray(t, jnp.float32))
    truth = jaxlie.SE3(T.wxyz_xyz[1:])

    def errors(P):
        pos = np.linalg.norm(np.asarray(P.translation() - truth.translation()), axis=-1)
        head = np.degrees(np.abs(np.asarray(wrap_angle(ground_heading(P) - ground_heading(truth)))))
        return pos, head

    pg, hg = errors(pred.T_world_cam_grp)
    pc, hc = errors(pred.T_world_cam_motion)
    used = np.asarray(pred.used_grp)
    s_next = s[1:]
    # the GRP is used in the turn only (curvature of the last three keyframes > 0.05)
    assert used.sum() >= 8
    assert np.all((s_next[used] > L1) & (s_next[used] < L1 + ARC + 8.0))
    print(f"at the turn ({used.sum()} keyframes): position GRP {pg[used].mean():.3f} m vs CV {pc[used].mean():.3f} m; "
          f"heading GRP {hg[used].mean():.2f}° vs CV {hc[used].mean():.2f}°")
    assert pg[used].mean() < 0.75 * pc[used].mean()
    assert hg[used].mean() < hc[used].mean()
    # the turn exit (the last GRP keyframe, on the straight after the arc): CV keeps turning
    exit_k = np.nonzero(used)[0][-1]
    assert hg[exit_k] < 0.25 * hc[exit_k] and pg[exit_k] < pc[exit_k]
    # and the chosen pose is the GRP one there
    np.testing.assert_allclose(pred.T_world_cam.wxyz_xyz[used], pred.T_world_cam_grp.wxyz_xyz[used])


def test_gradients_finite_at_rest_and_without_a_route():
    """A parked car (coincident keyframes) or an MDS run (empty route) must not put NaN
    into gradients through the step."""
    T0 = _pose(0.0, 0.0, 0.0)
    h = _history([T0, T0, T0], [0.0, 0.1, 0.2])

    def f(w, route):
        hh = grp.KeyframeHistory(jaxlie.SE3(w), h.t, h.count)
        p = grp.anticipate(PARAMS, route, hh, 0.3)
        return p.T_world_cam.translation().sum() + p.T_world_cam_grp.wxyz_xyz.sum() + p.speed + p.curvature

    grad = jax.jit(jax.grad(f))
    for route in (grp.empty_route(N), _route(np.array([[0.0, -5.0], [0.0, 100.0]]))):
        assert np.all(np.isfinite(np.asarray(grad(h.T_world_cam.wxyz_xyz, route))))


def test_curvature_over_a_baseline_ignores_lateral_noise(rng):
    """Keyframes 2 m apart zig-zagging ±7 cm on a straight road: the last three give
    8·0.14/4² = 0.07 1/m, above the 0.05 threshold; three spanning >= 8 m give far less.
    On a 20 m radius arc both give 1/20."""
    n = 8
    s = 2.0 * np.arange(n)
    straight = [_pose(0.07 * (-1) ** k, float(z), 0.0) for k, z in enumerate(s)]
    R = 20.0
    arc = [_pose(float(R - R * np.cos(v / R)), float(R * np.sin(v / R)), 0.0) for v in s]
    init = jax.jit(grp.history_init, static_argnames="size")
    for poses, expect in ((straight, None), (arc, 1.0 / R)):
        h = init(poses[0], 0.0, size=n)
        for k, T in enumerate(poses[1:], 1):
            h = _push(h, T, 0.25 * k)
        k3, k8 = float(grp.history_curvature(h)), float(grp.history_curvature(h, 8.0))
        print(f"last three {k3:.4f} 1/m, baseline 8 m {k8:.4f} 1/m")
        if expect is None:
            np.testing.assert_allclose(k3, 0.07, rtol=0.02)
            assert k8 < 0.01
        else:
            np.testing.assert_allclose(k8, expect, rtol=0.05)
            np.testing.assert_allclose(k3, expect, rtol=0.05)
    # keyframes spanning less than the baseline (driving off slowly) show no turn
    slow = [_pose(0.1 * (-1) ** k, 0.5 * k, 0.0) for k in range(n)]
    h = init(slow[0], 0.0, size=n)
    for k, T in enumerate(slow[1:], 1):
        h = _push(h, T, 0.25 * k)
    assert float(grp.history_curvature(h)) > 0.05 and float(grp.history_curvature(h, 8.0)) == 0.0


def test_an_unreachable_grp_prediction_is_not_used():
    """The route 1.5 m off the lane: the GRP pose is 2.5 m ahead (10 m/s × 0.25 s), as the
    speed model says. With the lateral offset dropped it also moves 1.5 m sideways:
    2.92 m from the last keyframe, 0.42 m beyond the model's 2.5 m."""
    h, route = _straight_drive_history()
    for keep, bound, used in ((True, 0.1, True), (False, 1.0, True), (False, 0.3, False), (False, float("inf"), True)):
        p = _always(grp.GrpConfig(keep_lateral_offset=keep, max_route_jump_m=bound))
        pred = _anticipate(p, route, h, 0.65)
        print(keep, bound, bool(pred.used_grp))
        assert bool(pred.used_grp) == used
        if not used:
            np.testing.assert_allclose(pred.T_world_cam.as_matrix(), pred.T_world_cam_motion.as_matrix())


def test_the_pipeline_history_holds_the_curvature_baseline_at_a_slow_turn():
    """A 12 m radius turn at 1.5 m/s with a keyframe forced every 0.25 s (0.375 m
    apart): the VO's keyframe history spans the shipped 8 m baseline and gives 1/12;
    an 8-keyframe history spans 2.6 m and shows no turn (the GRP never fired). Every
    shipped config's baseline fits the history at 1 m/s with keyframes at max_gap_s."""
    import pathlib

    from jaxloc.slam import load_method_config
    from jaxloc.slam._step import HISTORY_SIZE

    R, ds = 12.0, 1.5 * 0.25
    s = ds * np.arange(40)
    arc = [_pose(float(R - R * np.cos(v / R)), float(R * np.sin(v / R)), float(v / R)) for v in s]
    got = {}
    for size in (8, HISTORY_SIZE):
        h = _init(arc[0], 0.0, size=size)
        for k, T in enumerate(arc[1:], 1):
            h = _push(h, T, 0.25 * k)
        got[size] = float(grp.history_curvature(h, 8.0))
    print(got)
    assert got[8] == 0.0
    np.testing.assert_allclose(got[HISTORY_SIZE], 1.0 / R, rtol=0.02)
    root = pathlib.Path(__file__).resolve().parents[1] / "configs"
    for name in ("mds_grp.yaml", "mds_grp_h.yaml", "mds_cgrp_h.yaml"):
        cfg = load_method_config(root / name)
        assert HISTORY_SIZE * cfg.heuristics.max_gap_s * 1.0 >= cfg.grp.curvature_baseline_m, name
