"""Dense BA solves in float32 on synthetic windows with known ground truth.

One compiled LM solve (gauge and slot masks are traced, so every case reuses it) and
one compiled motion-only solve: recovery of poses and depths, the gauge, empty ring-
buffer slots, metric scale from stereo edges, robustness to low-weight outliers, the
inverse-depth clamp, and failures returned as values.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

import jaxloc.ba as ba
from jaxloc.geometry import SE3

K, H, W = 5, 16, 24
SEED = 5


@eqx.filter_jit
def _solve(w, weight, target, free, pose_mask, poses, invdepth):
    problem = ba.make_problem(
        poses, invdepth, w.cam, w.baseline, w.ii, w.jj, w.is_stereo, target, weight, w.eta, n_fixed=0, free=free, pose_mask=pose_mask
    )
    return ba.solve(problem, max_steps=25)


def _run(w, weight=None, target=None, free=None, pose_mask=None, poses=None, invdepth=None):
    return _solve(
        w,
        w.weight if weight is None else weight,
        w.target if target is None else target,
        jnp.arange(K) >= 1 if free is None else free,
        jnp.ones(K, bool) if pose_mask is None else pose_mask,
        w.poses_init if poses is None else poses,
        w.invdepth_init if invdepth is None else invdepth,
    )


def _pose_errors(est: SE3, gt: SE3):
    """Per-pose translation (m) and rotation (deg) error of T_world_cam estimates."""
    d = np.asarray((est.inverse() @ gt).log())
    return np.linalg.norm(d[:, :3], axis=1), np.rad2deg(np.linalg.norm(d[:, 3:], axis=1))


@pytest.fixture(scope="module")
def clean():
    print(f"seed={SEED}")
    return ba.synthetic_window(SEED, K, H, W, stereo=True, noise_px=0.0, outlier_fraction=0.0)


@pytest.fixture(scope="module")
def noisy():
    print(f"seed={SEED + 1}")
    return ba.synthetic_window(SEED + 1, K, H, W, stereo=True, noise_px=0.1, outlier_fraction=0.05)


def test_recovers_ground_truth_from_perturbed_start(clean):
    t0, r0 = _pose_errors(clean.poses_init, clean.poses_gt)
    assert t0.max() > 0.04 and r0.max() > 1.0  # the start is really off (~6 cm, ~1.7°)
    res = _run(clean)
    t, r = _pose_errors(res.poses, clean.poses_gt)
    assert t.max() < 1e-3 and r.max() < 0.01
    rel = np.abs(np.asarray(res.invdepth / clean.invdepth_gt) - 1)
    assert np.median(np.abs(np.asarray(clean.invdepth_init / clean.invdepth_gt) - 1)) > 0.05
    assert np.percentile(rel, 99) < 2e-3
    assert res.result == optx.RESULTS.successful
    assert float(res.cost) < 1e-4 * float(res.initial_cost)
    assert 2 <= int(res.num_steps) <= 25


def test_gauge_and_empty_slot_are_held(clean):
    # Two held poses (the second one put at the truth, so that holding it is right), and
    # slot 3 an empty ring-buffer slot: garbage pose and depth, edges with zero weight.
    ii, jj = np.asarray(clean.ii), np.asarray(clean.jj)
    touches = (ii == 3) | (jj == 3)
    weight = clean.weight * jnp.asarray(~touches)[:, None, None, None]
    garbage = SE3.exp(jnp.asarray([5.0, -3.0, 40.0, 2.0, 1.0, -1.0]))
    params = clean.poses_init.wxyz_xyz.at[3].set(garbage.wxyz_xyz).at[1].set(clean.poses_gt.wxyz_xyz[1])
    poses = SE3(params)
    invdepth = clean.invdepth_init.at[3].set(7.0)
    mask = jnp.arange(K) != 3
    res = _run(clean, weight=weight, free=jnp.arange(K) >= 2, pose_mask=mask, poses=poses, invdepth=invdepth)
    assert np.isfinite(np.asarray(res.poses.wxyz_xyz)).all() and np.isfinite(np.asarray(res.invdepth)).all()
    held = np.array([0, 1, 3])
    # held to float32 rounding: the retraction by a zero step is exact only to a few ulps
    # (5.8e-7 relative on the garbage pose's 4.08 m, with the tests' unoptimised XLA code)
    np.testing.assert_allclose(res.poses.wxyz_xyz[held], poses.wxyz_xyz[held], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(res.invdepth[3], 7.0, rtol=1e-6)  # unobserved depth does not move
    t, r = _pose_errors(res.poses, clean.poses_gt)
    assert t[[2, 4]].max() < 2e-3 and r[[2, 4]].max() < 0.02  # the free poses still converge


def test_stereo_edges_fix_metric_scale(clean):
    """Start at 1.5× the true scale: mono edges keep it (scale is unobservable), stereo fix it."""
    s = 1.5
    poses = SE3.from_rotation_and_translation(clean.poses_gt.rotation(), clean.poses_gt.translation() * s)
    invdepth = clean.invdepth_gt / s
    mono_weight = clean.weight * (~clean.is_stereo)[:, None, None, None]

    def scale(res):
        est = np.linalg.norm(np.asarray(res.poses.translation()), axis=1).sum()
        return est / np.linalg.norm(np.asarray(clean.poses_gt.translation()), axis=1).sum()

    mono = _run(clean, weight=mono_weight, poses=poses, invdepth=invdepth)
    stereo = _run(clean, poses=poses, invdepth=invdepth)
    assert abs(scale(mono) - s) < 0.02
    assert abs(scale(stereo) - 1.0) < 1e-3
    assert np.median(np.abs(np.asarray(stereo.invdepth / clean.invdepth_gt) - 1)) < 1e-3


def test_low_weight_outliers_do_not_pull(noisy):
    out = noisy.outlier & (noisy.weight[..., 0] > 0)
    assert 0.03 < float(out.mean()) < 0.07
    low = _run(noisy)  # outliers carry weight 0.01
    full = _run(noisy, weight=jnp.where(out[..., None], 1.0, noisy.weight))
    no_outliers = _run(noisy, weight=jnp.where(out[..., None], 0.0, noisy.weight))
    t_low, r_low = _pose_errors(low.poses, noisy.poses_gt)
    t_full, _ = _pose_errors(full.poses, noisy.poses_gt)
    t_none, r_none = _pose_errors(no_outliers.poses, noisy.poses_gt)
    assert t_full.max() > 0.1  # equally weighted, the outliers do pull ...
    assert t_low.max() < 0.02 and r_low.max() < 0.2  # ... low-weighted, they do not:
    assert t_low.max() < 2.0 * t_none.max() + 2e-3  # about as good as without them


def test_inverse_depth_clamp_and_failures_are_values(clean):
    # Targets that ask for points behind the camera: the projected step keeps ρ ≥ clamp.
    bad = clean.target.at[..., 0].add(jnp.where(clean.is_stereo[:, None, None], 30.0, 0.0))
    res = _run(clean, target=bad)
    assert float(res.invdepth.min()) >= ba.DEFAULT_MIN_INVDEPTH * (1 - 1e-6)
    assert np.isfinite(np.asarray(res.invdepth)).all() and np.isfinite(float(res.cost))
    # All weights zero: nothing to do; the start comes back, successfully.
    none = _run(clean, weight=jnp.zeros_like(clean.weight))
    np.testing.assert_allclose(none.poses.wxyz_xyz, clean.poses_init.wxyz_xyz, atol=1e-6)
    assert none.result == optx.RESULTS.successful
    # A NaN target (network glitch) only drops its pixel.
    glitch = _run(clean, target=clean.target.at[0, 3, 4, 0].set(jnp.nan))
    assert glitch.result == optx.RESULTS.successful
    assert _pose_errors(glitch.poses, clean.poses_gt)[0].max() < 1e-3
    # A NaN pose: no exception (throw=False); the result code says the solve failed.
    params = clean.poses_init.wxyz_xyz.at[2, 4].set(jnp.nan)
    nan = _run(clean, poses=SE3(params))
    assert nan.result != optx.RESULTS.successful


def test_motion_only_tracks_one_frame(clean):
    # Keyframes at ground truth; the last frame perturbed and the only free pose.
    params = clean.poses_gt.wxyz_xyz.at[K - 1].set(clean.poses_init.wxyz_xyz[K - 1])
    poses = SE3(params)
    free = jnp.arange(K) == K - 1
    f = eqx.filter_jit(
        lambda w, poses, free: ba.solve(
            ba.make_problem(poses, w.invdepth_gt, w.cam, w.baseline, w.ii, w.jj, w.is_stereo, w.target, w.weight,
                            n_fixed=0, free=free, min_invdepth=0.0),
            motion_only=True, max_steps=15,
        )  # fmt: skip
    )
    res = f(clean, poses, free)
    t, r = _pose_errors(res.poses, clean.poses_gt)
    t0, _ = _pose_errors(poses, clean.poses_gt)
    assert t0[K - 1] > 0.03
    assert t.max() < 1e-3 and r.max() < 0.01
    np.testing.assert_array_equal(res.invdepth, clean.invdepth_gt)
    np.testing.assert_allclose(res.poses.wxyz_xyz[: K - 1], poses.wxyz_xyz[: K - 1], atol=1e-6)


def test_the_unused_last_system_is_not_formed_and_nothing_else_changes():
    """`solve` gives its descent the step budget: the last step's trial point is never
    evaluated, so its system is not formed when every step was accepted. The iterates
    are those of the descent without the budget, in float32 (the dtype the VO runs in),
    with one system fewer when every step is accepted and as many after a rejection.
    Bitwise under XLA:CPU's default fusion emitters, which the VO compiles with: the
    suite's older ones (tests/conftest.py) fuse the two programs' loops differently
    (measured: 3e-7 apart), so the checks run in a process without that flag."""
    env = dict(os.environ, XLA_FLAGS=os.environ.get("XLA_FLAGS", "").replace("--xla_cpu_use_fusion_emitters=false", ""))
    child = "import jax.numpy as jnp, test_ba_solve as t; t._budget_checks(jnp.float32)"
    proc = subprocess.run([sys.executable, "-c", child], cwd=pathlib.Path(__file__).parent, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-4000:]


def _budget_checks(dtype):
    w = ba.synthetic_window(SEED + 1, K, H, W, stereo=True, noise_px=0.1, outlier_fraction=0.05, dtype=dtype)  # `noisy`
    problem = ba.make_problem(w.poses_init, w.invdepth_init, w.cam, w.baseline, w.ii, w.jj, w.is_stereo, w.target, w.weight, w.eta, n_fixed=1)
    # a start 0.2 rad off in roll and pitch with depths at a fifth: steps get rejected
    tilt = SE3.exp(jnp.tile(jnp.array([0.0, 0.0, 0.0, 0.2, 0.2, 0.0], dtype), (K, 1)))
    far = ba.make_problem(w.poses_init @ tilt, 0.2 * w.invdepth_init, w.cam, w.baseline, w.ii, w.jj, w.is_stereo, w.target, w.weight, w.eta, n_fixed=1)
    formed = []

    class Counting(ba.SchurDampedNewtonDescent):
        def _system(self, y):
            jax.debug.callback(lambda: formed.append(1))
            return super()._system(y)

    y0 = (jnp.zeros((K, 6), dtype), jnp.zeros((K, H, W), dtype))
    rejected = 0
    # one budget for both starts (3 steps: a window's 2 LM updates and the last), so that
    # the solve compiles twice, with and without the budget (~20 s each)
    for prob, max_steps in ((problem, 3), (far, 3)):
        s_p, s_d, _ = ba.variable_scale(prob, 1e-3)
        runs = {}
        for budget in (None, max_steps):
            solver = ba.SchurLevenbergMarquardt(1e-12, 1e-12, Counting(prob, s_p, s_d, max_steps=budget))
            formed.clear()
            sol = optx.least_squares(ba.scaled_residuals, solver, y0, (prob, s_p, s_d), max_steps=max_steps, throw=False)
            jax.effects_barrier()
            runs[budget] = (sol.value, len(formed), int(sol.state.num_accepted_steps), int(sol.stats["num_steps"]))
        (v0, n0, acc, steps), (v1, n1, acc1, steps1) = runs[None], runs[max_steps]
        assert (acc, steps) == (acc1, steps1) and steps == max_steps
        for a, b in zip(jax.tree_util.tree_leaves(v0), jax.tree_util.tree_leaves(v1)):
            np.testing.assert_array_equal(a, b)
        assert n0 == acc  # one system per accepted point
        assert n1 == (acc - 1 if acc == max_steps else acc), (max_steps, n0, n1, acc)
        rejected += acc < max_steps
        if prob is problem:  # `solve` takes the budget and ends where the plain descent does
            res = ba.solve(prob, max_steps=3)
            cost = 0.5 * sum(float(jnp.sum(r**2)) for r in ba.scaled_residuals(v0, (prob, s_p, s_d)))
            np.testing.assert_allclose(float(res.cost), cost, rtol=1e-6)
    assert rejected  # the path after a rejection was exercised
