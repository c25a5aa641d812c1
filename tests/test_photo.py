"""Label-free losses through BA (`jaxloc.net._photo`): SSIM against a SciPy reference,
the losses of a rendered textured wall at the true and at wrong poses and depths, the
auto-mask of a static camera, the confidence term's closed-form minimiser, and a
label-free training window whose gradients reach the network through BA."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from scipy import ndimage

from jaxloc.geometry import Pinhole
from jaxloc.net._ba_loss import window_graph
from jaxloc.net._photo import PHOTO_CONF_LAMBDA, edge_aware_smoothness, photo_losses, photometric_error, ssim_distance

from test_net import TINY

H, W, F = 48, 96, 3
FX, BASE, Z0 = 60.0, 0.5, 8.0
CAM = Pinhole(FX, FX, W / 2 - 0.5, H / 2 - 0.5)


def _ssim_reference(x, y):
    """SSIM as its definition reads: 3x3 uniform windows, population moments, mirrored borders."""
    m = lambda a: ndimage.uniform_filter(a, 3, mode="mirror")  # noqa: E731
    mx, my = m(x), m(y)
    vx, vy, cxy = m(x * x) - mx**2, m(y * y) - my**2, m(x * y) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    s = (2 * mx * my + c1) * (2 * cxy + c2) / ((mx**2 + my**2 + c1) * (vx + vy + c2))
    return np.clip((1 - s) / 2, 0, 1)


def test_ssim_against_scipy_reference(rng):
    x = rng.uniform(0, 1, (20, 31))
    y = np.clip(x + rng.normal(0, 0.1, x.shape), 0, 1)
    got = np.asarray(ssim_distance(jnp.asarray(x), jnp.asarray(y)))
    np.testing.assert_allclose(got, _ssim_reference(x, y), atol=1e-5)
    assert np.abs(np.asarray(ssim_distance(jnp.asarray(x), jnp.asarray(x)))).max() < 1e-5
    pe = np.asarray(photometric_error(jnp.asarray(x), jnp.asarray(y)))
    np.testing.assert_allclose(pe, 0.85 * _ssim_reference(x, y) + 0.15 * np.abs(x - y), atol=1e-5)


def _texture(X, Y):
    """A smooth, richly textured pattern on the wall (world metres)."""
    return 0.5 + 0.2 * np.sin(3.1 * X + 1.3 * Y) + 0.15 * np.cos(5.3 * Y - 0.7 * X) + 0.1 * np.sin(8.9 * X) * np.cos(7.1 * Y)


def _scene():
    """F stereo frames of a camera driving toward a textured wall at z = Z0 (world),
    moving 0.3 m forward and 0.1 m right per frame: images, poses, 1/8 inverse depth."""
    t = np.stack([0.1 * np.arange(F), np.zeros(F), 0.3 * np.arange(F)], -1)
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    left, right = [], []
    for f in range(F):
        z = Z0 - t[f, 2]
        X = (uu - CAM.cx) / FX * z + t[f, 0]
        Y = (vv - CAM.cy) / FX * z
        left.append(_texture(X, Y))
        right.append(_texture(X + BASE, Y))
    T = jaxlie.SE3.from_translation(jnp.asarray(t, jnp.float32))
    inv8 = np.broadcast_to((1.0 / (Z0 - t[:, 2]))[:, None, None], (F, H // 8, W // 8)).astype(np.float32)
    return jnp.asarray(np.stack(left), jnp.float32), jnp.asarray(np.stack(right), jnp.float32), T, jnp.asarray(inv8)


def _losses(left, right, T, inv8, conf=None):
    ii, jj, st = (jnp.asarray(a) for a in window_graph(F, 2))
    conf = jnp.ones((len(ii), H // 8, W // 8)) if conf is None else conf
    return photo_losses(left, right, CAM, jnp.float32(BASE), T, inv8, conf, ii, jj, st)


def test_losses_are_least_at_the_true_poses_and_depth():
    left, right, T, inv8 = _scene()
    true = _losses(left, right, T, inv8)
    assert float(true["photo"]) < 0.01 and float(true["stereo"]) < 0.01
    # a pose error of 0.15 m sideways on frames 1 and 2
    t = T.translation().at[1:, 0].add(0.15)
    wrong = _losses(left, right, jaxlie.SE3.from_rotation_and_translation(T.rotation(), t), inv8)
    assert float(wrong["photo"]) > 5 * float(true["photo"])
    # metric scale: the stereo error over depth scales is least at the true one
    scales = [0.7, 0.85, 1.0, 1.2, 1.5]
    stereo = [float(_losses(left, right, T, inv8 * s)["stereo"]) for s in scales]
    assert int(np.argmin(stereo)) == 2 and stereo[0] > 3 * stereo[2] and stereo[-1] > 3 * stereo[2]
    # a constant depth is flat: no smoothness penalty
    assert float(true["smooth"]) < 1e-6


def test_a_static_camera_is_masked_out():
    left, right, T, inv8 = _scene()
    still = jaxlie.SE3(jnp.broadcast_to(T.wxyz_xyz[0], T.wxyz_xyz.shape))
    same = jnp.broadcast_to(left[0], left.shape)
    out = _losses(same, right, still, inv8)
    assert float(out["automask"]) == 0.0 and float(out["photo"]) == 0.0
    moving = _losses(left, right, T, inv8)
    assert float(moving["automask"]) > 0.5


def test_confidence_term_minimiser_is_lambda_over_error():
    """With a constant confidence c on every edge, d(conf)/dc = mean(e) - λ/c, so the
    minimiser over c is λ / mean(e) (mean over the pixels whose warp stays inside)."""
    left, right, T, inv8 = _scene()
    t = T.translation().at[1:, 0].add(0.2)
    Tw = jaxlie.SE3.from_rotation_and_translation(T.rotation(), t)
    E = len(window_graph(F, 2)[0])
    f = lambda c: _losses(left, right, Tw, inv8, jnp.full((E, H // 8, W // 8), c))["conf"]  # noqa: E731
    cs = np.linspace(0.05, 1.0, 400)
    vals = np.array([float(f(c)) for c in cs[::8]])
    c_best = cs[::8][int(np.argmin(vals))]
    g = float(jax.grad(f)(jnp.float32(c_best)))
    # the analytic minimiser from the loss's own mean error: e_mean = conf(c) - ... at c = 1: conf = e_mean
    e_mean = float(f(jnp.float32(1.0)))
    assert abs(c_best - min(PHOTO_CONF_LAMBDA / e_mean, 1.0)) < 0.03
    assert abs(g) < 0.15 * e_mean / c_best


def test_smoothness_against_loops(rng):
    inv = rng.uniform(0.1, 0.3, (5, 7))
    img = rng.uniform(0, 1, (5, 7))
    r = inv / inv.mean()
    ref = np.mean([abs(r[y, x + 1] - r[y, x]) * np.exp(-abs(img[y, x + 1] - img[y, x])) for y in range(5) for x in range(6)])
    ref += np.mean([abs(r[y + 1, x] - r[y, x]) * np.exp(-abs(img[y + 1, x] - img[y, x])) for y in range(4) for x in range(7)])
    np.testing.assert_allclose(float(edge_aware_smoothness(jnp.asarray(inv), jnp.asarray(img))), ref, rtol=1e-5)


def test_label_free_window_trains_through_ba():
    """Photometric terms on, the pose, residual and flow losses off, on the textured wall
    started 0.1 m off: the loss is finite and its gradient reaches the update operator's
    target, confidence and damping heads, which only the BA's solution connects to the
    photometric terms (the labelled losses' own gradients are tested in test_ba_loss.py)."""
    import equinox as eqx

    import jaxloc.net as jn
    from jaxloc.net._ba_loss import Windows, ba_losses

    left, right, T, inv8 = _scene()
    start = jaxlie.SE3.from_rotation_and_translation(T.rotation(), T.translation().at[1:, 0].add(0.1))
    win = Windows(
        left=left[None], right=right[None], T_gt=T.wxyz_xyz[None], T_init=start.wxyz_xyz.at[0].set(T.wxyz_xyz[0])[None],
        invdepth8=inv8[None], mask8=jnp.zeros_like(inv8)[None], intrinsics=jnp.array([[CAM.fx, CAM.fy, CAM.cx, CAM.cy]]),
        baseline=jnp.array([BASE]), invdepth_init=jnp.array([1.0 / Z0]), photo_left=left[None], photo_right=right[None],
    )  # fmt: skip
    model = jn.CorrespondenceNet(TINY, jax.random.PRNGKey(0))
    loss_fn = lambda m: ba_losses(m, win, n_frames_radius=1, n_iters=1, ba_iters=1, weights=(0.0, 0.0, 0.0), photo_weights=(1.0, 1.0, 1e-3, 0.1))  # noqa: E731
    (loss, metrics), grads = eqx.filter_jit(eqx.filter_value_and_grad(loss_fn, has_aux=True))(model)
    assert np.isfinite(float(loss)) and float(loss) > 0 and {"ba_photo", "ba_stereo", "ba_smooth", "ba_conf"} <= set(metrics)
    for name in ("delta_head", "conf_head", "agg1"):
        g = jax.tree.leaves(eqx.filter(getattr(grads.update, name), eqx.is_array))
        assert all(np.isfinite(np.asarray(x)).all() for x in g), name
        assert max(float(jnp.abs(x).max()) for x in g) > 0, f"no gradient reached {name}"
