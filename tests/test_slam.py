"""The scanned VO pipeline: buffer mechanics, oracle accuracy, robustness, CLI contract."""

from __future__ import annotations

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest

from jaxloc import geometry as g
from jaxloc import grp, slam
from jaxloc.heuristics import HeuristicsConfig
from jaxloc.slam import FrontendConfig, MethodConfig

from slam_scene import drive, scene_invdepth, textures

H, W, N, CHUNK = 64, 192, 60, 20
FPS = 16.0
# At 1/8 of 64×192 (fx = 20 px) a frame moves ~0.1–0.8 px: the thresholds are scaled down.
CFG = MethodConfig(
    name="MDS-oracle",
    source="oracle",
    height=H,
    width=W,
    chunk=CHUNK,
    # thresholds in 1/8 px of the working image, one tracking round, GRP start always; the
    # oracle's targets are exact, so nothing is reweighted by its residual (robust_px 0)
    frontend=FrontendConfig(buffer_size=5, cull_threshold=0.3, flow_ref_width=0.0, track_rounds=1, prediction_init="always", robust_px=0.0),
    heuristics=HeuristicsConfig(enabled=False, fixed_threshold=0.6),
)


def _rig():
    return g.StereoRig(g.Pinhole(160.0, 160.0, W / 2 - 0.5, H / 2 - 0.5), 0.24, H, W)


@pytest.fixture(scope="module")
def world():
    rig = _rig()
    rf = rig.downsampled(8)
    poses = drive(N, FPS)
    inv = np.stack([scene_invdepth(T, rf.cam, H // 8, W // 8) for T in poses])
    left, right = textures(N, H, W)
    frames = slam.FrameData(
        left=jnp.asarray(left),
        right=jnp.asarray(right),
        t=jnp.arange(N, dtype=jnp.float32) / FPS,
        present=jnp.ones(N, bool),
        gt_pose=jnp.stack([T.wxyz_xyz for T in poses]).astype(jnp.float32),
        gt_invdepth=jnp.asarray(inv),
    )
    pipe = slam.make_pipeline(CFG, rig)
    return rig, poses, frames, pipe


def _run(pipe, frames, cfg=CFG):
    params = cfg.to_params()
    route = grp.empty_route()
    state = slam.init_state(pipe, jax.tree.map(lambda x: x[0], frames))
    outs = []
    n = frames.t.shape[0]
    for a in range(0, n, CHUNK):
        chunk = jax.tree.map(lambda x: x[a : a + CHUNK], frames)
        state, o = slam.run_frames(pipe, params, route, state, chunk)
        outs.append(slam.outputs_to_numpy(o))
    return state, {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}


@pytest.fixture(scope="module")
def oracle_run(world):
    _, _, frames, pipe = world
    return _run(pipe, frames)


def test_window_edges_pattern():
    ii, jj, st = slam.window_edges(8, 2, True)
    assert len(ii) == 2 * (7 + 6) + 8  # 26 temporal edges (|i-j| <= 2, both ways) + 8 stereo
    assert np.all(np.abs(ii - jj)[~st] >= 1) and np.all(np.abs(ii - jj)[~st] <= 2)
    assert np.all(ii[st] == jj[st])
    pairs = set(zip(ii[~st].tolist(), jj[~st].tolist()))
    assert all((j, i) in pairs for i, j in pairs)


def test_buffer_insert_evicts_oldest_and_remove_shifts():
    feats = {"a": jnp.zeros(3)}
    buf = slam.buffer_init(4, feats, 2, 2)
    T = lambda x: jaxlie.SE3.from_translation(jnp.array([x, 0.0, 0.0]))  # noqa: E731
    for k in range(6):
        buf, slot = slam.buffer_insert(buf, T(float(k)), jnp.full((2, 2), float(k)), {"a": jnp.full(3, float(k))}, jnp.asarray(k * 0.1), jnp.asarray(k))
        assert int(slot) == min(k, 3)
    np.testing.assert_array_equal(buf.frame, [2, 3, 4, 5])  # oldest two left, order kept
    np.testing.assert_allclose(buf.T_world_cam.translation()[:, 0], [2, 3, 4, 5])
    np.testing.assert_allclose(buf.feats["a"][:, 0], [2, 3, 4, 5])
    kept = slam.buffer_remove(buf, jnp.asarray(2), jnp.asarray(False))
    np.testing.assert_array_equal(kept.frame, buf.frame)
    rem = slam.buffer_remove(buf, jnp.asarray(2), jnp.asarray(True))
    np.testing.assert_array_equal(rem.frame, [2, 3, 5, -1])
    np.testing.assert_array_equal(rem.valid, [True, True, True, False])
    assert int(rem.count) == 3
    np.testing.assert_allclose(rem.invdepth[:3, 0, 0], [2, 3, 5])
    buf2, slot = slam.buffer_insert(rem, T(9.0), jnp.full((2, 2), 9.0), {"a": jnp.full(3, 9.0)}, jnp.asarray(0.9), jnp.asarray(9))
    assert int(slot) == 3
    np.testing.assert_array_equal(buf2.frame, [2, 3, 5, 9])


def test_oracle_recovers_drive_with_turn(world, oracle_run):
    _, poses, _, _ = world
    _, o = oracle_run
    est = np.asarray(jaxlie.SE3(jnp.asarray(o["T_world_cam"])).translation())
    gt = np.asarray(jnp.stack([T.translation() for T in poses]))
    assert est.shape == (N, 3) and np.all(np.isfinite(est))
    err = np.linalg.norm(est - gt, axis=1)
    length = np.linalg.norm(np.diff(gt, axis=0), axis=1).sum()
    print(f"max error {err.max():.4f} m over {length:.1f} m, keyframes {int(o['is_keyframe'].sum())}")
    # exact correspondences: metric (stereo) scale and no drift, without any alignment
    assert err.max() < 0.005 * length
    assert o["is_keyframe"][0] and o["is_keyframe"].sum() >= 5
    assert o["ba_ok"].all() and not o["bad_frame"].any()
    assert np.all(o["n_buffer"] <= CFG.frontend.buffer_size)


def test_state_size_does_not_depend_on_sequence_length(world, oracle_run):
    _, _, frames, pipe = world
    state, _ = oracle_run
    fresh = slam.init_state(pipe, jax.tree.map(lambda x: x[0], frames))
    shapes = lambda s: [(x.shape, x.dtype) for x in jax.tree.leaves(s)]  # noqa: E731
    assert shapes(state) == shapes(fresh)


def test_blank_and_nan_frames_keep_the_prediction(world):
    _, poses, frames, pipe = world
    left = np.array(frames.left)
    right = np.array(frames.right)
    left[20], right[20] = 0.0, 0.0  # all black
    left[21], right[21] = 1.0, 1.0  # all white
    left[40] = np.nan  # a corrupt decode
    bad = frames.__class__(jnp.asarray(left), jnp.asarray(right), frames.t, frames.present, frames.gt_pose, frames.gt_invdepth)
    _, o = _run(pipe, bad)
    T = o["T_world_cam"]
    assert np.all(np.isfinite(T))
    np.testing.assert_array_equal(np.flatnonzero(o["bad_frame"]), [20, 21, 40])
    assert not o["is_keyframe"][[20, 21, 40]].any() and not o["ba_ok"][[20, 21, 40]].any()
    est = np.asarray(jaxlie.SE3(jnp.asarray(T)).translation())
    gt = np.asarray(jnp.stack([p.translation() for p in poses]))
    # constant-velocity through the gap, then tracking resumes
    assert np.linalg.norm(est - gt, axis=1).max() < 0.2


def test_padding_frames_do_not_change_the_state(world, oracle_run):
    _, _, frames, pipe = world
    state, o = oracle_run
    pad = jax.tree.map(lambda x: x[:CHUNK], frames)
    pad = slam.FrameData(pad.left, pad.right, pad.t, jnp.zeros(CHUNK, bool), pad.gt_pose, pad.gt_invdepth)
    state2, o2 = slam.run_frames(pipe, CFG.to_params(), grp.empty_route(), state, pad)
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(state2)):
        np.testing.assert_array_equal(a, b)
    assert not np.asarray(o2.is_keyframe).any()


def test_the_loop_computes_a_chunks_padding_once_and_matches_the_scan(world):
    """A chunk whose tail is padding (the last present frame repeated, `present` False):
    the host loop steps the first padding frame and reuses its output for the rest; the
    scan steps every one. State and every output agree, padding included."""
    _, _, frames, pipe = world
    n_real = CHUNK - 6
    idx = np.minimum(np.arange(CHUNK), n_real - 1)
    chunk = jax.tree.map(lambda x: x[idx], frames)
    chunk = slam.FrameData(chunk.left, chunk.right, chunk.t, jnp.arange(CHUNK) < n_real, chunk.gt_pose, chunk.gt_invdepth)
    state0 = slam.init_state(pipe, jax.tree.map(lambda x: x[0], frames))
    params, route = CFG.to_params(), grp.empty_route()
    s_loop, o_loop = slam.run_frames(pipe, params, route, state0, chunk, driver="loop")
    s_scan, o_scan = slam.run_frames(pipe, params, route, state0, chunk, driver="scan")
    o_loop, o_scan = slam.outputs_to_numpy(o_loop), slam.outputs_to_numpy(o_scan)
    assert not o_loop["present"][n_real:].any() and o_loop["present"][:n_real].all()
    for k in o_loop:
        assert o_loop[k].shape == o_scan[k].shape, k
        np.testing.assert_array_equal(o_loop[k][n_real:], np.broadcast_to(o_loop[k][n_real], o_loop[k][n_real:].shape), err_msg=k)  # one padding output, repeated
        np.testing.assert_allclose(np.asarray(o_loop[k], float), np.asarray(o_scan[k], float), atol=1e-4, err_msg=k)
    for a, b in zip(jax.tree.leaves(s_loop), jax.tree.leaves(s_scan)):
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), atol=1e-4)


def test_scan_driver_equals_host_loop(world, oracle_run):
    """The one-scan driver (accelerators) and the per-frame host loop (CPU) run the same step."""
    _, _, frames, pipe = world
    _, o_loop = oracle_run
    chunk = jax.tree.map(lambda x: x[:CHUNK], frames)
    state = slam.init_state(pipe, jax.tree.map(lambda x: x[0], frames))
    _, o = slam.run_frames(pipe, CFG.to_params(), grp.empty_route(), state, chunk, driver="scan")
    o = slam.outputs_to_numpy(o)
    np.testing.assert_array_equal(o["is_keyframe"], o_loop["is_keyframe"][:CHUNK])
    np.testing.assert_allclose(o["T_world_cam"], o_loop["T_world_cam"][:CHUNK], atol=1e-4)


def test_prediction_and_tracking_are_bounded_by_the_top_speed(world, oracle_run):
    """A state whose previous pose lies 20 m behind (a bad frame's 320 m/s) predicts and
    tracks at most `grp.max_speed` × dt ahead, so no prediction runs away."""
    _, _, frames, pipe = world
    state, _ = oracle_run
    params = CFG.to_params()
    back = jaxlie.SE3.from_translation(jnp.array([0.0, 0.0, -20.0]))
    t = jnp.asarray(float(frames.t[-2]))
    bad = eqx.tree_at(lambda s: (s.T_prev, s.t_frame, s.t_fresh), state, (state.T_world_cam @ back, t, t))
    # jitted: one program compiles in less time than the step's ops take one by one
    d = eqx.filter_jit(slam.decide)(pipe, params, grp.empty_route(), bad, jax.tree.map(lambda x: x[-1], frames))
    dt = float(frames.t[-1] - frames.t[-2])
    bound = float(params.grp.max_speed) * dt
    step_pred = float(jnp.linalg.norm(d.T_pred.translation() - state.T_world_cam.translation()))
    step_track = float(jnp.linalg.norm(d.T_track.translation() - state.T_world_cam.translation()))
    print(f"bound {bound:.3f} m, predicted step {step_pred:.3f} m, tracked step {step_track:.3f} m")
    assert step_pred == pytest.approx(bound, rel=1e-4)
    assert step_track <= bound * (1 + 1e-4)


def test_frontend_choices_are_checked():
    for key, bad in (("motion_filter", "sometimes"), ("prediction_init", "never"), ("track_rounds", 0)):
        with pytest.raises(ValueError, match=key):
            FrontendConfig(**{key: bad})


def test_previous_keyframe_init_starts_ba_at_zero_motion(world, oracle_run):
    """`frontend.keyframe_init: previous_keyframe` (DROID-SLAM's rule, the paper's
    baseline) starts a keyframe's BA at the last keyframe's pose: with a single update
    and LM step the window cannot close a whole keyframe step and the keyframes lag the
    ground truth; started from the tracked pose they do not."""
    import dataclasses

    _, poses, frames, _ = world
    gt = np.asarray(jnp.stack([T.translation() for T in poses]))
    err = {}
    for init in ("tracked", "previous_keyframe"):
        fe = dataclasses.replace(CFG.frontend, keyframe_init=init, update_iters=1, ba_steps=1)
        cfg = dataclasses.replace(CFG, frontend=fe)
        _, o = _run(slam.make_pipeline(cfg, _rig()), frames, cfg)
        kf = np.flatnonzero(o["is_keyframe"])[1:]
        est = np.asarray(jaxlie.SE3(jnp.asarray(o["T_world_cam"])).translation())
        err[init] = float(np.linalg.norm(est[kf] - gt[kf], axis=1).mean())
    step = float(np.linalg.norm(np.diff(gt, axis=0), axis=1).mean())
    print(err, "mean step", step)
    assert err["previous_keyframe"] > 5 * err["tracked"]
    with pytest.raises(ValueError, match="keyframe_init"):
        FrontendConfig(keyframe_init="droid")


def test_active_edge_count_closed_form():
    """Edges a keyframe updates with `active_keyframes` n: those touching the newest n
    slots of a full window (n = 1: r pairs with older keyframes, both directions, and
    the stereo edge: 2r + 1) and the 2 that a cull of the second-newest leaves new."""
    from jaxloc.slam._buffer import active_edge_count

    K, r = 8, 2
    E = 2 * K * r - r * (r + 1) + K
    assert active_edge_count(K, r, True, 0) == E == 34
    assert active_edge_count(K, r, True, 1) == (2 * r + 1) + 2 == 7
    assert active_edge_count(K, r, True, 2) == 2 * (2 * r + 1) + 2 == 12  # the second-newest: r older pairs and its stereo edge
    assert active_edge_count(K, r, False, 1) == 2 * r + 2
    assert active_edge_count(K, 1, True, 1) == 3 + 2
    assert active_edge_count(K, r, True, K) == E  # every edge touches the newest K
    with pytest.raises(ValueError, match="active_keyframes"):
        FrontendConfig(active_keyframes=9)


def test_edge_store_lookup_follows_the_frames_not_the_slots():
    from jaxloc.slam._buffer import EdgeStore, edge_store_init, edge_store_lookup

    store = edge_store_init(4, 2, 3)
    label = jnp.arange(4, dtype=jnp.float32)[:, None, None]
    store = EdgeStore(
        store.target + label[..., None], store.confidence + label, store.eta * 0 + label,
        jnp.array([10, 11, 12, -1], jnp.int32), jnp.array([11, 10, 12, -1], jnp.int32),
    )  # fmt: skip
    # the same pairs in another order (slots shifted), one new pair, one empty slot
    got, have = edge_store_lookup(store, jnp.array([12, 10, 11, 13, -1]), jnp.array([12, 11, 10, 10, -1]))
    np.testing.assert_array_equal(have, [True, True, True, False, False])
    np.testing.assert_array_equal(got.confidence[:3, 0, 0], [2, 0, 1])
    np.testing.assert_array_equal(got.target[:3, 0, 0, 1], [2, 0, 1])


def test_active_keyframes_update_few_edges_and_keep_the_rest(world):
    """The oracle's revisions do not depend on the coordinates, so keeping an edge's
    revision is exact: the run with `active_keyframes: 1` must equal the full update's,
    culls included. After every frame each pair of the window has its revision stored,
    except the pair a cull has just made (it is recomputed at the next keyframe). The
    window's update runs on 7 of the 19 edges (counted while tracing)."""
    import dataclasses

    _, _, frames, _ = world
    # a cull threshold above the keyframes' mutual flow (~0.9): most previous keyframes are culled
    full = dataclasses.replace(CFG, frontend=dataclasses.replace(CFG.frontend, cull_threshold=2.0, active_keyframes=0))
    _, o_full = _run(slam.make_pipeline(full, _rig()), frames, full)
    cfg = dataclasses.replace(full, frontend=dataclasses.replace(full.frontend, active_keyframes=1))
    pipe = slam.make_pipeline(cfg, _rig())
    params, route = cfg.to_params(), grp.empty_route()
    state = slam.init_state(pipe, jax.tree.map(lambda x: x[0], frames))
    r = cfg.frontend.edge_radius
    ii, jj = np.asarray(pipe.ii), np.asarray(pipe.jj)
    outs, allowed = [], set()
    for k in range(N):  # frame by frame, to check the store after each
        state, o = slam.run_frames(pipe, params, route, state, jax.tree.map(lambda x: x[k : k + 1], frames))
        outs.append(slam.outputs_to_numpy(o))
        frame, valid = np.asarray(state.buf.frame), np.asarray(state.buf.valid)
        stored = set(zip(np.asarray(state.edges.frame_i).tolist(), np.asarray(state.edges.frame_j).tolist()))
        new = int(state.buf.count) - 1
        missing = {(int(a), int(b)) for a, b in zip(ii, jj) if valid[a] and valid[b] and (frame[a], frame[b]) not in stored}
        # only a cull leaves pairs without a revision, until the next keyframe: the newest
        # keyframe and the one r before it
        if outs[-1]["is_keyframe"][0]:
            allowed = {(new, new - r), (new - r, new)} if outs[-1]["culled"][0] else set()
        assert missing <= allowed, (k, missing)
    o = {key: np.concatenate([x[key] for x in outs]) for key in outs[0]}
    assert o_full["culled"].sum() >= 3, o_full["culled"].sum()  # the drive has culls
    np.testing.assert_array_equal(o["is_keyframe"], o_full["is_keyframe"])
    np.testing.assert_array_equal(o["culled"], o_full["culled"])
    np.testing.assert_allclose(o["T_world_cam"], o_full["T_world_cam"], atol=2e-5)

    seen = []

    class Counting(slam.OracleSource):
        def update(self, edges, coords1, target):
            seen.append(coords1.shape[0])
            return super().update(edges, coords1, target)

    counting = eqx.tree_at(lambda p: p.source, pipe, Counting(rig=pipe.source.rig, eta=pipe.source.eta))
    state = slam.init_state(counting, jax.tree.map(lambda x: x[0], frames))
    jax.eval_shape(lambda s, f: slam.step(counting, cfg.to_params(), grp.empty_route(), s, f), state, jax.tree.map(lambda x: x[0], frames))
    n_edges = int(pipe.ii.shape[0])
    assert n_edges == 19 and max(seen) == 7 and n_edges not in seen


def test_learned_features_are_completed_for_a_keyframe_only():
    # Tracking reads the left image's features alone; a keyframe's features, completed
    # by keyframe_features, are exactly the network's own encodings of the pair.
    from jaxloc import net as jn

    model = jn.CorrespondenceNet(
        jn.NetConfig(encoder_dims=(8, 8, 12), feature_dim=16, hidden_dim=16, context_dim=8, corr_levels=2, corr_radius=1,
                     motion_dim=16, head_dim=8),
        jax.random.PRNGKey(0),
    )  # fmt: skip
    src = slam.LearnedSource(model)
    rng = np.random.default_rng(5)
    left, right = (jnp.asarray(rng.uniform(size=(40, 64)), jnp.float32) for _ in range(2))
    z = jnp.zeros(())
    frame = slam.FrameData(left, right, z, jnp.asarray(True), jnp.zeros(7), jnp.zeros((5, 8)))
    tracked = src.features(frame)
    full = src.keyframe_features(frame, tracked)
    fmaps = model.encode_features(jnp.stack([left, right]))
    net, ctx = model.encode_context(left[None])
    np.testing.assert_allclose(tracked.fmap, fmaps[0], rtol=1e-6, atol=1e-6)
    assert float(jnp.abs(tracked.fmap_right).max()) == 0.0 and float(jnp.abs(tracked.ctx).max()) == 0.0
    for got, ref in ((full.fmap, fmaps[0]), (full.fmap_right, fmaps[1]), (full.net, net[0]), (full.ctx, ctx[0])):
        np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-6)
    assert jax.tree.structure(full) == jax.tree.structure(tracked)
    assert [x.shape for x in jax.tree.leaves(full)] == [x.shape for x in jax.tree.leaves(tracked)]
