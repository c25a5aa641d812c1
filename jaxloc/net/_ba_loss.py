"""DROID-SLAM's training losses through bundle adjustment.

A window of F stereo frames (poses and depth from the rain-city renderer, or from the
classical teachers of a real-video bank) is run as the VO runs it: all temporal edges within `radius` frames plus each frame's stereo
edge; per iteration the update operator revises every edge from the coordinates the
current poses and depths induce, then :func:`jaxloc.ba.gauss_newton` (the differentiable
fixed-iteration BA) moves poses and depths toward the revised targets, weighted by the
confidence and damped by the network's η. Three losses, γ-weighted over iterations:

- **pose**: geodesic error of the relative pose of every temporal edge,
  ``‖log((T_j⁻¹T_i)_gt⁻¹ (T_j⁻¹T_i)_est)‖`` — translation (m) plus rotation (rad);
- **residual**: mean distance between the network's targets and the coordinates the
  BA's solution induces (1/8 px): targets BA cannot agree with are penalised;
- **flow**: mean distance between the coordinates induced by the estimate and by the
  ground truth (1/8 px), on static pixels with depth.

Gradients reach the update operator (targets, confidence, η) through the Cholesky
solves of the BA and the encoders through the correlation features. As for the flow
loss, poses, depths and coordinates are not differentiated through from one iteration
to the next; the GRU state is.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import Array, Float, Int

from jaxloc import ba
from jaxloc.geometry import Pinhole, pixel_grid, reproject
from jaxloc.net._config import DOWNSAMPLE
from jaxloc.net._edges import edge_transforms
from jaxloc.net._model import CorrespondenceNet, coords_grid
from jaxloc.net._photo import photo_losses

__all__ = ["Windows", "window_graph", "ba_losses", "BA_LOSS_WEIGHTS"]

# DROID-SLAM's weights of (pose, residual, flow) (its train.py: 10, 0.01, 0.05).
BA_LOSS_WEIGHTS = (10.0, 0.01, 0.05)
# Residuals and flow errors beyond this (1/8 px) count as this much: a pixel that left
# the image or sits on a moving vehicle must not dominate the mean.
_CLAMP = 8.0


class Windows(eqx.Module):
    """B training windows of F stereo frames (all arrays; see :func:`ba_losses`).

    - `left`, `right`: ``(B, F, H, W)`` images in [0, 1].
    - `T_gt`, `T_init`: ``(B, F, 7)`` wxyz_xyz **T_world_cam**, ground truth and where BA
      starts (frame 0 of `T_init` must equal the truth: it is the fixed gauge).
    - `invdepth8`: ``(B, F, h, w)`` ground-truth inverse depth (1/m) at 1/8 resolution;
      `mask8`: ``(B, F, h, w)`` 1 where it is reliable (depth, static) else 0.
    - `intrinsics`: ``(B, 4)`` fx fy cx cy of the full-resolution images; `baseline`:
      ``(B,)`` m; `invdepth_init`: ``(B,)`` the constant inverse depth BA starts from.
    - `photo_left`, `photo_right`: ``(B, F, H, W)`` the images the label-free losses
      compare (:mod:`jaxloc.net._photo`): the frames before the training weather was
      applied, so drops fixed on the windscreen are not explained as static structure
      (real rainy video has no clear frames: pass `left`/`right` again).
    """

    left: Float[Array, "B F H W"]
    right: Float[Array, "B F H W"]
    T_gt: Float[Array, "B F 7"]
    T_init: Float[Array, "B F 7"]
    invdepth8: Float[Array, "B F h w"]
    mask8: Float[Array, "B F h w"]
    intrinsics: Float[Array, "B 4"]
    baseline: Float[Array, " B"]
    invdepth_init: Float[Array, " B"]
    photo_left: Float[Array, "B F H W"]
    photo_right: Float[Array, "B F H W"]


def window_graph(n_frames: int, radius: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edges of a training window: ``(ii, jj, is_stereo)``; every ordered pair ``i ≠ j``
    with ``|i − j| ≤ radius``, then one stereo edge per frame (``jj == ii``)."""
    pairs = [(i, j) for i in range(n_frames) for j in range(n_frames) if i != j and abs(i - j) <= radius]
    ii = [p[0] for p in pairs] + list(range(n_frames))
    jj = [p[1] for p in pairs] + list(range(n_frames))
    st = [False] * len(pairs) + [True] * n_frames
    return np.asarray(ii, np.int32), np.asarray(jj, np.int32), np.asarray(st, bool)


def _induced(cam: Pinhole, baseline, T: jaxlie.SE3, invdepth, ii, jj, st) -> Float[Array, "E h w 2"]:
    """Coordinates (1/8 px) of each edge's source pixels in its target view."""
    h, w = invdepth.shape[1:]
    T_ji = edge_transforms(T, baseline, ii, jj, st)
    grid = pixel_grid(h, w, invdepth.dtype)
    uv, _ = jax.vmap(lambda Tk, d: reproject(cam, cam, Tk, grid, d))(T_ji, invdepth[ii])
    return uv


def _geodesic(T_gt: jaxlie.SE3, T_est: jaxlie.SE3, ii, jj) -> tuple[Float[Array, " E"], Float[Array, " E"]]:
    take = lambda T, k: jax.tree.map(lambda x: x[k], T)  # noqa: E731
    rel = lambda T: take(T, jj).inverse() @ take(T, ii)  # noqa: E731
    tau = (rel(T_gt).inverse() @ rel(T_est)).log()
    return jnp.sqrt((tau[:, :3] ** 2).sum(-1) + 1e-12), jnp.sqrt((tau[:, 3:] ** 2).sum(-1) + 1e-12)


def _one_window(model: CorrespondenceNet, win: Windows, ii, jj, st, n_iters: int, gamma: float, ba_iters: int, weights, photo_weights):
    F, H, W = win.left.shape
    h, w = H // DOWNSAMPLE, W // DOWNSAMPLE
    fm = model.encode_features(jnp.concatenate([win.left, win.right], 0))
    net_f, ctx_f = model.encode_context(win.left)
    target_fmap = jnp.where(st[:, None, None, None], fm[F:][ii], fm[:F][jj])
    pyr = model.corr_pyramid(fm[:F][ii], target_fmap)
    net, ctx = net_f[ii], ctx_f[ii]
    fx, fy, cx, cy = (win.intrinsics[k] for k in range(4))
    cam = Pinhole(fx, fy, cx, cy).scaled(1.0 / DOWNSAMPLE, 1.0 / DOWNSAMPLE)
    coords0 = coords_grid(h, w, win.left.dtype)
    T_gt = jaxlie.SE3(win.T_gt)
    T = jaxlie.SE3(win.T_init)
    rho = jnp.full((F, h, w), win.invdepth_init, win.left.dtype)
    gt_coords = _induced(cam, win.baseline, T_gt, win.invdepth8, ii, jj, st)
    flow_mask = win.mask8[ii] * (~st)[:, None, None]
    onehot = (ii[:, None] == jnp.arange(F)[None]).astype(win.left.dtype)
    onehot = onehot / onehot.sum(0, keepdims=True)
    temporal = ~st
    w_pose, w_res, w_flow = weights
    total = jnp.zeros((), win.left.dtype)
    use_photo = any(w > 0 for w in photo_weights)  # static: the warps are not traced when off
    cam_full = Pinhole(fx, fy, cx, cy)
    photo = {}
    target = _induced(cam, win.baseline, T, rho, ii, jj, st)
    for k in range(n_iters):
        c1 = jax.lax.stop_gradient(_induced(cam, win.baseline, T, rho, ii, jj, st))
        out = model.update_step(pyr, net, ctx, coords0, c1, jax.lax.stop_gradient(target), ii)
        net = out.net
        target = c1 + out.delta
        weight = jnp.repeat(out.confidence[..., None], 2, axis=-1)
        eta = jnp.einsum("ek,ehw->khw", onehot, out.eta)
        res = ba.gauss_newton(ba.make_problem(T, rho, cam, win.baseline, ii, jj, st, target, weight, eta, n_fixed=1), num_iters=ba_iters)
        est = _induced(cam, win.baseline, res.poses, res.invdepth, ii, jj, st)
        dt, dr = _geodesic(T_gt, res.poses, ii, jj)
        l_pose = ((dt + dr) * temporal).sum() / temporal.sum()
        l_res = jnp.minimum(jnp.linalg.norm(target - est, axis=-1), _CLAMP).mean()
        e_flow = jnp.minimum(jnp.sqrt(((est - gt_coords) ** 2).sum(-1) + 1e-12), _CLAMP)
        l_flow = (e_flow * flow_mask).sum() / jnp.maximum(flow_mask.sum(), 1.0)
        loss_k = w_pose * l_pose + w_res * l_res + w_flow * l_flow
        if use_photo:
            photo = photo_losses(win.photo_left, win.photo_right, cam_full, win.baseline, res.poses, res.invdepth, out.confidence, ii, jj, st)
            loss_k = loss_k + sum(wk * photo[name] for wk, name in zip(photo_weights, ("photo", "stereo", "smooth", "conf")))
        total = total + gamma ** (n_iters - 1 - k) * loss_k
        T = jax.tree.map(jax.lax.stop_gradient, res.poses)
        rho = jax.lax.stop_gradient(res.invdepth)
    e0_t, e0_r = _geodesic(T_gt, jaxlie.SE3(win.T_init), ii, jj)
    length = lambda T: jnp.linalg.norm((jax.tree.map(lambda x: x[jj], T).inverse() @ jax.tree.map(lambda x: x[ii], T)).translation(), axis=-1)  # noqa: E731
    metrics = {
        # summed edge lengths (m), estimated and true: their ratio over many windows is the
        # speed bias (a per-window ratio explodes for a car at rest)
        "ba_length": (length(T) * temporal).sum(),
        "ba_length_gt": (length(T_gt) * temporal).sum(),
        "ba_pose_t": (dt * temporal).sum() / temporal.sum(),
        "ba_pose_r": (dr * temporal).sum() / temporal.sum(),
        "ba_pose_t0": (e0_t * temporal).sum() / temporal.sum(),
        "ba_residual": l_res,
        "ba_flow": l_flow,
        **{f"ba_{name}": v for name, v in photo.items()},
    }
    return total, metrics


def ba_losses(
    model: CorrespondenceNet,
    windows: Windows,
    *,
    n_frames_radius: int = 2,
    n_iters: int = 3,
    gamma: float = 0.8,
    ba_iters: int = 2,
    weights: tuple[float, float, float] = BA_LOSS_WEIGHTS,
    photo_weights: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
) -> tuple[Float[Array, ""], dict[str, Float[Array, ""]]]:
    """Pose, residual and induced-flow losses through BA, averaged over the B windows.

    `n_frames_radius`: temporal edges span at most this many frames; `n_iters` update
    iterations, each followed by `ba_iters` Gauss–Newton steps; `weights` of (pose,
    residual, flow); `photo_weights` of the label-free (photometric, stereo, smoothness,
    confidence) losses of each iteration's BA solution (:func:`jaxloc.net._photo.photo_losses`,
    metrics ``ba_photo`` … when on). Returns ``(loss, metrics)``; ``ba_pose_t`` (m) / ``ba_pose_r``
    (rad) are the final relative-pose errors, ``ba_pose_t0`` that of the start, and
    ``ba_length`` / ``ba_length_gt`` the summed estimated / true temporal edge lengths (m).
    """
    F = windows.left.shape[1]
    ii, jj, st = (jnp.asarray(a) for a in window_graph(F, n_frames_radius))
    loss, metrics = jax.vmap(lambda win: _one_window(model, win, ii, jj, st, n_iters, gamma, ba_iters, weights, photo_weights))(windows)
    return loss.mean(), {k: v.mean() for k, v in metrics.items()}


def pool_invdepth(invdepth: np.ndarray, valid: np.ndarray, static: np.ndarray, s: int = DOWNSAMPLE) -> tuple[np.ndarray, np.ndarray]:
    """Block means of inverse depth over valid pixels at 1/`s` resolution and the mask of
    blocks that are mostly valid and entirely static (``(…, h, w)`` each)."""
    *lead, H, W = invdepth.shape
    v = valid.reshape(*lead, H // s, s, W // s, s).astype(np.float32)
    st = static.reshape(*lead, H // s, s, W // s, s).astype(np.float32)
    d = (invdepth * valid).reshape(*lead, H // s, s, W // s, s)
    n = v.sum((-3, -1))
    mean = d.sum((-3, -1)) / np.maximum(n, 1.0)
    mask = (n >= 0.5 * s * s) & (st.min((-3, -1)) > 0)
    return mean.astype(np.float32), mask.astype(np.float32)


def perturb_poses(rng: np.random.Generator, T_gt: np.ndarray, trans_sigma: float, rot_sigma: float, scale=(0.6, 1.4)) -> np.ndarray:
    """Where BA starts: frame 0 at the truth (the gauge); later frames at the truth's
    motion from frame 0 scaled by U(`scale`) (a wrong speed) plus N(0, `trans_sigma`) m
    and a rotation of N(0, `rot_sigma`) rad per axis. ``(F, 7)`` wxyz_xyz in and out."""
    T = jaxlie.SE3(jnp.asarray(T_gt))
    T0 = jax.tree.map(lambda x: x[0], T)
    rel = T0.inverse() @ T
    k = rng.uniform(*scale)
    t = np.asarray(rel.translation()) * k + rng.normal(0, trans_sigma, (T_gt.shape[0], 3))
    rot = jaxlie.SO3.exp(jnp.asarray(rng.normal(0, rot_sigma, (T_gt.shape[0], 3)), jnp.float32)).multiply(rel.rotation())
    out = T0 @ jaxlie.SE3.from_rotation_and_translation(rot, jnp.asarray(t, jnp.float32))
    out = np.array(out.wxyz_xyz, np.float32)
    out[0] = T_gt[0]
    return out
