"""Weather corruption: identity for `clear`, determinism, per-camera lens drops that
drift slowly, intensity ordering, closed forms of fog / exposure / noise statistics."""

import dataclasses
import pathlib

import cv2
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloc import image as im
from jaxloc.config import config_from_dict
from jaxloc.errors import JaxlocError

# Shared with test_blur_index.py: one jitted corrupt_stereo (a single compilation for
# every preset, since the config is a pytree) and images at the working size 192×640.
H, W = 192, 640

corrupt_jit = jax.jit(im.corrupt_stereo)
# eager dispatch would compile every primitive separately: jit the helpers too
layout_jit = jax.jit(im.raindrop_layout, static_argnums=(3, 4))
fog_jit = jax.jit(im.add_fog)
noise_jit = jax.jit(im.add_sensor_noise)
hash_normal_jit = jax.jit(im.hash_normal, static_argnums=(1,))


def kitti_pairs_192x640(shared: pathlib.Path, frames) -> list[tuple[jax.Array, jax.Array]]:
    out = []
    for k in frames:
        pair = []
        for cam in (0, 1):
            img = cv2.imread(str(shared / "kitti_clip" / f"image_{cam}" / f"{k:06d}.png"), cv2.IMREAD_GRAYSCALE)
            img = cv2.resize(img.astype(np.float32) / 255.0, (W, H), interpolation=cv2.INTER_AREA)
            pair.append(jnp.asarray(img))
        out.append(tuple(pair))
    return out


def synthetic_scene(seed: int = 0) -> np.ndarray:
    """(192, 640) float32 in [0, 1]: sky, a textured road, blocks with sharp edges."""
    rng = np.random.default_rng(seed)
    img = np.zeros((H, W), np.float32)
    img[: H // 3] = 0.85  # sky
    v = np.arange(H)[:, None]
    img[H // 3 :] = 0.35 + 0.1 * np.sin(np.arange(W)[None] / 7.0) * (v[H // 3 :] / H)
    for _ in range(12):
        u0, w = rng.integers(0, W - 40), rng.integers(15, 60)
        top = rng.integers(H // 6, H // 2)
        img[top : H // 2 + 10, u0 : u0 + w] = rng.uniform(0.1, 0.7)
    noise = cv2.GaussianBlur(rng.uniform(-0.1, 0.1, (H, W)).astype(np.float32), (0, 0), 1.0)
    return np.clip(img + noise, 0.0, 1.0).astype(np.float32)


SEED = 7
KEY = jax.random.key(SEED)  # the weather key of every test here
CLEAN = im.WeatherConfig()


@pytest.fixture(scope="module")
def scene():
    print(f"weather key seed={SEED}, scene seed=0")
    left = synthetic_scene(0)
    right = np.roll(left, -6, axis=1)  # a crude disparity: the right view is shifted
    return jnp.asarray(left), jnp.asarray(right)


def _run(cfg, scene, frame=0, t=0.0, sun=0.0, key=KEY, same=False):
    left, right = scene
    out = corrupt_jit(cfg, key, frame, t, left, left if same else right, sun)
    return np.asarray(out[0]), np.asarray(out[1])


def test_presets_are_finite_in_range(scene):
    for name, cfg in im.WEATHER_PRESETS.items():
        for sun in (0.0, 1.0):
            out_l, out_r = _run(cfg, scene, frame=3, t=0.3, sun=sun)
            for o in (out_l, out_r):
                assert o.shape == (H, W) and o.dtype == np.float32, name
                assert np.isfinite(o).all() and o.min() >= 0.0 and o.max() <= 1.0, name


def test_clear_is_exactly_the_identity(scene):
    out_l, out_r = _run(im.WEATHER_PRESETS["clear"], scene, frame=5, t=0.5, sun=1.0)
    np.testing.assert_array_equal(out_l, np.asarray(scene[0]))
    np.testing.assert_array_equal(out_r, np.asarray(scene[1]))


def test_deterministic_in_key_and_frame(scene):
    cfg = im.WEATHER_PRESETS["heavy_rain"]
    a = _run(cfg, scene, frame=4, t=0.4)
    b = _run(cfg, scene, frame=4, t=0.4)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    c = _run(cfg, scene, frame=5, t=0.4)  # new frame: fresh streaks and noise
    assert np.mean(np.abs(a[0] - c[0]) > 1e-3) > 0.5
    d = _run(cfg, scene, frame=4, t=0.4, key=jax.random.key(8))
    assert np.mean(np.abs(a[0] - d[0]) > 1e-3) > 0.5


def test_heavy_rain_changes_more_than_light_rain(scene):
    left = np.asarray(scene[0])
    changed = {}
    for name in ("light_rain", "heavy_rain"):
        out_l, _ = _run(im.WEATHER_PRESETS[name], scene, frame=2, t=0.2)
        changed[name] = float(np.mean(np.abs(out_l - left) > 0.05))
    print("fraction of pixels changed by > 0.05:", changed)
    assert 0.0 < changed["light_rain"] < changed["heavy_rain"]


DROPS = dataclasses.replace(CLEAN, drop_density=0.8, drop_radius=0.05)


def test_drops_differ_between_cameras(scene):
    out_l, out_r = _run(DROPS, scene, same=True)  # same input image for both cameras
    left = np.asarray(scene[0])
    assert np.mean(np.abs(out_l - left) > 0.02) > 0.02  # drops are visible
    assert np.mean(np.abs(out_l - out_r) > 0.02) > 0.02  # ... and not the same ones
    la = layout_jit(DROPS, jax.random.fold_in(KEY, 0), 0.0, H, W)
    lb = layout_jit(DROPS, jax.random.fold_in(KEY, 1), 0.0, H, W)
    assert not np.allclose(la.center_uv, lb.center_uv)


def test_drops_drift_slowly_between_frames(scene):
    left = np.asarray(scene[0])
    a, _ = _run(DROPS, scene, frame=0, t=0.0)
    b, _ = _run(DROPS, scene, frame=1, t=0.1)  # the next frame at 10 Hz
    far, _ = _run(DROPS, scene, frame=300, t=30.0)
    step, jump = np.mean(np.abs(a - b)), np.mean(np.abs(a - far))
    print(f"mean |change| next frame {step:.5f}, 30 s later {jump:.5f}")
    assert step > 0.0 and step < 0.1 * jump
    assert np.mean(np.abs(a - left)) > 5 * step

    # the layout: surviving drops slide straight down by at most drift·H·1.7 per 0.1 s
    key = jax.random.fold_in(KEY, 3)
    la = layout_jit(DROPS, key, 5.0, H, W)
    lb = layout_jit(DROPS, key, 5.1, H, W)
    alive = np.asarray((la.alpha > 0) & (lb.alpha > 0) & (jnp.abs(la.radius - lb.radius) == 0))
    assert alive.sum() > 10
    du = np.asarray(lb.center_uv[:, 0] - la.center_uv[:, 0])[alive]
    dv = np.asarray(lb.center_uv[:, 1] - la.center_uv[:, 1])[alive]
    np.testing.assert_allclose(du, 0.0, atol=1e-4)
    assert (dv > 0).all() and (dv <= DROPS.drop_drift * H * 1.7 * 0.1 + 1e-4).all()


def test_active_drop_count_follows_density():
    for density in (0.0, 0.1, 0.5, 1.0):
        cfg = dataclasses.replace(DROPS, drop_density=density, drop_lifetime_s=1e6)  # no fading at t = 0
        layout = layout_jit(cfg, KEY, 0.0, H, W)
        assert layout.alpha.shape == (cfg.max_drops,)
        n = int(np.ceil(density * cfg.max_drops))
        alpha = np.asarray(layout.alpha)
        assert (alpha[n:] == 0).all()
        assert (alpha[: int(density * cfg.max_drops)] > 0).sum() >= int(0.7 * density * cfg.max_drops)


def test_streaks_are_fresh_per_frame_and_bright(scene):
    cfg = dataclasses.replace(CLEAN, streak_density=1.0, streak_brightness=0.4)
    a, ra = _run(cfg, scene, frame=0)
    b, _ = _run(cfg, scene, frame=1)
    left = np.asarray(scene[0])
    assert (a >= left - 1e-6).all()  # streaks only add light
    assert np.mean(a - left > 0.02) > 0.01
    assert np.mean(np.abs(a - b) > 0.02) > 0.01  # a different set in the next frame
    assert not np.allclose(a, ra)


def test_fog_closed_form_with_and_without_depth():
    cfg = dataclasses.replace(CLEAN, fog_density=0.02, fog_airlight=0.7, fog_ref_depth_m=40.0)
    img = jnp.asarray(synthetic_scene(1)[:32, :48])
    depth = jnp.asarray(np.tile(np.linspace(1.0, 120.0, 48, dtype=np.float32), (32, 1))).at[:4].set(jnp.inf)
    out = fog_jit(cfg, img, depth)
    T = np.exp(-0.02 * np.minimum(np.asarray(depth), 1e4))
    np.testing.assert_allclose(out, np.asarray(img) * T + 0.7 * (1 - T), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(out[:4], 0.7, atol=1e-6)  # sky: all airlight
    T40 = np.exp(-0.02 * 40.0)
    np.testing.assert_allclose(fog_jit(cfg, img), np.asarray(img) * T40 + 0.7 * (1 - T40), rtol=1e-5)
    # differentiable in the (traced) fog density
    g = jax.grad(lambda b: jnp.sum(im.add_fog(eqx.tree_at(lambda c: c.fog_density, cfg, b), img)))(0.02)
    np.testing.assert_allclose(g, np.sum((0.7 - np.asarray(img)) * 40.0 * T40), rtol=1e-4)


def test_depth_fog_through_corrupt_stereo(scene):
    """Per-camera depth maps (2, H, W): each camera is fogged by its own depth."""
    cfg = dataclasses.replace(CLEAN, fog_density=0.05, fog_airlight=1.0)
    depth_l = np.full((H, W), 2.0, np.float32)
    depth_l[:, W // 2 :] = 60.0
    depth_r = np.full((H, W), 2.0, np.float32)
    left, right = scene
    out_l, out_r = corrupt_jit(cfg, KEY, 0, 0.0, left, right, 0.0, jnp.stack([jnp.asarray(depth_l), jnp.asarray(depth_r)]))
    T = np.exp(-0.05 * depth_l)
    np.testing.assert_allclose(out_l, np.asarray(left) * T + (1 - T), rtol=1e-5, atol=1e-6)
    T = np.exp(-0.05 * 2.0)
    np.testing.assert_allclose(out_r, np.asarray(right) * T + (1 - T), rtol=1e-5, atol=1e-6)


def test_lens_flare_follows_sun_facing(scene):
    cfg = dataclasses.replace(CLEAN, flare_intensity=1.0, flare_threshold=0.6)
    left = np.asarray(scene[0])
    means = []
    for sun in (0.0, 0.6, 0.8, 1.0):
        out_l, out_r = _run(cfg, scene, sun=sun)
        means.append(float(out_l.mean()))
    assert means[0] == pytest.approx(float(left.mean()), abs=1e-7) and means[1] == means[0]
    assert means[1] < means[2] < means[3]
    out_l, out_r = _run(cfg, scene, sun=1.0, same=True)
    np.testing.assert_allclose(out_l, out_r, atol=1e-6)  # the sun is at infinity: same in both
    # on a dark uniform image the flare pattern peaks at the sun and fades away from it
    dark = jnp.full((H, W), 0.05, jnp.float32)
    flare = np.asarray(jax.jit(im.add_lens_flare)(cfg, dark, 1.0))
    su, sv = round(cfg.flare_u * W), round(cfg.flare_v * H)
    assert flare[sv, su] > 0.95
    assert flare[sv, su] > flare[sv, su + 60] > flare[sv, su + 200] > flare[H - 1, 0] >= 3 * 0.05 - 1e-6


def test_night_exposure_and_glare(scene):
    night = dataclasses.replace(CLEAN, night_gain=0.4, night_gamma=1.5)
    out_l, _ = _run(night, scene)
    np.testing.assert_allclose(out_l, 0.4 * np.asarray(scene[0]) ** 1.5, rtol=1e-4, atol=1e-6)
    glare = dataclasses.replace(night, glare_density=1.0, glare_intensity=1.0)
    g_l, g_r = _run(glare, scene, same=True)
    extra = g_l - out_l
    assert extra.min() >= -1e-6 and extra.max() > 0.5  # bright cores
    assert not np.allclose(g_l, g_r)  # lights shifted by their disparity in the right view
    # the same lights move a little by the next frame
    g_next, _ = _run(glare, scene, frame=1, t=0.1, same=True)
    assert 0 < np.mean(np.abs(g_next - g_l)) < 0.01


def test_sensor_noise_statistics():
    cfg = dataclasses.replace(CLEAN, noise_shot=0.004, noise_read=0.02)
    img = jnp.full((256, 256), 0.5, jnp.float32)
    out = np.asarray(noise_jit(KEY, img, cfg.noise_shot, cfg.noise_read))
    expect = np.sqrt(0.004 * 0.5 + 0.02**2)
    assert out.mean() == pytest.approx(0.5, abs=3 * expect / 256)
    assert out.std() == pytest.approx(expect, rel=0.02)
    n = np.asarray(hash_normal_jit(KEY, (512, 512))).astype(np.float64)
    assert abs(n.mean()) < 0.01 and n.std() == pytest.approx(1.0, abs=0.01)
    kurt = np.mean(n**4) - 3
    assert kurt == pytest.approx(-0.3, abs=0.05)  # Irwin-Hall(4)
    for lag_axis in (0, 1):
        r = np.mean(n * np.roll(n, 1, axis=lag_axis))
        assert abs(r) < 0.01
    assert not np.allclose(n[:8, :8], np.asarray(hash_normal_jit(jax.random.key(8), (512, 512)))[:8, :8])


def test_config_validation_and_presets():
    assert {"clear", "light_rain", "heavy_rain", "night_rain"} <= set(im.WEATHER_PRESETS)
    with pytest.raises(ValueError):
        im.WeatherConfig(drop_density=1.5)
    with pytest.raises(ValueError):
        im.WeatherConfig(fog_density=-0.1)
    with pytest.raises(JaxlocError, match="drop_density"):
        config_from_dict(im.WeatherConfig, {"drop_density": 2.0}, "synth.yaml")
    with pytest.raises(JaxlocError, match="unknown key"):
        config_from_dict(im.WeatherConfig, {"drop_densty": 0.5}, "synth.yaml")
    assert config_from_dict(im.WeatherConfig, {"fog_density": 0.01}).fog_density == 0.01
    assert im.weather_preset("heavy_rain") is im.WEATHER_PRESETS["heavy_rain"]
    with pytest.raises(JaxlocError, match="unknown weather preset"):
        im.weather_preset("drizzle")
    leaves, tree = jax.tree_util.tree_flatten(im.WEATHER_PRESETS["night_rain"])
    assert all(isinstance(x, float) for x in leaves)
    assert jax.tree_util.tree_unflatten(tree, leaves) == im.WEATHER_PRESETS["night_rain"]
    # vmapped over a batch of fog densities (configs are pytrees)
    batch = jax.tree_util.tree_map(lambda x: jnp.full((3,), x), CLEAN)
    batch = eqx.tree_at(lambda c: c.fog_density, batch, jnp.array([0.0, 0.01, 0.05]))
    img = jnp.full((4, 6), 0.2)
    outs = jax.vmap(lambda c: im.add_fog(c, img))(batch)
    assert outs.shape == (3, 4, 6) and float(outs[0, 0, 0]) == pytest.approx(0.2) and outs[2, 0, 0] > outs[1, 0, 0]
