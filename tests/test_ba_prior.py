"""The route prior in BA: closed-form residuals, the structured normal equations and
LM iterates against a dense Jacobian and optimistix's LM with lineax QR (x64), and what
it does to a window: it holds the keyframes to the route across the track only."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import lineax as lx
import numpy as np
import optimistix as optx
import pytest

import jaxloc.ba as ba

K, H, W = 3, 6, 8
SEED = 11


@pytest.fixture(scope="module")
def window(x64):
    return ba.synthetic_window(SEED, K, H, W, stereo=True, noise_px=0.3, dtype=jnp.float64)


def _centres(T_world_cam: jaxlie.SE3) -> np.ndarray:
    return np.asarray(T_world_cam.translation())[:, [0, 2]]


def _heading(T_world_cam: jaxlie.SE3) -> np.ndarray:
    f = np.asarray(T_world_cam.rotation().as_matrix())[:, :, 2]
    return np.arctan2(f[:, 0], f[:, 2])


def _line_prior(window, offset_m, w_lat, w_head):
    """A route along each keyframe's own ground-truth heading, shifted `offset_m` to its right."""
    c, psi = _centres(window.poses_gt), _heading(window.poses_gt)
    t = np.stack([np.sin(psi), np.cos(psi)], -1)
    n = np.stack([t[:, 1], -t[:, 0]], -1)
    return ba.make_route_prior(c + offset_m * n, t, jnp.full(K, w_lat), jnp.full(K, w_head))


def test_residuals_in_closed_form(x64):
    yaw = np.deg2rad(30.0)  # about +y: the forward axis z turns toward +x
    T_wc = jaxlie.SE3.from_rotation_and_translation(jaxlie.SO3.from_y_radians(yaw), jnp.array([1.0, -0.3, 5.0]))
    T_wc = jaxlie.SE3(T_wc.wxyz_xyz[None])
    prior = ba.make_route_prior(jnp.array([[0.0, 2.0]]), jnp.array([[0.0, 3.0]]), jnp.array([2.0]), jnp.array([4.0]))
    r = np.asarray(ba.prior_residuals(prior, T_wc.inverse()))[0]
    np.testing.assert_allclose(r, [2.0 * 1.0, 4.0 * yaw, 0, 0, 0, 0, 0, 0], rtol=1e-12)  # 1 m right of the z axis, 30° off it; no gauge
    # heading wraps: a camera at +179° is 2° left of a route at −179° (= 181°), not 358° right
    T2 = jaxlie.SE3(jaxlie.SE3.from_rotation(jaxlie.SO3.from_y_radians(np.deg2rad(179.0))).wxyz_xyz[None])
    p2 = ba.make_route_prior(jnp.zeros((1, 2)), jnp.array([[np.sin(np.deg2rad(-179.0)), np.cos(np.deg2rad(-179.0))]]), jnp.ones(1), jnp.ones(1))
    np.testing.assert_allclose(np.asarray(ba.prior_residuals(p2, T2.inverse()))[0, 1], np.deg2rad(-2.0), atol=1e-12)
    # a broken route point gives no residual, and the robust weights are the textbook ones
    # the soft gauge: a pose exp(δ) from its anchor has residuals w ⊙ δ
    delta = jnp.array([0.03, -0.02, 0.05, 0.01, -0.02, 0.004])
    wa = jnp.array([[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]])
    pa = ba.make_route_prior(jnp.zeros((1, 2)), jnp.array([[0.0, 1.0]]), jnp.zeros(1), jnp.zeros(1), T_wc, wa)
    moved = jaxlie.SE3(T_wc.wxyz_xyz) @ jaxlie.SE3.exp(delta[None])
    np.testing.assert_allclose(np.asarray(ba.prior_residuals(pa, moved.inverse()))[0, 2:], np.asarray(wa[0] * delta), rtol=1e-9, atol=1e-12)
    bad = ba.make_route_prior(jnp.array([[np.nan, 0.0]]), jnp.array([[0.0, 1.0]]), jnp.ones(1), jnp.ones(1))
    assert np.all(np.asarray(ba.prior_residuals(bad, T_wc.inverse())) == 0)
    np.testing.assert_allclose(ba.robust_weight(jnp.array([0.0, 1.0, 3.0]), 1.0), [1.0, 0.5, 0.1])
    np.testing.assert_allclose(ba.robust_weight(jnp.array([0.5, 2.0]), 1.0, "huber"), [1.0, 0.5])


@pytest.fixture(scope="module")
def problem(window):
    w = window
    prior = _line_prior(w, 0.2, 5.0, 20.0)
    # pose 0 is free but anchored (the soft gauge) to a pose 2 cm / 0.6° from its start
    anchor = jaxlie.SE3(w.poses_init.wxyz_xyz[0]) @ jaxlie.SE3.exp(jnp.array([0.02, -0.01, 0.01, 0.003, 0.01, -0.002]))
    w_anchor = jnp.zeros((K, 6)).at[0].set(jnp.array([10.0, 1e3, 1e3, 1e3, 50.0, 1e3]))
    prior = eqx.tree_at(lambda p: (p.anchor, p.w_anchor), prior, (jnp.broadcast_to(anchor.wxyz_xyz, (K, 7)), w_anchor))
    free = jnp.array([True, False, True])  # a held pose between free ones: it must get no prior block
    return ba.make_problem(
        w.poses_init, w.invdepth_init, w.cam, w.baseline, w.ii, w.jj, w.is_stereo, w.target, w.weight, w.eta,
        n_fixed=1, free=free, min_invdepth=-1e6, prior=prior,
    )  # fmt: skip


def test_normal_equations_with_the_prior_match_the_dense_jacobian(problem):
    s_p, s_d, _ = jax.jit(ba.variable_scale)(problem, 1e-2)
    rng = np.random.default_rng(SEED)
    xi, d = jnp.asarray(rng.normal(0, 0.05, (K, 6))), jnp.asarray(rng.normal(0, 0.01, (K, H, W)))
    y = (xi * s_p, d * s_d)
    args = (problem, s_p, s_d)

    def flat(yp, yd):
        return jnp.concatenate([leaf.ravel() for leaf in ba.scaled_residuals((yp, yd), args)])

    descent = ba.SchurDampedNewtonDescent(problem, s_p, s_d)
    neq = eqx.filter_jit(descent._system)(y)
    r = flat(*y)
    Jp, Jd = jax.jacfwd(flat, argnums=(0, 1))(*y)
    J = np.concatenate([np.asarray(Jp).reshape(r.shape[0], -1), np.asarray(Jd).reshape(r.shape[0], -1)], 1)
    P = 6 * K
    assert r.shape[0] == problem.num_edges * H * W * 2 + K * H * W + 8 * K  # the prior's 8K residuals are in
    np.testing.assert_allclose(neq.H_pp, (J.T @ J)[:P, :P], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(neq.g_p, (J.T @ np.asarray(r))[:P], rtol=1e-9, atol=1e-9)
    held = np.repeat(~np.asarray(problem.free), 6)
    assert np.abs(np.asarray(neq.H_pp)[held]).max() == 0


def test_structured_lm_with_the_prior_equals_dense_qr_lm(problem):
    s_p, s_d, _ = ba.variable_scale(problem, 1e-3)
    args = (problem, s_p, s_d)
    fn = lambda y, a: (ba.scaled_residuals(y, a), None)  # noqa: E731
    y0 = (jnp.zeros((K, 6)), jnp.zeros((K, H, W)))

    @eqx.filter_jit
    def iterates(solver):
        f_struct, aux_struct = jax.eval_shape(lambda: fn(y0, args))
        state = solver.init(fn, y0, args, {}, f_struct, aux_struct, frozenset())
        dynamic, static = eqx.partition(state, eqx.is_array)

        def body(carry, _):
            y, dyn = carry
            y, st, _ = solver.step(fn, y, args, {}, eqx.combine(dyn, static), frozenset())
            return (y, eqx.filter(st, eqx.is_array)), (y, st.search_state.step_size)

        return jax.lax.scan(body, (y0, dynamic), None, length=6)[1]

    ours = iterates(ba.SchurLevenbergMarquardt(1e-8, 1e-8, ba.SchurDampedNewtonDescent(problem, s_p, s_d)))
    ref = iterates(optx.LevenbergMarquardt(1e-8, 1e-8, norm=optx.rms_norm, linear_solver=lx.QR()))
    for u, v in zip(jax.tree_util.tree_leaves(ours[0]), jax.tree_util.tree_leaves(ref[0])):
        np.testing.assert_allclose(u, v, rtol=1e-6, atol=1e-6 * (1 + float(jnp.abs(v).max())))
    np.testing.assert_allclose(ours[1], ref[1], rtol=1e-12)


def test_the_prior_holds_keyframes_across_the_track_only(window):
    """Weights 0 = no prior; on the true road it cuts the cross-track and heading errors
    of a noisy window; along the track it is blind."""
    w = window
    solve = eqx.filter_jit(lambda prior: ba.solve(ba.make_problem(
        w.poses_init, w.invdepth_init, w.cam, w.baseline, w.ii, w.jj, w.is_stereo, w.target, w.weight, w.eta,
        n_fixed=1, prior=prior), max_steps=30))  # fmt: skip
    free_ = _line_prior(w, 0.0, 0.0, 0.0)  # weights 0: the prior is there but says nothing
    plain = ba.solve(ba.make_problem(w.poses_init, w.invdepth_init, w.cam, w.baseline, w.ii, w.jj, w.is_stereo,
                                     w.target, w.weight, w.eta, n_fixed=1), max_steps=30)  # fmt: skip
    np.testing.assert_allclose(solve(free_).poses.wxyz_xyz, plain.poses.wxyz_xyz, atol=1e-12)
    psi = _heading(w.poses_gt)
    t = np.stack([np.sin(psi), np.cos(psi)], -1)
    n = np.stack([t[:, 1], -t[:, 0]], -1)
    c_gt = _centres(w.poses_gt)

    def errors(T):  # per free keyframe: |cross-track|, |along-track| error, |heading| error
        d = _centres(T) - c_gt
        return np.abs(np.sum(n * d, -1))[1:], np.abs(np.sum(t * d, -1))[1:], np.abs(_heading(T) - psi)[1:]

    res = solve(_line_prior(w, 0.0, 100.0, 100.0))  # the true road, σ 1 cm and 0.6°
    lat, along, head = errors(res.poses)
    lat0, along0, head0 = errors(plain.poses)
    print("with prior", lat, along, head, "without", lat0, along0, head0)
    assert np.all(lat < 0.05 * lat0) and np.all(head < 0.5 * head0)  # measured: 1e-4 vs 2e-2 m, 6e-4 vs 1e-3..5e-3 rad
    # Along the track the prior adds nothing: moving every pose along its route line
    # leaves the prior residuals as they are.
    prior = _line_prior(w, 0.0, 1.0, 1.0)
    moved = jaxlie.SE3.from_rotation_and_translation(w.poses_gt.rotation(), w.poses_gt.translation() + 0.7 * jnp.stack([t[:, 0], 0 * t[:, 0], t[:, 1]], -1))
    np.testing.assert_allclose(ba.prior_residuals(prior, moved.inverse()), ba.prior_residuals(prior, w.poses_gt.inverse()), atol=1e-12)
