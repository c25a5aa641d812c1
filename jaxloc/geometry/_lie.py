"""Rigid and similarity transforms.

SE3/SO3 come from jaxlie (well tested, pytrees, exp/log with small-angle care). jaxlie
has no Sim3, and ATE alignment needs one, so :class:`Sim3` is our own small class: a
rotation, a translation and a log-scale, composed as ``x -> s R x + t``.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, ArrayLike, Float

SE3 = jaxlie.SE3
SO3 = jaxlie.SO3

__all__ = ["SE3", "SO3", "Sim3", "se3_from_matrix", "se3_to_matrix", "se3_interpolate"]


def se3_from_matrix(T: Float[Array, "*batch 4 4"] | Float[Array, "*batch 3 4"]) -> jaxlie.SE3:
    """SE3 from homogeneous (…, 4, 4) or KITTI-style (…, 3, 4) matrices.

    The rotation block is re-orthonormalised (via jaxlie's quaternion conversion) so
    that matrices read from text files with rounding still give a valid rotation.
    """
    T = jnp.asarray(T)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    return jaxlie.SE3.from_rotation_and_translation(jaxlie.SO3.from_matrix(R), t)


def se3_to_matrix(T: jaxlie.SE3) -> Float[Array, "*batch 4 4"]:
    """Homogeneous 4×4 matrices of a (batched) SE3."""
    return T.as_matrix()


def se3_interpolate(T_a: jaxlie.SE3, T_b: jaxlie.SE3, alpha: Float[ArrayLike, "*batch"]) -> jaxlie.SE3:
    """Geodesic interpolation ``T_a · exp(α · log(T_a⁻¹ T_b))``; α=0 gives T_a, α=1 gives T_b."""
    delta = (T_a.inverse() @ T_b).log()
    return T_a @ jaxlie.SE3.exp(jnp.asarray(alpha)[..., None] * delta)


class Sim3(eqx.Module):
    """A similarity transform ``p -> s · R p + t`` (7 DoF).

    **Fields:**

    - `rotation`: an :class:`SO3` (jaxlie).
    - `translation`: (…, 3), in the target frame's units.
    - `log_scale`: (…,) natural log of the scale ``s``.
    """

    rotation: jaxlie.SO3
    translation: Float[Array, "*batch 3"]
    log_scale: Float[Array, "*batch"]

    @staticmethod
    def identity(dtype=jnp.float32) -> "Sim3":
        return Sim3(jaxlie.SO3(jnp.array([1.0, 0.0, 0.0, 0.0], dtype)), jnp.zeros(3, dtype), jnp.zeros((), dtype))

    @staticmethod
    def from_scale_rotation_translation(scale, rotation: jaxlie.SO3, translation) -> "Sim3":
        return Sim3(rotation, jnp.asarray(translation), jnp.log(jnp.asarray(scale)))

    @staticmethod
    def from_matrix(M: Float[Array, "*batch 4 4"]) -> "Sim3":
        """From ``[[sR, t], [0, 1]]``; the scale is the cube root of det(sR)."""
        M = jnp.asarray(M)
        sR = M[..., :3, :3]
        s = jnp.cbrt(jnp.linalg.det(sR))
        return Sim3(jaxlie.SO3.from_matrix(sR / s[..., None, None]), M[..., :3, 3], jnp.log(s))

    @property
    def scale(self) -> Float[Array, "*batch"]:
        return jnp.exp(self.log_scale)

    def as_matrix(self) -> Float[Array, "*batch 4 4"]:
        sR = self.scale[..., None, None] * self.rotation.as_matrix()
        top = jnp.concatenate([sR, self.translation[..., :, None]], axis=-1)
        bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], top.dtype), top.shape[:-2] + (1, 4))
        return jnp.concatenate([top, bottom], axis=-2)

    def apply(self, p: Float[Array, "*batch 3"]) -> Float[Array, "*batch 3"]:
        return self.scale[..., None] * self.rotation.apply(p) + self.translation

    def inverse(self) -> "Sim3":
        R_inv = self.rotation.inverse()
        s_inv = jnp.exp(-self.log_scale)
        return Sim3(R_inv, -s_inv[..., None] * R_inv.apply(self.translation), -self.log_scale)

    def __matmul__(self, other: "Sim3") -> "Sim3":
        return Sim3(
            self.rotation @ other.rotation,
            self.apply(other.translation),
            self.log_scale + other.log_scale,
        )

    def apply_se3(self, T: jaxlie.SE3) -> jaxlie.SE3:
        """Map a pose by the similarity: rotation composed, position mapped (scale drops out of R)."""
        return jaxlie.SE3.from_rotation_and_translation(self.rotation @ T.rotation(), self.apply(T.translation()))
