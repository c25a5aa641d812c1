"""The last few keyframe poses and timestamps: input of the motion models and the GRP."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, ArrayLike, Bool, Float, Int

__all__ = ["KeyframeHistory", "history_init", "history_push", "history_last"]


class KeyframeHistory(eqx.Module):
    """A shift register of the last H keyframes, oldest first (H = 3 by default).

    **Fields:**

    - `T_world_cam`: SE3 with batch (H,): keyframe poses of the left camera in the world.
    - `t`: (H,) keyframe timestamps (s).
    - `count`: () number of keyframes pushed so far, capped at H; slots of a history
      with fewer repeat the oldest keyframe.
    """

    T_world_cam: jaxlie.SE3
    t: Float[Array, " H"]
    count: Int[Array, ""]

    @property
    def size(self) -> int:
        return self.t.shape[-1]


def history_init(T_world_cam: jaxlie.SE3, t: Float[ArrayLike, ""], size: int = 3) -> KeyframeHistory:
    """A history holding the single keyframe `T_world_cam` at time `t` (s)."""
    if size < 3:
        raise ValueError("the constant-acceleration model and the curvature need size >= 3")
    wxyz_xyz = jnp.broadcast_to(T_world_cam.wxyz_xyz, (size, 7))
    t = jnp.asarray(t, wxyz_xyz.dtype)
    return KeyframeHistory(jaxlie.SE3(wxyz_xyz), jnp.full((size,), t), jnp.asarray(1, jnp.int32))


def history_push(
    history: KeyframeHistory,
    T_world_cam: jaxlie.SE3,
    t: Float[ArrayLike, ""],
    replace_last: Bool[ArrayLike, ""] = False,
) -> KeyframeHistory:
    """Append keyframe `T_world_cam` at `t` (s), dropping the oldest.

    With `replace_last` (the previous keyframe was culled, e.g. by the infeasible-turn
    heuristic) the newest entry is overwritten instead, so the culled keyframe no longer
    feeds the motion models.
    """
    wxyz_xyz = history.T_world_cam.wxyz_xyz
    new = T_world_cam.wxyz_xyz.astype(wxyz_xyz.dtype)
    t = jnp.asarray(t, history.t.dtype)
    shifted = jnp.concatenate([wxyz_xyz[1:], new[None]], axis=0)
    replaced = wxyz_xyz.at[-1].set(new)
    replace_last = jnp.asarray(replace_last) & (history.count > 1)
    pushed = jax.tree.map(
        lambda a, b: jnp.where(replace_last, a, b),
        (replaced, history.t.at[-1].set(t), history.count),
        (shifted, jnp.concatenate([history.t[1:], t[None]]), jnp.minimum(history.count + 1, history.size)),
    )
    return KeyframeHistory(jaxlie.SE3(pushed[0]), pushed[1], pushed[2].astype(jnp.int32))


def history_last(history: KeyframeHistory, k: int = 0) -> tuple[jaxlie.SE3, Array]:
    """The k-th newest keyframe (k = 0: the last) pose and timestamp (s)."""
    i = history.size - 1 - k
    return jaxlie.SE3(history.T_world_cam.wxyz_xyz[i]), history.t[i]
