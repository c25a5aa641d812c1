"""Dense BA against independent references, in float64 on a tiny window.

- analytic per-pixel Jacobians = jax.jacfwd of the reprojection (chart ξ ≠ 0 included);
- structured normal equations = dense JᵀJ / Jᵀr of the scaled residual function, and
  the Schur solve = a dense solve;
- the Schur-structured LM's iterates = optimistix LevenbergMarquardt with dense
  lineax.QR, step by step;
- the differentiable Gauss–Newton scan: reverse-mode gradients = finite differences.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
import pytest

import jaxloc.ba as ba
from jaxloc.geometry import SE3

SEED = 11
K, H, W = 3, 6, 8


@pytest.fixture(scope="module")
def window(x64):
    print(f"seed={SEED}")
    return ba.synthetic_window(SEED, K, H, W, stereo=True, noise_px=0.3, dtype=jnp.float64)


@pytest.fixture(scope="module")
def problem(window):
    w = window
    # Second pose held too, so a held pose sits between free ones. No inverse-depth clamp:
    # the dense reference has none (the projected step is tested in test_ba_solve).
    free = jnp.array([True, False, True])
    return ba.make_problem(
        w.poses_init, w.invdepth_init, w.cam, w.baseline, w.ii, w.jj, w.is_stereo, w.target, w.weight, w.eta,
        n_fixed=1, free=free, min_invdepth=-1e6,
    )  # fmt: skip


def _chart_point(problem, seed):
    rng = np.random.default_rng(seed)
    xi = jnp.asarray(rng.normal(0, 0.05, (K, 6)))
    d = jnp.asarray(rng.normal(0, 0.01, (K, H, W)))
    return xi, d


def _twist(xi):
    """4×4 twist matrix of ξ = (ρ, φ), for scipy's expm/logm (an independent reference)."""
    M = np.zeros((4, 4))
    p = xi[3:]
    M[:3, :3] = [[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]]
    M[:3, 3] = xi[:3]
    return M


def _vee(M):
    return np.array([M[0, 3], M[1, 3], M[2, 3], M[2, 1], M[0, 2], M[1, 0]])


def test_se3_exp_and_left_jacobian_match_scipy_expm(x64):
    import scipy.linalg as sla

    rng = np.random.default_rng(SEED)
    cases = [rng.normal(0, 0.5, 6), np.r_[rng.normal(0, 0.5, 3), 0.0, 0.0, 0.0], np.r_[rng.normal(0, 1, 3), 1e-3 * rng.normal(size=3)]]
    xis = jnp.asarray(np.stack(cases))
    T = np.asarray(jax.jit(lambda x: ba.se3_exp(x).as_matrix())(xis))
    L = np.asarray(jax.jit(ba.left_jacobian)(xis))
    eps = 1e-6
    for k, xi in enumerate(cases):
        np.testing.assert_allclose(T[k], sla.expm(_twist(xi)), atol=1e-12)
        E0inv = np.linalg.inv(sla.expm(_twist(xi)))
        fd = np.stack(
            [
                (_vee(np.real(sla.logm(sla.expm(_twist(xi + eps * e)) @ E0inv)))
                - _vee(np.real(sla.logm(sla.expm(_twist(xi - eps * e)) @ E0inv)))) / (2 * eps)
                for e in np.eye(6)
            ],
            1,
        )
        np.testing.assert_allclose(L[k], fd, atol=1e-7)
    np.testing.assert_allclose(jax.jit(ba.left_jacobian)(jnp.zeros(6)), np.eye(6), atol=1e-15)


def test_edge_jacobians_match_jacfwd(problem):
    xi, d = _chart_point(problem, SEED + 1)

    def uv(problem, xi, d):
        return ba.warp(problem, *ba.retract(problem, xi, d))[1]

    @jax.jit
    def both(problem, xi, d):
        return ba.edge_jacobians(problem, xi, d), jax.jacfwd(uv, argnums=(1, 2))(problem, xi, d)

    jac, (J_xi, J_dense_d) = both(problem, xi, d)  # (E,N,2,K,6), (E,N,2,K,H,W)
    J_dense_d = np.asarray(J_dense_d).reshape(J_dense_d.shape[:3] + (K, H * W))
    valid = np.asarray(jac.weight[..., 0] > 0)
    ii, jj, st = map(np.asarray, (problem.ii, problem.jj, problem.is_stereo))
    assert valid.sum() > 100
    checked_pose = 0
    for e in range(ii.shape[0]):
        m = valid[e]
        Ji_ref = np.asarray(J_xi[e, :, :, ii[e]])
        Jj_ref = np.asarray(J_xi[e, :, :, jj[e]])
        if st[e]:
            np.testing.assert_allclose(Ji_ref[m], 0, atol=1e-10)  # stereo: poses do not enter
            np.testing.assert_allclose(np.asarray(jac.J_i[e])[m], 0, atol=1e-12)
            np.testing.assert_allclose(np.asarray(jac.J_j[e])[m], 0, atol=1e-12)
        else:
            np.testing.assert_allclose(np.asarray(jac.J_i[e])[m], Ji_ref[m], rtol=1e-7, atol=1e-8)
            np.testing.assert_allclose(np.asarray(jac.J_j[e])[m], Jj_ref[m], rtol=1e-7, atol=1e-8)
            checked_pose += int(max(np.abs(Ji_ref[m]).max(), np.abs(Jj_ref[m]).max()) > 0)
        n = np.arange(H * W)
        Jd_ref = J_dense_d[e, n, :, ii[e], n]  # (N, 2): each residual sees one depth
        np.testing.assert_allclose(np.asarray(jac.J_d[e])[m], Jd_ref[m], rtol=1e-7, atol=1e-8)
        # ... and no other depth: zero the own-pixel entry, nothing must remain.
        rest = J_dense_d[e].copy()
        rest[n, :, ii[e], n] = 0
        assert np.abs(rest).max() < 1e-12
    assert checked_pose >= 4


_variable_scale = jax.jit(ba.variable_scale)  # μ₀ traced: one compilation
_cost = jax.jit(ba.cost)


@pytest.fixture(scope="module")
def scaled(problem):
    s_p, s_d, cost0 = _variable_scale(problem, 1e-2)
    return s_p, s_d, cost0


def test_normal_equations_and_schur_match_dense(problem, scaled):
    s_p, s_d, _ = scaled
    xi, d = _chart_point(problem, SEED + 2)
    y = (xi * s_p, d * s_d)
    args = (problem, s_p, s_d)

    def flat_res(yp, yd):
        r, r_eta = ba.scaled_residuals((yp, yd), args)
        return jnp.concatenate([r.ravel(), r_eta.ravel()])

    lams = (1.0, 1e-3)

    @eqx.filter_jit
    def everything(descent, y):
        neq = descent._system(y)
        return flat_res(*y), jax.jacfwd(flat_res, argnums=(0, 1))(*y), neq, [ba.schur_solve(neq, x, x) for x in lams]

    descent = ba.SchurDampedNewtonDescent(problem, s_p, s_d)
    r, (Jp, Jd), neq, sols = everything(descent, y)
    J = np.concatenate([np.asarray(Jp).reshape(r.shape[0], -1), np.asarray(Jd).reshape(r.shape[0], -1)], 1)
    Hd = J.T @ J
    g = J.T @ np.asarray(r)
    P = 6 * K
    np.testing.assert_allclose(neq.H_pp, Hd[:P, :P], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(neq.B.reshape(P, -1), Hd[:P, P:], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(neq.H_dd.ravel(), np.diag(Hd[P:, P:]), rtol=1e-9, atol=1e-9)
    off = Hd[P:, P:] - np.diag(np.diag(Hd[P:, P:]))
    assert np.abs(off).max() < 1e-12  # the depth block is diagonal
    np.testing.assert_allclose(neq.g_p, g[:P], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(neq.g_d.ravel(), g[P:], rtol=1e-9, atol=1e-9)
    # Held poses: zero rows; their identity makes the dense system regular too.
    held = np.repeat(~np.asarray(problem.free), 6)
    np.testing.assert_array_equal(np.asarray(neq.held), held)
    assert np.abs(Hd[:P][held]).max() == 0
    for lam, (dp, dd) in zip(lams, sols):
        A = Hd + lam * np.eye(Hd.shape[0])
        A[:P, :P] += np.diag(held.astype(float))
        ref = np.linalg.solve(A, -g)
        np.testing.assert_allclose(dp, ref[:P], rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(dd.ravel(), ref[P:], rtol=1e-8, atol=1e-10)
        assert np.all(np.asarray(dp)[held] == 0)


def _fn(y, args):
    return ba.scaled_residuals(y, args), None


@eqx.filter_jit
def _iterates(solver, y0, args, n: int):
    """Drive an optimistix least-squares solver by hand (init, then n steps), recording each step."""
    f_struct, aux_struct = jax.eval_shape(lambda: _fn(y0, args))
    state = solver.init(_fn, y0, args, {}, f_struct, aux_struct, frozenset())

    dynamic, static = eqx.partition(state, eqx.is_array)  # the state holds a jaxpr

    def body(carry, _):
        y, dynamic = carry
        y, state, _ = solver.step(_fn, y, args, {}, eqx.combine(dynamic, static), frozenset())
        dynamic = eqx.filter(state, eqx.is_array)
        return (y, dynamic), (y, state.y_eval, state.search_state.step_size, state.terminate)

    _, out = jax.lax.scan(body, (y0, dynamic), None, length=n)
    return out


def test_structured_lm_iterates_equal_dense_qr_lm(problem):
    """Step by step, the Schur LM = optimistix LM with lineax.QR (x64, 1e-6)."""
    # A small μ₀ makes the first trust-region steps too long, so rejections (and the
    # λ increases that follow) are exercised as well as acceptances.
    for mu0 in (1e-2, 1e-5):
        s_p, s_d, _ = _variable_scale(problem, mu0)
        args = (problem, s_p, s_d)
        y0 = (jnp.zeros((K, 6)), jnp.zeros((K, H, W)))
        ours = ba.SchurLevenbergMarquardt(1e-8, 1e-8, ba.SchurDampedNewtonDescent(problem, s_p, s_d))
        ref = optx.LevenbergMarquardt(1e-8, 1e-8, norm=optx.rms_norm, linear_solver=lx.QR())
        a = _iterates(ours, y0, args, 8)
        b = _iterates(ref, y0, args, 8)
        for u, v in zip(jax.tree_util.tree_leaves(a[:2]), jax.tree_util.tree_leaves(b[:2])):
            np.testing.assert_allclose(u, v, rtol=1e-6, atol=1e-6 * (1 + float(jnp.abs(v).max())))
        np.testing.assert_allclose(a[2], b[2], rtol=1e-12)  # same trust-region radii
        np.testing.assert_array_equal(a[3], b[3])  # same termination decisions
        sizes = np.asarray(a[2])
        assert sizes.max() > 1.0  # the trust region grew (accepted good steps)
        if mu0 == 1e-5:
            assert np.diff(sizes).min() < 0  # ... and shrank (a rejected step)
        # The iterates did move and reduced the cost.
        c0 = _cost(problem, jnp.zeros((K, 6)), jnp.zeros((K, H, W)))
        c1 = _cost(problem, a[0][0][-1] / s_p, a[0][1][-1] / s_d)
        assert float(c1) < 0.8 * float(c0)


@pytest.fixture(scope="module")
def gn_fn(window):
    w = window

    def loss(weight_scale, target_shift):
        problem = ba.make_problem(
            w.poses_init, w.invdepth_init, w.cam, w.baseline, w.ii, w.jj, w.is_stereo,
            w.target + target_shift, w.weight * weight_scale, w.eta, n_fixed=1,
        )  # fmt: skip
        r = ba.gauss_newton(problem, num_iters=3)
        value = jnp.sum(r.poses.translation() ** 2) + jnp.mean(r.invdepth**2)
        return value, (r.cost, r.initial_cost)

    # One compilation serves both the gradient and the finite differences.
    return jax.jit(jax.value_and_grad(loss, argnums=(0, 1), has_aux=True))


def test_gauss_newton_converges_and_gradient_matches_finite_differences(window, gn_fn):
    rng = np.random.default_rng(SEED + 3)
    ones = jnp.ones_like(window.weight)
    shift = jnp.zeros_like(window.target)
    (_, (cost, cost0)), _ = gn_fn(ones, shift)
    # DROID-style GN descends (LM's minimum on this window, 40.72, is ~0.80 of the start).
    assert float(cost) < 0.82 * float(cost0)
    scale = jnp.asarray(1.0 + 0.2 * rng.random(window.weight.shape))
    (_, _), (g_scale, g_shift) = gn_fn(scale, shift)
    assert np.isfinite(np.asarray(g_scale)).all() and np.isfinite(np.asarray(g_shift)).all()
    for _ in range(3):
        d1 = jnp.asarray(rng.normal(size=scale.shape)) * (window.weight > 0)
        d2 = jnp.asarray(rng.normal(size=shift.shape)) * (window.weight > 0)
        eps = 1e-6
        plus = gn_fn(scale + eps * d1, shift + eps * d2)[0][0]
        minus = gn_fn(scale - eps * d1, shift - eps * d2)[0][0]
        fd = (plus - minus) / (2 * eps)
        an = jnp.sum(g_scale * d1) + jnp.sum(g_shift * d2)
        np.testing.assert_allclose(an, fd, rtol=1e-5, atol=1e-9)
        assert abs(float(an)) > 1e-6
