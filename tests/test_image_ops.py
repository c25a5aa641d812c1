"""Image ops against OpenCV (remap, resize, GaussianBlur, cvtColor), closed forms and
finite differences."""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloc import geometry as g
from jaxloc import image as im


# Jitted once per shape: eager dispatch compiles every primitive separately (~10× slower
# to warm up on a small CPU).
bilinear = jax.jit(im.bilinear_sample, static_argnames=("padding", "channels_last"))
warp = jax.jit(im.warp_backward, static_argnames=("padding", "channels_last"))
resize = jax.jit(im.resize, static_argnums=(1, 2), static_argnames=("method", "channels_last"))
avg_pool = jax.jit(im.avg_pool, static_argnums=(1,), static_argnames=("channels_last",))
pyramid = jax.jit(im.pyramid, static_argnums=(1,))
blur = jax.jit(im.gaussian_blur, static_argnames=("radius", "channels_last"))
gray = jax.jit(im.rgb_to_gray, static_argnames=("order",))
dwt = jax.jit(im.haar_dwt2)
idwt = jax.jit(im.haar_idwt2)
wavedec = jax.jit(im.haar_wavedec2, static_argnums=(1,))


def _img(rng, *shape):
    return rng.uniform(0.0, 1.0, shape).astype(np.float32)


# ---------------------------------------------------------------- bilinear sampling
@pytest.mark.parametrize("padding,border", [("zeros", cv2.BORDER_CONSTANT), ("border", cv2.BORDER_REPLICATE)])
def test_bilinear_matches_cv2_remap(rng, padding, border):
    H, W = 17, 23
    img = _img(rng, H, W)
    # cv2.remap quantises coordinates to 1/32 px (INTER_TAB_SIZE); on that grid it is exact.
    u = np.round(rng.uniform(-2.0, W + 1.0, (9, 13)) * 32) / 32
    v = np.round(rng.uniform(-2.0, H + 1.0, (9, 13)) * 32) / 32
    ref = cv2.remap(img, u.astype(np.float32), v.astype(np.float32), cv2.INTER_LINEAR, borderMode=border, borderValue=0)
    out, mask = bilinear(jnp.asarray(img), jnp.asarray(np.stack([u, v], -1), jnp.float32), padding=padding)
    np.testing.assert_allclose(out, ref, atol=2e-6)
    inside = (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    assert (np.asarray(mask) == inside).all()
    assert inside.any() and (~inside).any()


def test_bilinear_channels_and_batches(rng):
    H, W = 12, 15
    img = _img(rng, 2, H, W, 3)
    uv = np.round(rng.uniform(0, W - 1, (2, 5, 7, 2)) * 32) / 32
    uv[..., 1] = np.round(rng.uniform(0, H - 1, (2, 5, 7)) * 32) / 32
    uv = uv.astype(np.float32)
    out, mask = bilinear(jnp.asarray(img), jnp.asarray(uv), channels_last=True)
    assert out.shape == (2, 5, 7, 3) and mask.shape == (2, 5, 7) and bool(mask.all())
    for b in range(2):
        ref = cv2.remap(img[b], uv[b, ..., 0], uv[b, ..., 1], cv2.INTER_LINEAR)
        np.testing.assert_allclose(out[b], ref, atol=2e-6)
    # one image, a batch of coordinate sets (broadcast)
    out1, _ = bilinear(jnp.asarray(img[0, ..., 0]), jnp.asarray(uv))
    for b in range(2):
        ref = cv2.remap(img[0, ..., 0], uv[b, ..., 0], uv[b, ..., 1], cv2.INTER_LINEAR)
        np.testing.assert_allclose(out1[b], ref, atol=2e-6)


def test_bilinear_exact_on_affine_images_and_gradients(rng):
    """Bilinear interpolation reproduces an affine image exactly; its gradient in the
    coordinates is the affine slope, and matches finite differences."""
    with jax.enable_x64(True):
        H, W = 10, 14
        a, b, c = 0.7, -0.3, 2.0
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        img = jnp.asarray(a * u + b * v + c)
        pts = jnp.asarray(np.stack([rng.uniform(0.1, W - 1.1, 20), rng.uniform(0.1, H - 1.1, 20)], -1)[None])
        val, _ = bilinear(img, pts)
        np.testing.assert_allclose(val[0], a * pts[0, :, 0] + b * pts[0, :, 1] + c, rtol=1e-12)
        tex = jnp.asarray(rng.uniform(0, 1, (H, W)))
        f = jax.jit(lambda p: im.bilinear_sample(tex, p[None, None])[0][0, 0])
        p = np.array([5.3, 4.6])
        eps = 1e-6
        fd = np.array([(f(p + eps * e) - f(p - eps * e)) / (2 * eps) for e in np.eye(2)])
        np.testing.assert_allclose(jax.jit(jax.grad(f))(p), fd, rtol=1e-6)


def test_bilinear_non_finite_coordinates(rng):
    img = jnp.asarray(_img(rng, 6, 8))
    uv = jnp.array([[[jnp.nan, 2.0], [jnp.inf, 1.0], [3.0, 2.0]]])
    out, mask = bilinear(img, uv)
    assert np.isfinite(np.asarray(out)).all()
    assert np.asarray(mask).tolist() == [[False, False, True]]
    assert float(out[0, 0]) == 0.0 and float(out[0, 2]) == pytest.approx(float(img[2, 3]))


def test_warp_backward_integer_flow_is_a_shift(rng):
    H, W = 9, 12
    img = _img(rng, H, W)
    flow = np.zeros((H, W, 2), np.float32)
    flow[..., 0], flow[..., 1] = 3.0, -2.0
    out, mask = warp(jnp.asarray(img), jnp.asarray(flow))
    ref = np.zeros_like(img)
    ref[2:, : W - 3] = img[: H - 2, 3:]  # out[v, u] = img[v - 2, u + 3]
    np.testing.assert_array_equal(np.asarray(out), ref)
    expect = np.zeros((H, W), bool)
    expect[2:, : W - 3] = True
    np.testing.assert_array_equal(np.asarray(mask), expect)


# ------------------------------------------------------------------------ resizing
@pytest.mark.parametrize(
    "src,dst", [((37, 53), (20, 31)), ((37, 53), (61, 90)), ((24, 32), (12, 16)), ((10, 9), (10, 21)), ((9, 13), (18, 26))]
)
def test_resize_bilinear_matches_cv2(rng, src, dst):
    img = _img(rng, *src)
    ref = cv2.resize(img, (dst[1], dst[0]), interpolation=cv2.INTER_LINEAR)
    out = resize(jnp.asarray(img), *dst)
    np.testing.assert_allclose(out, ref, atol=2e-6)


@pytest.mark.parametrize("src,dst", [((40, 60), (20, 30)), ((48, 64), (12, 8)), ((37, 53), (20, 31)), ((370, 1226), (192, 640))])
def test_resize_area_matches_cv2(rng, src, dst):
    img = _img(rng, *src, 2)
    ref = cv2.resize(img, (dst[1], dst[0]), interpolation=cv2.INTER_AREA)
    out = resize(jnp.asarray(img), *dst, method="area", channels_last=True)
    np.testing.assert_allclose(out, ref, atol=3e-6)
    with pytest.raises(ValueError):
        resize(jnp.asarray(img[..., 0]), src[0] + 1, src[1], method="area")


def test_resize_follows_pinhole_scaled(rng):
    """A point projected with ``cam`` and with ``cam.scaled`` hits the same value of a
    resized affine image: resize and intrinsics share the pixel-centre convention."""
    H, W, h, w = 60, 90, 25, 40
    cam = g.Pinhole(70.0, 72.0, 44.3, 29.1)
    small = cam.scaled(w / W, h / H)
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    img = jnp.asarray(0.01 * u - 0.02 * v + 0.5)
    img_s = resize(img, h, w)
    p = np.stack([rng.uniform(-1, 1, 30), rng.uniform(-0.6, 0.6, 30), rng.uniform(2, 9, 30)], -1).astype(np.float32)
    uv = cam.fx * p[:, 0] / p[:, 2] + cam.cx, cam.fy * p[:, 1] / p[:, 2] + cam.cy
    uv_s = jnp.stack([small.fx * p[:, 0] / p[:, 2] + small.cx, small.fy * p[:, 1] / p[:, 2] + small.cy], -1)
    val_s, ok = bilinear(img_s, uv_s[None])
    # away from the clamped border the resized affine image is still affine
    margin = np.asarray((uv_s[:, 0] > 1) & (uv_s[:, 0] < w - 2) & (uv_s[:, 1] > 1) & (uv_s[:, 1] < h - 2))
    assert margin.sum() > 10
    np.testing.assert_allclose(np.asarray(val_s[0])[margin], np.asarray(0.01 * uv[0] - 0.02 * uv[1] + 0.5)[margin], atol=2e-6)


def test_avg_pool_and_pyramid(rng):
    img = _img(rng, 2, 27, 34)
    out = avg_pool(jnp.asarray(img), 4)
    ref = img[:, :24, :32].reshape(2, 6, 4, 8, 4).mean(axis=(2, 4))
    np.testing.assert_allclose(out, ref, atol=1e-6)
    levels = pyramid(jnp.asarray(img[0, :24, :32]), 4)
    assert [lv.shape for lv in levels] == [(24, 32), (12, 16), (6, 8), (3, 4)]
    for k, lv in enumerate(levels[1:], 1):
        s = 2**k
        ref = cv2.resize(img[0, :24, :32], (32 // s, 24 // s), interpolation=cv2.INTER_AREA)
        np.testing.assert_allclose(lv, ref, atol=2e-6)


# ------------------------------------------------------------------------ filtering
@pytest.mark.parametrize("sigma", [0.8, 1.3, 2.5])
def test_gaussian_blur_matches_cv2(rng, sigma):
    img = _img(rng, 40, 57)
    ref = cv2.GaussianBlur(img, (0, 0), sigma)
    np.testing.assert_allclose(blur(jnp.asarray(img), sigma, radius=im.gaussian_radius(sigma)), ref, atol=2e-6)
    k = im.gaussian_radius(sigma) * 2 + 1
    np.testing.assert_allclose(im.gaussian_kernel1d(sigma, k // 2), cv2.getGaussianKernel(k, sigma)[:, 0], atol=1e-7)
    rgb = _img(rng, 21, 30, 3)
    ref3 = cv2.GaussianBlur(rgb, (0, 0), sigma)
    np.testing.assert_allclose(blur(jnp.asarray(rgb), sigma, radius=im.gaussian_radius(sigma), channels_last=True), ref3, atol=2e-6)


def test_gaussian_blur_traced_sigma_and_gradient(rng):
    with jax.enable_x64(True):
        img = jnp.asarray(rng.uniform(0, 1, (16, 20)))
        f = jax.jit(lambda s: jnp.sum(im.gaussian_blur(img, s, radius=5) * img))
        s0, eps = 1.2, 1e-6
        fd = (f(s0 + eps) - f(s0 - eps)) / (2 * eps)
        np.testing.assert_allclose(jax.jit(jax.grad(f))(s0), fd, rtol=1e-6)
        # sigma -> 0 is exactly the identity (the kernel collapses to a delta)
        np.testing.assert_array_equal(blur(img, 0.0, radius=5), img)
    with pytest.raises(ValueError, match="radius"):
        jax.jit(lambda s: im.gaussian_blur(img, s))(1.0)


def test_rgb_to_gray_matches_cv2(rng):
    rgb = _img(rng, 13, 17, 3)
    np.testing.assert_allclose(gray(jnp.asarray(rgb)), cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), atol=1e-6)
    bgr = rgb[..., ::-1].copy()
    np.testing.assert_allclose(gray(jnp.asarray(bgr), order="bgr"), cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), atol=1e-6)


# ---------------------------------------------------------------------------- Haar
def _haar_loops(x):
    """One orthonormal Haar level with explicit loops over 2×2 blocks."""
    h, w = x.shape[0] // 2, x.shape[1] // 2
    out = np.zeros((4, h, w))
    for i in range(h):
        for j in range(w):
            a, b = x[2 * i, 2 * j], x[2 * i, 2 * j + 1]
            c, d = x[2 * i + 1, 2 * j], x[2 * i + 1, 2 * j + 1]
            # row transform (low = (p+q)/√2, high = (p-q)/√2), then column transform
            lo_top, hi_top = (a + b) / np.sqrt(2), (a - b) / np.sqrt(2)
            lo_bot, hi_bot = (c + d) / np.sqrt(2), (c - d) / np.sqrt(2)
            out[:, i, j] = [
                (lo_top + lo_bot) / np.sqrt(2),
                (lo_top - lo_bot) / np.sqrt(2),
                (hi_top + hi_bot) / np.sqrt(2),
                (hi_top - hi_bot) / np.sqrt(2),
            ]
    return out


def test_haar_against_loops_and_inverse(rng):
    with jax.enable_x64(True):
        x = rng.uniform(0, 255, (16, 24))
        bands = dwt(jnp.asarray(x))
        np.testing.assert_allclose(np.stack(bands), _haar_loops(x), atol=1e-10)
        # orthonormal: energy preserved, and the inverse reconstructs
        assert float(sum(jnp.sum(b**2) for b in bands)) == pytest.approx(float(np.sum(x**2)), rel=1e-12)
        np.testing.assert_allclose(idwt(*bands), x, atol=1e-10)
        ll, details = wavedec(jnp.asarray(x[None]), 3)
        assert ll.shape == (1, 2, 3) and [d[0].shape for d in details] == [(1, 8, 12), (1, 4, 6), (1, 2, 3)]
        ll2 = _haar_loops(_haar_loops(x)[0])
        np.testing.assert_allclose(np.stack(details[1])[:, 0], ll2[1:], atol=1e-9)
        # LL of level L is 2^L × the block mean
        np.testing.assert_allclose(ll[0], 8 * x.reshape(2, 8, 3, 8).mean(axis=(1, 3)), atol=1e-9)
    with pytest.raises(ValueError):
        wavedec(jnp.zeros((20, 24)), 3)
