"""Synthetic BA windows with known ground truth, for tests and benchmarks.

A car-like camera (1.6 m above a flat road, x right, y down, z forward) drives ~0.8 m
between keyframes with a little yaw and sway; each keyframe sees the road below the
horizon and a smooth façade at 9–25 m. Targets are the ground-truth reprojections plus
Gaussian noise, a fraction of them replaced by gross outliers carrying a low weight;
targets that leave the image get weight 0 (no correspondence to find). The initial
poses and depths are perturbed copies of the truth (the first `n_fixed` poses exact).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from jaxloc.geometry import SE3, Pinhole

__all__ = ["SyntheticWindow", "synthetic_window", "window_edges"]


class SyntheticWindow(eqx.Module):
    """A BA window with ground truth (poses are **T_world_cam**, world = first camera).

    **Fields:** `poses_gt`, `invdepth_gt` (K, H, W) 1/m, `poses_init`, `invdepth_init`,
    `cam` (feature resolution), `baseline` (m), `ii`, `jj`, `is_stereo` (E,),
    `target`, `weight` (E, H, W, 2), `eta` (K, H, W), `outlier` (E, H, W).
    """

    poses_gt: jaxlie.SE3
    invdepth_gt: Float[Array, "K H W"]
    poses_init: jaxlie.SE3
    invdepth_init: Float[Array, "K H W"]
    cam: Pinhole
    baseline: Float[Array, ""]
    ii: Int[Array, " E"]
    jj: Int[Array, " E"]
    is_stereo: Bool[Array, " E"]
    target: Float[Array, "E H W 2"]
    weight: Float[Array, "E H W 2"]
    eta: Float[Array, "K H W"]
    outlier: Bool[Array, "E H W"]


def window_edges(n_keyframes: int, radius: int, stereo: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All directed edges ``0 < |i − j| ≤ radius``, then (optionally) one stereo edge per keyframe.

    Returns NumPy ``(ii, jj, is_stereo)``; 8 keyframes with radius 2 give 26 edges.
    """
    pairs = [(i, j) for i in range(n_keyframes) for j in range(n_keyframes) if 0 < abs(i - j) <= radius]
    st = [False] * len(pairs)
    if stereo:
        pairs += [(i, i) for i in range(n_keyframes)]
        st += [True] * n_keyframes
    ii, jj = (np.array(x, np.int32) for x in zip(*pairs))
    return ii, jj, np.array(st)


def _depth_map(rng: np.random.Generator, cam: Pinhole, height: int, width: int) -> np.ndarray:
    u = np.arange(width)[None, :] + 0.0
    v = np.arange(height)[:, None] + 0.0
    fy, cy = float(cam.fy), float(cam.cy)
    below = v - cy
    road = np.where(below > 0.5, 1.6 * fy / np.maximum(below, 0.5), np.inf)
    a = rng.uniform(0, 2 * np.pi, 3)
    facade = 17.0 + 5.0 * np.sin(0.11 * u + a[0]) + 3.0 * np.sin(0.07 * u + 0.13 * v + a[1]) + 0.5 * np.cos(0.9 * u + a[2])
    return np.clip(np.minimum(road, facade), 2.0, 40.0)


def synthetic_window(
    seed: int,
    n_keyframes: int = 8,
    height: int = 40,
    width: int = 64,
    *,
    radius: int = 2,
    stereo: bool = False,
    baseline: float = 0.54,
    noise_px: float = 0.5,
    outlier_fraction: float = 0.05,
    outlier_px: float = 15.0,
    outlier_weight: float = 0.01,
    trans_sigma: float = 0.06,
    rot_sigma_deg: float = 1.7,
    invdepth_sigma: float = 0.1,
    eta: float = 1e-2,
    n_fixed: int = 1,
    dtype=jnp.float32,
) -> SyntheticWindow:
    """A seeded synthetic window (NumPy RNG ``default_rng(seed)``).

    `trans_sigma` (m) and `rot_sigma_deg` are the expected norms of the pose
    perturbation (applied in the camera frame); `invdepth_sigma` the log-normal
    spread of the initial inverse depths; `noise_px` the target noise (px);
    `outlier_fraction` of the targets are moved by up to ±`outlier_px` and weighted
    `outlier_weight` (inliers weigh 1).
    """
    rng = np.random.default_rng(seed)
    fx = 0.8 * width
    cam = Pinhole(fx, fx, (width - 1) / 2.0, (height - 1) / 2.0)
    K = n_keyframes
    # Ground-truth trajectory: forward 0.8 m per keyframe, gentle yaw and sway.
    yaw = np.cumsum(rng.normal(0.0, np.deg2rad(1.5), K))
    yaw -= yaw[0]
    tangent = np.zeros((K, 6))
    pos = np.zeros((K, 3))
    for k in range(1, K):
        step = 0.8 * np.array([np.sin(yaw[k - 1]), 0.0, np.cos(yaw[k - 1])])
        pos[k] = pos[k - 1] + step + np.array([rng.normal(0, 0.03), rng.normal(0, 0.01), 0.0])
    rot = jaxlie.SO3.from_y_radians(jnp.asarray(yaw, dtype))
    poses_gt = SE3.from_rotation_and_translation(rot, jnp.asarray(pos, dtype))
    invdepth_gt = np.stack([1.0 / _depth_map(rng, cam, height, width) for _ in range(K)])

    # Perturbation: the expected norm of a 3-D isotropic Gaussian is ≈ σ·√3 → σ = norm/√3.
    tangent[:, :3] = rng.normal(0.0, trans_sigma / np.sqrt(3), (K, 3))
    tangent[:, 3:] = rng.normal(0.0, np.deg2rad(rot_sigma_deg) / np.sqrt(3), (K, 3))
    tangent[:n_fixed] = 0.0
    poses_init = poses_gt @ SE3.exp(jnp.asarray(tangent, dtype))
    invdepth_init = invdepth_gt * np.exp(rng.normal(0.0, invdepth_sigma, invdepth_gt.shape))

    ii, jj, is_stereo = window_edges(K, radius, stereo)
    E = ii.shape[0]
    # Ground-truth reprojection in NumPy float64 (independent of the JAX code under test).
    M_wc = np.asarray(poses_gt.as_matrix(), np.float64)  # (K, 4, 4) T_world_cam
    M_cw = np.linalg.inv(M_wc)
    f_, c_ = np.array([float(cam.fx), float(cam.fy)]), np.array([float(cam.cx), float(cam.cy)])
    v, u = np.meshgrid(np.arange(height, dtype=np.float64), np.arange(width, dtype=np.float64), indexing="ij")
    rays = np.stack([(u - c_[0]) / f_[0], (v - c_[1]) / f_[1], np.ones_like(u)], -1)
    targets, weights, outliers = [], [], []
    for e in range(E):
        if is_stereo[e]:
            M_ji = np.eye(4)
            M_ji[0, 3] = -baseline
        else:
            M_ji = M_cw[jj[e]] @ M_wc[ii[e]]
        p_i = rays / invdepth_gt[ii[e]][..., None]
        p_j = p_i @ M_ji[:3, :3].T + M_ji[:3, 3]
        z = p_j[..., 2]
        uv_j = f_ * p_j[..., :2] / np.where(z > 1e-6, z, 1e-6)[..., None] + c_
        inside = (
            (z > 0.05)
            & (uv_j[..., 0] > -0.5)
            & (uv_j[..., 0] < width - 0.5)
            & (uv_j[..., 1] > -0.5)
            & (uv_j[..., 1] < height - 0.5)
        )
        t = uv_j + rng.normal(0.0, noise_px, uv_j.shape)
        out = rng.random((height, width)) < outlier_fraction
        t = np.where(out[..., None], uv_j + rng.uniform(-outlier_px, outlier_px, uv_j.shape), t)
        w = np.where(out, outlier_weight, 1.0) * inside
        targets.append(t)
        weights.append(np.repeat(w[..., None], 2, -1))
        outliers.append(out & inside)
    return SyntheticWindow(
        poses_gt=poses_gt,
        invdepth_gt=jnp.asarray(invdepth_gt, dtype),
        poses_init=poses_init,
        invdepth_init=jnp.asarray(invdepth_init, dtype),
        cam=cam,
        baseline=jnp.asarray(baseline, dtype),
        ii=jnp.asarray(ii),
        jj=jnp.asarray(jj),
        is_stereo=jnp.asarray(is_stereo),
        target=jnp.asarray(np.stack(targets), dtype),
        weight=jnp.asarray(np.stack(weights), dtype),
        eta=jnp.full((K, height, width), eta, dtype),
        outlier=jnp.asarray(np.stack(outliers)),
    )
