"""Ground-plane quantities of camera poses.

Camera axes are x right, y down, z forward (KITTI / OpenCV); the world frame is the
first left-camera frame, so the ground plane is world x–z and "down" is world +y.
"""

from __future__ import annotations

import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, Float

__all__ = ["ground_xy", "ground_heading", "ground_forward", "ground_right", "menger_curvature", "wrap_angle"]


def ground_xy(T_world_cam: jaxlie.SE3) -> Float[Array, "*batch 2"]:
    """Position on the ground plane, ``(x, z)`` of the world frame (m)."""
    t = T_world_cam.translation()
    return jnp.stack([t[..., 0], t[..., 2]], axis=-1)


def ground_heading(T_world_cam: jaxlie.SE3) -> Float[Array, "*batch"]:
    """Heading (rad) of the camera's optical axis on the ground plane.

    Measured from world +z (the initial forward direction) toward world +x (right), so
    a right turn increases it: ``atan2(f_x, f_z)`` with ``f`` the camera z axis in world.
    """
    f = T_world_cam.rotation().as_matrix()[..., :, 2]
    return jnp.arctan2(f[..., 0], f[..., 2])


def ground_forward(heading: Float[Array, "*batch"]) -> Float[Array, "*batch 2"]:
    """The unit ground direction ``(x, z)`` of `heading` (:func:`ground_heading`): ``(sin ψ, cos ψ)``."""
    return jnp.stack([jnp.sin(heading), jnp.cos(heading)], axis=-1)


def ground_right(heading: Float[Array, "*batch"]) -> Float[Array, "*batch 2"]:
    """The unit ground direction to the right of `heading`: the forward one turned by
    +90° (a right turn), ``(cos ψ, −sin ψ)``."""
    return jnp.stack([jnp.cos(heading), -jnp.sin(heading)], axis=-1)


def wrap_angle(a: Float[Array, "*batch"]) -> Float[Array, "*batch"]:
    """Wrap angles (rad) into [-π, π)."""
    return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi


def menger_curvature(
    a: Float[Array, "*batch d"], b: Float[Array, "*batch d"], c: Float[Array, "*batch d"]
) -> Float[Array, "*batch"]:
    """Menger curvature (1/m) of three points (d = 2 or 3): ``4·area / (|ab|·|bc|·|ca|)``.

    Equals 1/R for three distinct points on a circle of radius R, 0 for collinear points;
    coincident points give 0 rather than NaN (a stationary vehicle is not turning).
    """
    ab, bc, ca = b - a, c - b, a - c
    if a.shape[-1] == 2:
        cross = jnp.abs(ab[..., 0] * (-ca[..., 1]) - ab[..., 1] * (-ca[..., 0]))
    else:
        cross = jnp.linalg.norm(jnp.cross(ab, -ca), axis=-1)
    # 4·area = 2·|ab × ac|
    denom = jnp.linalg.norm(ab, axis=-1) * jnp.linalg.norm(bc, axis=-1) * jnp.linalg.norm(ca, axis=-1)
    ok = denom > 1e-12
    return jnp.where(ok, 2.0 * cross / jnp.where(ok, denom, 1.0), 0.0)
