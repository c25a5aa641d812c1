"""Projective operations with an inverse-depth parametrisation (DROID-SLAM's).

A pixel ``(u, v)`` with inverse depth ``ρ = 1/z`` is the homogeneous point
``X = ((u - cx)/fx, (v - cy)/fy, 1, ρ)``; it stays finite as ``ρ -> 0`` (points at
infinity), which is why dense VO prefers it. A rigid transform acts on it as
``X' = (R X[:3] + t ρ, ρ)`` (the same ray, rescaled by the homogeneous coordinate).
"""

from __future__ import annotations

import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, Bool, Float

from jaxloc.geometry._camera import Pinhole

__all__ = [
    "pixel_grid",
    "backproject",
    "backproject_points",
    "transform_homogeneous",
    "project",
    "reproject",
    "induced_flow",
    "MIN_DEPTH",
]

# Points closer than this (metres, in the target camera) count as not visible.
MIN_DEPTH = 0.05


def pixel_grid(height: int, width: int, dtype=jnp.float32) -> Float[Array, "H W 2"]:
    """Pixel-centre coordinates ``(u, v)`` of an image, ``grid[v, u] = (u, v)``."""
    v, u = jnp.meshgrid(jnp.arange(height, dtype=dtype), jnp.arange(width, dtype=dtype), indexing="ij")
    return jnp.stack([u, v], axis=-1)


def backproject(cam: Pinhole, uv: Float[Array, "*shape 2"], invdepth: Float[Array, "*shape"]) -> Float[Array, "*shape 4"]:
    """Homogeneous points ``(x/z, y/z, 1, 1/z)`` of pixels with inverse depth (1/m)."""
    x = (uv[..., 0] - cam.cx) / cam.fx
    y = (uv[..., 1] - cam.cy) / cam.fy
    return jnp.stack([x, y, jnp.ones_like(x), invdepth], axis=-1)


def backproject_points(cam: Pinhole, uv: Float[Array, "*shape 2"], depth: Float[Array, "*shape"]) -> Float[Array, "*shape 3"]:
    """Euclidean points (m, camera frame) of pixels with metric depth."""
    X = backproject(cam, uv, jnp.ones_like(depth))
    return X[..., :3] * depth[..., None]


def transform_homogeneous(T_b_a: jaxlie.SE3, X_a: Float[Array, "*shape 4"]) -> Float[Array, "*shape 4"]:
    """Apply ``T_b_a`` to homogeneous inverse-depth points of frame a.

    ``T_b_a`` may be a single transform or carry the leading batch axes of ``X_a``
    (then it is broadcast over the trailing pixel axes).
    """
    R = T_b_a.rotation().as_matrix()
    t = T_b_a.translation()
    extra = X_a.ndim - 1 - (R.ndim - 2)
    R = R.reshape(R.shape[:-2] + (1,) * extra + (3, 3))
    t = t.reshape(t.shape[:-1] + (1,) * extra + (3,))
    p = jnp.einsum("...ij,...j->...i", R, X_a[..., :3]) + t * X_a[..., 3:4]
    return jnp.concatenate([p, X_a[..., 3:4]], axis=-1)


def project(cam: Pinhole, X: Float[Array, "*shape 4"]) -> tuple[Float[Array, "*shape 2"], Float[Array, "*shape"]]:
    """Pixel coordinates of homogeneous points, and their inverse depth in this camera.

    Returns ``(uv, ρ')`` with ``ρ' = X[3] / X[2]``. The division is guarded: points
    behind the camera get a finite (meaningless) uv; test visibility with
    :func:`reproject`'s mask.
    """
    z = X[..., 2]
    z_safe = jnp.where(jnp.abs(z) < 1e-6, jnp.where(z < 0, -1e-6, 1e-6), z)
    u = cam.fx * X[..., 0] / z_safe + cam.cx
    v = cam.fy * X[..., 1] / z_safe + cam.cy
    return jnp.stack([u, v], axis=-1), X[..., 3] / z_safe


def reproject(
    cam_i: Pinhole,
    cam_j: Pinhole,
    T_j_i: jaxlie.SE3,
    uv_i: Float[Array, "*shape 2"],
    invdepth_i: Float[Array, "*shape"],
) -> tuple[Float[Array, "*shape 2"], Bool[Array, "*shape"]]:
    """Where pixels of camera i with inverse depth land in camera j.

    Returns ``(uv_j, valid)``; ``valid`` is False for points closer than
    :data:`MIN_DEPTH` in either camera (homogeneous depth ``X[2] / ρ``).
    """
    X_j = transform_homogeneous(T_j_i, backproject(cam_i, uv_i, invdepth_i))
    uv_j, _ = project(cam_j, X_j)
    # z_j = X[2]/ρ > MIN_DEPTH  <=>  X[2] > MIN_DEPTH ρ  (ρ >= 0); also require z_i > MIN_DEPTH.
    valid = (X_j[..., 2] > MIN_DEPTH * invdepth_i) & (invdepth_i < 1.0 / MIN_DEPTH) & (invdepth_i >= 0)
    return uv_j, valid


def induced_flow(
    cam: Pinhole,
    T_world_i: jaxlie.SE3,
    T_world_j: jaxlie.SE3,
    invdepth_i: Float[Array, "H W"],
) -> tuple[Float[Array, "H W 2"], Bool[Array, "H W"]]:
    """Optical flow i → j induced by two camera poses and frame i's inverse depth.

    ``flow[v, u] = uv_j - (u, v)``; identity poses give zero flow. Poses map camera to
    world (``T_world_cam``); the flow is in pixels at the resolution of ``cam``.
    """
    h, w = invdepth_i.shape
    uv = pixel_grid(h, w, invdepth_i.dtype)
    uv_j, valid = reproject(cam, cam, T_world_j.inverse() @ T_world_i, uv, invdepth_i)
    return uv_j - uv, valid
