"""The relative pose of every edge of a training window."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, Bool, Float, Int

__all__ = ["edge_transforms"]


def edge_transforms(T: jaxlie.SE3, baseline: Float[Array, ""], ii: Int[Array, " E"], jj: Int[Array, " E"], st: Bool[Array, " E"]) -> jaxlie.SE3:
    """``T_j⁻¹ T_i`` of each temporal edge (`T` ``(F,)`` T_world_cam) and, for a stereo edge
    (`st`), left to right: the right camera sits at +`baseline` along the left one's x."""
    take = lambda k: jax.tree.map(lambda x: x[k], T)  # noqa: E731
    T_ji = take(jj).inverse() @ take(ii)
    T_rl = jaxlie.SE3.from_translation(jnp.stack([-baseline, 0.0, 0.0]).astype(T.wxyz_xyz.dtype))
    return jaxlie.SE3(jnp.where(st[:, None], T_rl.wxyz_xyz[None], T_ji.wxyz_xyz))
