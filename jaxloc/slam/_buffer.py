"""The fixed-size keyframe buffer: ordered oldest → newest, left-aligned.

Slots ``0 .. count-1`` hold keyframes in temporal order; the rest are empty
(``valid = False``). Insertion appends (or, when full, drops the oldest and shifts);
culling removes one slot and shifts the newer ones down. Keeping the order (instead of
a ring) makes the edge pattern static: edges join slots ``1 <= |i - j| <= r`` apart.
The buffer's size is set by the config, never by the sequence: memory is O(1) in length.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import Array, Bool, Float, Int, PyTree

__all__ = ["KeyframeBuffer", "buffer_init", "buffer_insert", "buffer_remove", "window_edges", "last_slot"]


class KeyframeBuffer(eqx.Module):
    """K keyframes (oldest first).

    - `T_world_cam`: SE3 batch (K,), left camera → world.
    - `invdepth`: (K, h, w) inverse depth (1/m) at 1/8 resolution.
    - `feats`: the correspondence source's per-frame features, stacked (K, ...).
    - `t`: (K,) seconds since the first frame; `frame`: (K,) input frame index.
    - `valid`: (K,) filled slots (a prefix); `count`: () number of filled slots.
    """

    T_world_cam: jaxlie.SE3
    invdepth: Float[Array, "K h w"]
    feats: PyTree[Array]
    t: Float[Array, " K"]
    frame: Int[Array, " K"]
    valid: Bool[Array, " K"]
    count: Int[Array, ""]

    @property
    def size(self) -> int:
        return self.t.shape[0]


def buffer_init(size: int, feats_example: PyTree[Array], h: int, w: int, dtype=jnp.float32) -> KeyframeBuffer:
    """An empty buffer of `size` slots shaped like `feats_example` (one frame's features)."""
    stack = lambda x: jnp.zeros((size,) + x.shape, x.dtype)  # noqa: E731
    return KeyframeBuffer(
        T_world_cam=jaxlie.SE3(jnp.tile(jnp.array([1.0, 0, 0, 0, 0, 0, 0], dtype), (size, 1))),
        invdepth=jnp.zeros((size, h, w), dtype),
        feats=jax.tree.map(stack, feats_example),
        t=jnp.zeros((size,), dtype),
        frame=jnp.full((size,), -1, jnp.int32),
        valid=jnp.zeros((size,), bool),
        count=jnp.asarray(0, jnp.int32),
    )


def _take(buf: KeyframeBuffer, idx: Int[Array, " K"], valid: Bool[Array, " K"]) -> KeyframeBuffer:
    moved = jax.tree.map(lambda x: x[idx], (buf.T_world_cam, buf.invdepth, buf.feats, buf.t, buf.frame))
    T, inv, feats, t, frame = moved
    return KeyframeBuffer(T, inv, feats, t, jnp.where(valid, frame, -1), valid, valid.sum().astype(jnp.int32))


def last_slot(buf: KeyframeBuffer) -> Int[Array, ""]:
    """Slot of the newest keyframe (0 when empty)."""
    return jnp.maximum(buf.count - 1, 0)


def buffer_insert(
    buf: KeyframeBuffer,
    T_world_cam: jaxlie.SE3,
    invdepth: Float[Array, "h w"],
    feats: PyTree[Array],
    t: Float[Array, ""],
    frame: Int[Array, ""],
) -> tuple[KeyframeBuffer, Int[Array, ""]]:
    """Append a keyframe; when full the oldest leaves. Returns the buffer and the new slot."""
    K = buf.size
    full = buf.count >= K
    k = jnp.arange(K)
    shifted = _take(buf, jnp.where(full, jnp.minimum(k + 1, K - 1), k), jnp.where(full, k < K - 1, buf.valid))
    slot = jnp.minimum(buf.count, K - 1)
    put = lambda a, x: a.at[slot].set(x)  # noqa: E731
    new = KeyframeBuffer(
        T_world_cam=jaxlie.SE3(put(shifted.T_world_cam.wxyz_xyz, T_world_cam.wxyz_xyz)),
        invdepth=put(shifted.invdepth, invdepth),
        feats=jax.tree.map(put, shifted.feats, feats),
        t=put(shifted.t, t),
        frame=put(shifted.frame, frame),
        valid=shifted.valid.at[slot].set(True),
        count=jnp.minimum(buf.count + 1, K).astype(jnp.int32),
    )
    return new, slot


def buffer_remove(buf: KeyframeBuffer, slot: Int[Array, ""], do: Bool[Array, ""]) -> KeyframeBuffer:
    """Remove keyframe `slot` (the newer ones shift down) where `do`, else unchanged."""
    K = buf.size
    k = jnp.arange(K)
    idx = jnp.where(k >= slot, jnp.minimum(k + 1, K - 1), k)
    valid = jnp.where(k >= slot, buf.valid[idx] & (k < K - 1), buf.valid)
    removed = _take(buf, idx, valid)
    return jax.tree.map(lambda a, b: jnp.where(do, a, b), removed, buf)


def window_edges(size: int, radius: int, stereo: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Static edge pattern of the buffer: ``(ii, jj, is_stereo)``.

    All ordered slot pairs with ``1 <= |i - j| <= radius`` (both directions, as DROID's
    frontend adds them), then one stereo edge ``(i, i)`` per slot (left → right camera).
    """
    pairs = [(i, j) for i in range(size) for j in range(size) if 1 <= abs(i - j) <= radius]
    if stereo:
        pairs += [(i, i) for i in range(size)]
    ii = np.array([p[0] for p in pairs], np.int32)
    jj = np.array([p[1] for p in pairs], np.int32)
    return ii, jj, ii == jj
