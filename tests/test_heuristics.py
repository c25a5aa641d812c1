"""Keyframe heuristics: threshold map, hysteresis, rest, max gap, infeasible turns, jit/vmap."""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest

from jaxloc import heuristics as H

CFG = H.HeuristicsConfig()
PARAMS = CFG.to_params()


def _run(params, conf, flow, t, speed):
    """Scan keyframe_step over a frame sequence (one compilation per params structure)."""

    def body(state, x):
        state, dec = H.keyframe_step(params, state, *x)
        return state, dec

    return jax.lax.scan(body, H.heuristics_init(t[0]), (conf, flow, t, speed))[1]


_run_jit = jax.jit(_run)


def _pose(psi):
    return jaxlie.SE3.from_rotation_and_translation(jaxlie.SO3.from_y_radians(jnp.float32(psi)), jnp.zeros(3))


_check_turn = jax.jit(H.check_turn)


def test_threshold_map_at_both_bounds_and_between():
    c = jnp.array([0.0, 0.04, 0.055, 0.07, 0.1, 0.5])
    np.testing.assert_allclose(H.confidence_threshold(PARAMS, c), [1.8, 1.8, 1.95, 2.1, 2.4, 2.4], atol=1e-6)
    # slope 0.6 / 0.06 = 10 px per unit confidence inside, 0 outside (jacfwd vs closed form)
    g = jax.vmap(jax.grad(lambda x: H.confidence_threshold(PARAMS, x)))(jnp.array([0.02, 0.06, 0.09, 0.2]))
    np.testing.assert_allclose(g, [0.0, 10.0, 10.0, 0.0], rtol=1e-5)
    # differentiable in the parameters: d thr / d threshold_high = u at c = 0.07 (u = 0.5)
    gp = eqx.filter_grad(lambda p: H.confidence_threshold(p, 0.07))(PARAMS)
    assert float(gp.threshold_high) == pytest.approx(0.5, rel=1e-5)
    assert float(gp.threshold_low) == pytest.approx(0.5, rel=1e-5)


def test_low_confidence_hysteresis_and_no_culling():
    conf = jnp.array([0.2, 0.05, 0.03, 0.05, 0.09, 0.1, 0.11, 0.06, 0.039])
    modes = [0, 0, 1, 1, 1, 1, 0, 0, 1]  # enter below 0.04, leave only above 0.1
    n = len(conf)
    t = jnp.arange(n) * 0.1
    dec = _run_jit(PARAMS, conf, jnp.full(n, 0.5), t, jnp.full(n, 5.0))
    assert dec.mode.tolist() == modes
    low = np.array(modes) == 1
    np.testing.assert_array_equal(dec.culling_enabled, ~low)
    np.testing.assert_array_equal(dec.minimised, low)
    np.testing.assert_allclose(np.asarray(dec.threshold)[low], CFG.minimised_threshold)
    np.testing.assert_allclose(np.asarray(dec.threshold)[~low], H.confidence_threshold(PARAMS, conf[~low]), atol=1e-6)
    # the mode transition alone, unjitted
    assert int(H.update_mode(PARAMS, H.LOW_CONFIDENCE, 0.07)) == H.LOW_CONFIDENCE
    assert int(H.update_mode(PARAMS, H.NORMAL, 0.035)) == H.LOW_CONFIDENCE


def test_keyframes_by_flow_and_forced_by_the_max_gap():
    # 20 Hz, moving, confident: keyframes when the flow exceeds the threshold, else every 0.25 s
    n = 16
    t = jnp.arange(n) * 0.05
    flow = jnp.zeros(n).at[2].set(3.0).at[9].set(3.0)  # threshold at confidence 0.2 is 2.4 px
    dec = _run_jit(PARAMS, jnp.full(n, 0.2), flow, t, jnp.full(n, 8.0))
    kf = np.nonzero(np.asarray(dec.is_keyframe))[0].tolist()
    # t0 = 0 is the initial keyframe; by flow at 2 (0.10 s) and 9 (0.45 s); forced 0.25 s after each
    assert kf == [2, 7, 9, 14]
    assert np.nonzero(np.asarray(dec.forced))[0].tolist() == [7, 14]
    # with the threshold map off (MDS-style fixed threshold 2.4 -> 3.0 px flow still passes)
    mds = H.HeuristicsConfig(enabled=False).to_params()
    dec = _run_jit(mds, jnp.full(n, 0.2), flow, t, jnp.full(n, 8.0))
    assert np.nonzero(np.asarray(dec.is_keyframe))[0].tolist() == [2, 9]
    np.testing.assert_allclose(dec.threshold, CFG.fixed_threshold)
    assert not np.any(np.asarray(dec.minimised))


def test_rest_minimises_keyframing():
    n = 30
    t = jnp.arange(n) * 0.1
    speed = jnp.where(jnp.arange(n) < 20, 0.05, 5.0)  # at rest for 2 s, then moving
    flow = jnp.full(n, 3.0)  # would pass the normal threshold every frame
    dec = _run_jit(PARAMS, jnp.full(n, 0.2), flow, t, speed)
    rest = np.arange(n) < 20
    np.testing.assert_array_equal(dec.at_rest, rest)
    # at rest only the long forced gap (1 s) adds keyframes, flow 3 px < 8 px
    assert np.nonzero(np.asarray(dec.is_keyframe)[rest])[0].tolist() == [10]
    assert np.all(np.asarray(dec.is_keyframe)[~rest])


def test_infeasible_turn_replaced_and_previous_culled():
    pred = jaxlie.SE3.from_rotation_and_translation(jaxlie.SO3.from_y_radians(0.1), jnp.array([0.0, 0.0, 2.0]))
    for prev_deg, new_deg, expect in ((0.0, 50.0, True), (0.0, -41.0, True), (0.0, 39.0, False), (170.0, -170.0, False), (-160.0, 150.0, True)):
        out = _check_turn(PARAMS, _pose(math.radians(new_deg)), _pose(math.radians(prev_deg)), pred)
        turn = math.remainder(new_deg - prev_deg, 360.0)
        assert math.degrees(float(out.turn_angle)) == pytest.approx(turn, abs=1e-3)
        assert bool(out.replaced) is expect and bool(out.cull_previous) is expect
        want = pred if expect else _pose(math.radians(new_deg))
        np.testing.assert_allclose(out.T_world_cam.as_matrix(), want.as_matrix(), atol=1e-6)
    # switched off: never replaced
    off = H.HeuristicsConfig(use_turn_check=False).to_params()
    assert not bool(_check_turn(off, _pose(1.0), _pose(0.0), pred).replaced)


def test_transitions_jitted_and_vmapped_over_two_configs():
    cfgs = [H.HeuristicsConfig(), H.HeuristicsConfig(threshold_low=1.2, threshold_high=3.0, turn_angle_deg=60.0, max_gap_s=0.5)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *[c.to_params() for c in cfgs])
    n = 12
    t = jnp.arange(n) * 0.05
    conf = jnp.linspace(0.02, 0.15, n)
    flow = jnp.linspace(0.0, 4.0, n)
    speed = jnp.full(n, 6.0)
    batched = jax.jit(jax.vmap(_run, in_axes=(0, None, None, None, None)))(stacked, conf, flow, t, speed)
    for k, c in enumerate(cfgs):
        single = _run_jit(c.to_params(), conf, flow, t, speed)
        for a, b in zip(jax.tree.leaves(batched), jax.tree.leaves(single)):
            np.testing.assert_array_equal(np.asarray(a)[k], np.asarray(b))
    assert not np.array_equal(np.asarray(batched.threshold[0]), np.asarray(batched.threshold[1]))
    turn = jax.jit(jax.vmap(H.check_turn, in_axes=(0, None, None, None)))(stacked, _pose(math.radians(50.0)), _pose(0.0), _pose(0.0))
    assert turn.replaced.tolist() == [True, False]


def test_config_validation():
    with pytest.raises(ValueError, match="confidence_low"):
        H.HeuristicsConfig(confidence_low=0.2, confidence_high=0.1)
    with pytest.raises(ValueError, match="max_gap_s"):
        H.HeuristicsConfig(max_gap_s=0.0)
    # a YAML section goes through jaxloc.config: unknown keys are an error
    from jaxloc.config import config_from_dict
    from jaxloc.errors import JaxlocError

    assert config_from_dict(H.HeuristicsConfig, {"rest_max_gap_s": float("inf")}).rest_max_gap_s == float("inf")
    with pytest.raises(JaxlocError, match="unknown key"):
        config_from_dict(H.HeuristicsConfig, {"turn_angle": 40})
