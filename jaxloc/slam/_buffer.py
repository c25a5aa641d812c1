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

__all__ = ["KeyframeBuffer", "buffer_init", "buffer_insert", "buffer_remove", "window_edges", "last_slot", "EdgeStore", "edge_store_init", "edge_store_lookup", "active_edge_count"]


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


class EdgeStore(eqx.Module):
    """The window's last edge revisions, one row per edge of the static pattern,
    labelled by the input-frame indices of the edge's two keyframes.

    - `target`: (E, h, w, 2) target coordinates in the edge's target frame (1/8 px).
    - `confidence`, `eta`: (E, h, w) the revision's confidence and BA damping.
    - `frame_i`, `frame_j`: (E,) input frame of the source / target keyframe; -1: empty.

    The labels, not the slots, identify a revision: the buffer's slots shift when the
    oldest keyframe leaves or one is culled, and :func:`edge_store_lookup` finds each
    edge's revision wherever its pair now sits in the pattern.
    """

    target: Float[Array, "E h w 2"]
    confidence: Float[Array, "E h w"]
    eta: Float[Array, "E h w"]
    frame_i: Int[Array, " E"]
    frame_j: Int[Array, " E"]


def edge_store_init(n_edges: int, h: int, w: int, dtype=jnp.float32) -> EdgeStore:
    """An empty store for `n_edges` edges at 1/8 resolution `h` × `w`."""
    return EdgeStore(
        target=jnp.zeros((n_edges, h, w, 2), dtype),
        confidence=jnp.zeros((n_edges, h, w), dtype),
        eta=jnp.ones((n_edges, h, w), dtype),
        frame_i=jnp.full((n_edges,), -1, jnp.int32),
        frame_j=jnp.full((n_edges,), -1, jnp.int32),
    )


def edge_store_lookup(store: EdgeStore, frame_i: Int[Array, " E"], frame_j: Int[Array, " E"]) -> tuple[EdgeStore, Bool[Array, " E"]]:
    """The stored revision of each edge ``frame_i[e] → frame_j[e]`` (input-frame indices),
    as a store in the pattern's order, and whether one was stored (else the row is
    row 0's and must not be used). A stereo edge is the pair of a frame with itself."""
    match = (store.frame_i[None, :] == frame_i[:, None]) & (store.frame_j[None, :] == frame_j[:, None])
    match = match & (frame_i[:, None] >= 0)
    src = jnp.argmax(match, axis=1)
    return jax.tree.map(lambda x: x[src], store), match.any(axis=1)


def active_edge_count(size: int, radius: int, stereo: bool, active_keyframes: int) -> int:
    """How many edges a new keyframe updates with `active_keyframes` n (0: all).

    The edges that touch the newest n slots of a full window, plus 2: culling the
    second-newest keyframe joins the newest to the one r slots before it at distance r,
    a pair in both directions that no stored revision covers. With fewer keyframes in
    the buffer fewer edges touch the newest ones, so this bounds every keyframe.
    """
    ii, jj, _ = window_edges(size, radius, stereo)
    if active_keyframes == 0:
        return len(ii)
    touching = int((np.maximum(ii, jj) >= size - active_keyframes).sum())
    return min(len(ii), touching + 2)
