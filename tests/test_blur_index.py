"""The Haar blur index against a loop-by-loop NumPy implementation of Tong et al. (2004),
and its behaviour on a real KITTI frame (blurred, weather-corrupted)."""

import math

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloc import image as im

score = jax.jit(im.blur_index)


def _reference(img255: np.ndarray, threshold: float = 35.0) -> dict:
    """Tong, Li, Zhang & Zhang 2004, written out with loops (no shared code)."""
    H, W = (img255.shape[0] // 16) * 16, (img255.shape[1] // 16) * 16
    ll = img255[:H, :W].astype(np.float64)
    emaps = []
    for _level in range(3):
        h, w = ll.shape[0] // 2, ll.shape[1] // 2
        nxt = np.zeros((h, w))
        emap = np.zeros((h, w))
        for i in range(h):
            for j in range(w):
                a, b = ll[2 * i, 2 * j], ll[2 * i, 2 * j + 1]
                c, d = ll[2 * i + 1, 2 * j], ll[2 * i + 1, 2 * j + 1]
                nxt[i, j] = (a + b + c + d) / 2.0
                lh = (a + b - c - d) / 2.0
                hl = (a - b + c - d) / 2.0
                hh = (a - b - c + d) / 2.0
                emap[i, j] = math.sqrt(lh * lh + hl * hl + hh * hh)
        emaps.append(emap)
        ll = nxt
    nb_i, nb_j = H // 16, W // 16
    emax = np.zeros((3, nb_i, nb_j))
    for level, win in enumerate((8, 4, 2)):
        for bi in range(nb_i):
            for bj in range(nb_j):
                emax[level, bi, bj] = emaps[level][bi * win : (bi + 1) * win, bj * win : (bj + 1) * win].max()
    n_edge = n_da = n_rg = n_brg = 0
    for bi in range(nb_i):
        for bj in range(nb_j):
            e1, e2, e3 = emax[:, bi, bj]
            if not (e1 > threshold or e2 > threshold or e3 > threshold):  # rule 1
                continue
            n_edge += 1
            if e1 > e2 > e3:  # rule 2
                n_da += 1
            if (e1 < e2 < e3) or (e2 > e1 and e2 > e3):  # rules 3, 4
                n_rg += 1
                if e1 < threshold:  # rule 5
                    n_brg += 1
    return dict(
        emax=emax,
        n_edge=n_edge,
        n_da=n_da,
        n_rg=n_rg,
        n_brg=n_brg,
        per=n_da / n_edge if n_edge else math.nan,
        blur_extent=n_brg / n_rg if n_rg else math.nan,
    )


@pytest.fixture(scope="module")
def kitti_left():
    from conftest import SHARED_DATA

    path = SHARED_DATA / "kitti_clip" / "image_0" / "000000.png"
    if not path.is_file():
        pytest.skip(f"shared KITTI frame not found at {path}")
    return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE).astype(np.float32) / 255.0


def _test_images(rng, kitti):
    """A real crop (sharp and blurred) and a synthetic scene with steps, lines and ramps."""
    crop = kitti[150 : 150 + 90, 400 : 400 + 170]
    syn = np.zeros((90, 170), np.float32)
    syn[:, 40:] = 0.8  # sharp step
    syn[20:24, :] = 1.0  # thin line (Dirac-like)
    syn += np.linspace(0, 0.3, 170, dtype=np.float32)[None]  # ramp
    syn[50:, 100:] = cv2.GaussianBlur(syn, (0, 0), 4.0)[50:, 100:]  # a blurred corner
    syn += rng.normal(0, 0.01, syn.shape).astype(np.float32)
    return [crop, cv2.GaussianBlur(crop, (0, 0), 1.5), np.clip(syn, 0, 1)]


def test_blur_index_matches_loop_reference(rng, kitti_left):
    for img in _test_images(rng, kitti_left):
        ref = _reference(img.astype(np.float64) * 255.0)
        emax = im.edge_maxima(jnp.asarray(img))
        np.testing.assert_allclose(emax, ref["emax"], rtol=1e-5, atol=1e-3)
        out = score(jnp.asarray(img))
        assert ref["n_edge"] > 0 and ref["n_rg"] > 0
        for k in ("n_edge", "n_da", "n_rg", "n_brg"):
            assert int(getattr(out, k)) == ref[k], k
        assert float(out.blur_extent) == pytest.approx(ref["blur_extent"], abs=1e-6)
        assert float(out.per) == pytest.approx(ref["per"], abs=1e-6)


def test_flat_image_is_undefined_and_batches():
    flat = jnp.full((2, 32, 48), 0.5, jnp.float32)
    out = score(flat)
    assert out.blur_extent.shape == (2,)
    assert np.isnan(np.asarray(out.blur_extent)).all() and np.isnan(np.asarray(out.per)).all()
    assert int(out.n_edge.sum()) == 0
    assert math.isnan(im.mean_blur_extent(out))
    assert im.mean_blur_extent(np.array([0.2, np.nan, 0.4])) == pytest.approx(0.3)
    with pytest.raises(ValueError):
        im.blur_index(jnp.zeros((8, 40)))


def test_blur_extent_grows_with_gaussian_blur(kitti_left):
    """Gaussian blur (OpenCV's, independent of ours) raises BlurExtent monotonically."""
    values = []
    for sigma in (0, 1, 2, 3):
        img = kitti_left if sigma == 0 else cv2.GaussianBlur(kitti_left, (0, 0), sigma)
        values.append(float(score(jnp.asarray(img)).blur_extent))
    print("blur extent vs sigma 0,1,2,3:", values)
    assert all(a < b for a, b in zip(values, values[1:])), values
    frames = im.blur_index_frames([kitti_left, cv2.GaussianBlur(kitti_left, (0, 0), 2)])
    np.testing.assert_allclose(frames.blur_extent, [values[0], values[2]], rtol=1e-6)
    assert im.mean_blur_extent(frames) == pytest.approx((values[0] + values[2]) / 2, rel=1e-6)


def test_weather_presets_order_blur_extent(shared_data):
    """clear < light_rain < heavy_rain in mean BlurExtent over real KITTI frames
    (both cameras) corrupted at the working resolution 192×640."""
    from test_weather import corrupt_jit, kitti_pairs_192x640

    pairs = kitti_pairs_192x640(shared_data, (0, 25, 50))
    key = jax.random.key(0)
    means = {}
    for name in ("clear", "light_rain", "heavy_rain"):
        cfg = im.WEATHER_PRESETS[name]
        vals = []
        for i, (left, right) in enumerate(pairs):
            out_l, out_r = corrupt_jit(cfg, key, i, 0.1 * i, left, right, 0.0)
            vals.extend(np.asarray(score(jnp.stack([out_l, out_r])).blur_extent))
        means[name] = float(np.nanmean(vals))
    print("mean blur extent:", means)
    assert means["clear"] < means["light_rain"] < means["heavy_rain"]
