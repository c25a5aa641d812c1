"""The rest heuristic's hold: the image-growth test against closed forms, and the step
keeping the pose where the images say the car stands still.

The VO is the oracle source on the analytic world of :mod:`slam_scene` over a straight
drive with a stop. The images are a texture that moves with the car and stands still
(under fresh per-frame noise) while it stops, so :func:`jaxloc.slam.image_growth` sees
what a camera would.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest

from jaxloc import geometry as g
from jaxloc import grp, slam
from jaxloc.data import Trajectory
from jaxloc.heuristics import HeuristicsConfig
from jaxloc.metrics import ate
from jaxloc.slam import FrontendConfig, ImageHistory, MethodConfig, image_growth

from slam_scene import scene_invdepth

H, W, CHUNK, FPS, GAP = 64, 192, 32, 16.0, 8


def _ramp_frames(n: int, shift_px: float, slope: float = 0.002) -> np.ndarray:
    """(n, H, W) frames of the intensity ramp ``0.2 + slope·x`` moving right by `shift_px` per frame."""
    x = np.arange(W, dtype=np.float64)[None, None, :] - shift_px * np.arange(n)[:, None, None]
    return np.broadcast_to(0.2 + slope * x, (n, H, W)).astype(np.float32)


def _texture(rng, h: int, w: int) -> np.ndarray:
    import cv2

    return cv2.GaussianBlur(rng.uniform(0.2, 0.8, (h, w)).astype(np.float32), (0, 0), 2.0)


def test_a_ramp_moving_at_constant_speed_grows_by_the_gap():
    # |I(x - k s) - I(x)| = k s slope on every pixel the blur leaves linear: ratio k exactly
    f = _ramp_frames(20, 0.1)
    r = image_growth(f, f, np.ones(20, bool), ImageHistory(GAP))
    assert np.all(np.isinf(r[:GAP])) and np.allclose(r[GAP:], GAP, rtol=1e-3)


def test_a_static_scene_under_fresh_noise_does_not_grow():
    rng = np.random.default_rng(0)
    scene = _texture(rng, 96, 320)
    f = np.clip(scene + rng.normal(0, 0.01, (30, 96, 320)), 0, 1).astype(np.float32)
    r = image_growth(f, f[:, ::-1].copy(), np.ones(30, bool), ImageHistory(GAP))
    # the quartiles of |n_t - n_{t-1}| and |n_t - n_{t-k}| are equal in distribution
    # (i.i.d. noise); over 6144 pixels that share frame t they scatter by ~5 %
    assert np.all(np.abs(r[GAP:] - 1.0) < 0.15) and abs(np.median(r[GAP:]) - 1.0) < 0.05, r[GAP:]
    # the same scene moving 0.3 px per frame: the change grows with the gap
    moving = np.stack([np.roll(scene, int(round(0.3 * k)), axis=1) for k in range(30)])
    moving = np.clip(moving + rng.normal(0, 0.01, moving.shape), 0, 1).astype(np.float32)
    assert np.all(image_growth(moving, moving, np.ones(30, bool), ImageHistory(GAP))[GAP:] > 1.5)


def test_the_history_carries_over_chunks_and_skips_absent_frames():
    f = _ramp_frames(24, 0.2)
    whole = image_growth(f, f, np.ones(24, bool), ImageHistory(GAP))
    h = ImageHistory(GAP)
    parts = np.concatenate([image_growth(f[a : a + 5], f[a : a + 5], np.ones(len(f[a : a + 5]), bool), h) for a in range(0, 24, 5)])
    assert np.array_equal(whole, parts)
    present = np.ones(24, bool)
    present[10] = False  # a missing frame: no value, and the next frame's "8 back" skips it
    r = image_growth(f, f, present, ImageHistory(GAP))
    assert np.isinf(r[10]) and np.allclose(r[11], (GAP + 1) / 2.0, rtol=1e-3)  # 9 frames of shift over 2
    with pytest.raises(ValueError, match="gap"):
        ImageHistory(1)


# --- the step: a car that stops ------------------------------------------------------------

N = 96
STOP = (24, 64)  # the car stands still from the first to the last of these frames


def _arc(t: float) -> float:
    """Distance (m): 8 m/s, braking at 8 m/s² to a stop at frame 24, standing, then off again at 4 m/s²."""
    t0, t1 = STOP[0] / FPS, STOP[1] / FPS
    tb = t0 - 1.0
    if t < tb:
        return 8.0 * t
    if t < t0:
        u = t - tb
        return 8.0 * tb + 8.0 * u - 4.0 * u * u
    s0 = 8.0 * tb + 4.0
    return s0 + (2.0 * (t - t1) ** 2 if t > t1 else 0.0)


def _poses() -> list[jaxlie.SE3]:
    return [jaxlie.SE3.from_translation(jnp.array([0.0, 0.0, _arc(k / FPS)])) for k in range(N)]


def _images(rng) -> np.ndarray:
    """A texture that moves 2 px per metre driven, under fresh noise every frame."""
    scene = _texture(rng, H, W + 128)
    out = []
    for k in range(N):
        s = 2.0 * _arc(k / FPS)
        i0 = int(np.floor(s))
        a = s - i0
        img = (1 - a) * scene[:, i0 : i0 + W] + a * scene[:, i0 + 1 : i0 + 1 + W]
        out.append(img + rng.normal(0, 0.01, (H, W)))
    return np.clip(np.stack(out), 0, 1).astype(np.float32)


def _config(hold: bool) -> MethodConfig:
    return MethodConfig(
        name="oracle", source="oracle", height=H, width=W, chunk=CHUNK,
        frontend=FrontendConfig(buffer_size=5, cull_threshold=0.3, flow_ref_width=0.0, track_rounds=1),
        heuristics=HeuristicsConfig(enabled=hold, use_confidence_threshold=False, use_low_confidence_mode=False, use_rest=False,
                                    use_max_gap=False, use_turn_check=False, use_rest_hold=hold, fixed_threshold=0.6),
    )  # fmt: skip


@pytest.fixture(scope="module")
def world():
    rig = g.StereoRig(g.Pinhole(160.0, 160.0, W / 2 - 0.5, H / 2 - 0.5), 0.24, H, W)
    rf = rig.downsampled(8)
    truth = _poses()
    rng = np.random.default_rng(1)
    left, right = _images(rng), _images(rng)
    frames = slam.FrameData(
        left=jnp.asarray(left), right=jnp.asarray(right), t=jnp.arange(N, dtype=jnp.float32) / FPS, present=jnp.ones(N, bool),
        gt_pose=jnp.stack([T.wxyz_xyz for T in truth]).astype(jnp.float32),
        gt_invdepth=jnp.asarray(np.stack([scene_invdepth(T, rf.cam, H // 8, W // 8) for T in truth])),
        growth=jnp.asarray(image_growth(left, right, np.ones(N, bool), ImageHistory(GAP))),
    )  # fmt: skip
    source = slam.OracleSource(rig=rf, eta=jnp.asarray(1e-3, jnp.float32))
    gt = Trajectory.from_matrices(np.arange(N) / FPS, np.stack([np.asarray(T.as_matrix()) for T in truth]))
    return rig, source, frames, gt


def _run(world, cfg):
    rig, source, frames, gt = world
    pipe = slam.make_pipeline(cfg, rig, source=source)
    state = slam.init_state(pipe, jax.tree.map(lambda x: x[0], frames))
    outs = []
    for a in range(0, N, CHUNK):
        state, o = slam.run_frames(pipe, cfg.to_params(), grp.empty_route(), state, jax.tree.map(lambda x: x[a : a + CHUNK], frames))
        outs.append(slam.outputs_to_numpy(o))
    o = {k: np.concatenate([x[k] for x in outs]) for k in outs[0]}
    T = np.stack([np.asarray(jaxlie.SE3(q).as_matrix()) for q in o["T_world_cam"]])
    # a straight drive: no rotation to align about it; both start at the identity
    return o, T, ate(gt, Trajectory.from_matrices(gt.timestamps, T), "none").rmse


def test_the_growth_of_the_test_drive_separates_rest_from_motion(world):
    r = np.asarray(world[2].growth)
    a, b = STOP
    # still from `GAP` frames into the stop; moving before it and from a few frames
    # after it: the first frames off again move by millimetres, below the noise
    assert np.all(r[a + GAP : b + 1] <= 1.3) and np.all(r[GAP : a - 2] > 1.3) and np.all(r[b + 5 :] > 1.3), r


def test_the_hold_keeps_the_pose_where_the_images_say_rest(world):
    o0, T0, ate0 = _run(world, _config(False))
    o1, T1, ate1 = _run(world, _config(True))
    a, b = STOP
    held = o1["held"].astype(bool)
    r = np.asarray(world[2].growth)
    i = np.flatnonzero(held)
    print(f"ATE without the hold {ate0:.4f} m, with it {ate1:.4f} m; held frames {i}")
    assert not o0["held"].any()
    # held where the images say still: every frame of the stop from `GAP` frames in,
    # none before it; from the first held frame on, until the ratio first exceeds the
    # release bound (1.6)
    assert held[a + GAP : b + 1].all() and not held[:a].any()
    release = i[0] + np.argmax(r[i[0] :] > 1.6)
    assert r[i[0]] <= 1.3 and i[-1] < b + 8 and np.array_equal(np.flatnonzero(held), np.arange(i[0], release))
    z0, z1 = T0[:, 2, 3], T1[:, 2, 3]
    assert np.all(z1[i] == z1[i[0] - 1])  # the pose stands still, exactly
    assert not o1["is_keyframe"][held].any()
    # the oracle is exact: the moving frames before agree; the first centimetres of the
    # start, below the images' noise, are held, and tracking against the keyframe
    # takes them up again once the images move
    assert np.allclose(T0[: i[0]], T1[: i[0]], atol=1e-6)
    assert ate0 < 1e-3 and ate1 < 0.02 and np.allclose(T0[i[-1] + 1 :], T1[i[-1] + 1 :], atol=1e-3)


def test_the_hold_does_not_fire_when_the_vo_moves_fast(world):
    # the images stand still over the whole drive (a frozen view under fresh noise), the
    # oracle's correspondences say 8 m/s: the tracked-speed gate keeps every frame tracked
    rig, source, frames, gt = world
    frozen = jnp.broadcast_to(frames.left[STOP[0]], frames.left.shape)
    noisy = np.clip(np.asarray(frozen) + np.random.default_rng(3).normal(0, 0.01, frozen.shape), 0, 1).astype(np.float32)
    growth = image_growth(noisy, noisy, np.ones(N, bool), ImageHistory(GAP))
    assert np.all(growth[GAP:] < 1.3)
    poses = [jaxlie.SE3.from_translation(jnp.array([0.0, 0.0, 0.5 * k])) for k in range(N)]
    fast = eqx.tree_at(lambda f: (f.growth, f.gt_pose), frames, (jnp.asarray(growth), jnp.stack([T.wxyz_xyz for T in poses])))
    cfg = _config(True)
    pipe = slam.make_pipeline(cfg, rig, source=source)
    state = slam.init_state(pipe, jax.tree.map(lambda x: x[0], fast))
    _, o = slam.run_frames(pipe, cfg.to_params(), grp.empty_route(), state, jax.tree.map(lambda x: x[:CHUNK], fast))
    assert not np.asarray(o.held).any()


def test_the_hold_settings_are_checked():
    for bad in ({"rest_image_gap": 1}, {"rest_max_growth": -1.0}, {"rest_release_growth": -0.5}, {"rest_hold_max_speed": -2.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            HeuristicsConfig(**bad)
    # the gap sets the host's history: configs that differ in it do not share a batch
    a = _config(True)
    b = dataclasses.replace(a, heuristics=dataclasses.replace(a.heuristics, rest_image_gap=4))
    assert slam.static_key(a) != slam.static_key(b)
