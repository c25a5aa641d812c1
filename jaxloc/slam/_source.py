"""Correspondence sources behind one interface: learned, classical (OpenCV) or an oracle.

A source turns frames into per-keyframe *features* (any pytree, stacked in the keyframe
buffer), builds per-edge state for a batch of edges, and revises target coordinates:

- :meth:`features` — one frame → its features, as far as tracking the frame needs them.
- :meth:`keyframe_features` — completes them for a frame that becomes a keyframe (the
  learned source encodes the right image and the context only then: two of a frame's
  three encoder passes are skipped on the frames that are only tracked).
- :meth:`init_edges` — features of the edges' source and target frames → edge state.
- :meth:`update` — edge state + current coordinates (induced by the BA's poses and
  depths) → new edge state, target coordinates, confidence in (0, 1) and damping.

The learned source is DROID-SLAM's: correlation pyramid + ConvGRU update operator.
The classical source is OpenCV's: SGBM disparity on the stereo edge and DIS optical
flow on the temporal ones, consistency-checked (:mod:`jaxloc.classical`), a CPU method
for real data and the reference the network must beat. The oracle serves ground-truth
flow computed from the synthetic renderer's depth and poses, for testing everything
downstream of the network.
"""

from __future__ import annotations

import abc
import collections
import hashlib
import threading

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import Array, Bool, Float, Int, PyTree

from jaxloc import classical
from jaxloc.classical import ClassicalConfig
from jaxloc.geometry import Pinhole, StereoRig, pixel_grid, reproject

__all__ = ["CorrespondenceSource", "LearnedSource", "ClassicalSource", "OracleSource", "EdgeRevision", "FrameData"]


class FrameData(eqx.Module):
    """What the step receives per frame (one row of the scanned inputs).

    `left`, `right`: (H, W) grayscale in [0, 1]; `t`: seconds since the first frame;
    `present`: False on chunk padding (the step is then the identity);
    `gt_pose`: (7,) wxyz_xyz ground-truth T_world_cam (oracle only, else zeros);
    `gt_invdepth`: (h, w) ground-truth inverse depth at 1/8 (oracle only, else zeros);
    `diff_prev`: how much the pair differs from the previous input frame — the smaller
    over the two cameras of the mean absolute intensity difference (1.0 for the first
    frame); a camera that stalls repeats its frame and this drops to ~0. None (frames
    built without it): no stall detection.
    `growth`: how much more the pair changed since a few frames back than since the
    previous frame (:func:`jaxloc.slam.image_growth`; ~1 for a static scene, ``inf``
    where too few frames precede). None: the rest heuristic's hold never fires.
    Stacked over time (leading axis n) as the scan's input.
    """

    left: Float[Array, "*n H W"]
    right: Float[Array, "*n H W"]
    t: Float[Array, "*n"]
    present: Bool[Array, "*n"]
    gt_pose: Float[Array, "*n 7"]
    gt_invdepth: Float[Array, "*n h w"]
    diff_prev: Float[Array, "*n"] | None = None
    growth: Float[Array, "*n"] | None = None


class EdgeRevision(eqx.Module):
    """Output of one update on E edges (1/8-resolution pixels)."""

    target: Float[Array, "E h w 2"]
    confidence: Float[Array, "E h w"]
    eta: Float[Array, "E h w"]


class CorrespondenceSource(eqx.Module):
    """Abstract correspondence source (see the module docstring)."""

    @abc.abstractmethod
    def features(self, frame: FrameData) -> PyTree[Array]: ...

    def keyframe_features(self, frame: FrameData, feats: PyTree[Array]) -> PyTree[Array]:
        """`feats` (from :meth:`features`) completed with what only a keyframe needs;
        the same pytree structure and shapes. By default they are complete already."""
        return feats

    @abc.abstractmethod
    def init_edges(
        self, feats_i: PyTree[Array], feats_j: PyTree[Array], is_stereo: Bool[Array, " E"], ii: Int[Array, " E"]
    ) -> PyTree[Array]: ...

    @abc.abstractmethod
    def update(
        self, edges: PyTree[Array], coords1: Float[Array, "E h w 2"], target: Float[Array, "E h w 2"]
    ) -> tuple[PyTree[Array], EdgeRevision]: ...


class _LearnedFeatures(eqx.Module):
    fmap: Float[Array, "D h w"]
    fmap_right: Float[Array, "D h w"]
    net: Float[Array, "Hd h w"]
    ctx: Float[Array, "G h w"]  # the context's share of the GRU gates


class _LearnedEdges(eqx.Module):
    pyramid: PyTree[Array]
    net: Float[Array, "E Hd h w"]
    ctx: Float[Array, "E G h w"]
    ii: Int[Array, " E"]


class LearnedSource(CorrespondenceSource):
    """DROID-style learned correspondences (:class:`jaxloc.net.CorrespondenceNet`)."""

    model: eqx.Module

    def features(self, frame: FrameData) -> _LearnedFeatures:
        # tracking matches the keyframe's features against the left image's alone; the
        # right image's features and the context are a keyframe's (keyframe_features)
        fmap = self.model.encode_features(frame.left[None])[0]
        net, ctx = jax.eval_shape(self.model.encode_context, frame.left[None])  # their shapes, nothing computed
        zeros = lambda s: jnp.zeros(s.shape[1:], s.dtype)  # noqa: E731
        return _LearnedFeatures(fmap, jnp.zeros_like(fmap), zeros(net), zeros(ctx))

    def keyframe_features(self, frame: FrameData, feats: _LearnedFeatures) -> _LearnedFeatures:
        fmap_right = self.model.encode_features(frame.right[None])[0]
        net, ctx = self.model.encode_context(frame.left[None])
        return _LearnedFeatures(feats.fmap, fmap_right, net[0], ctx[0])

    def init_edges(self, feats_i, feats_j, is_stereo, ii):
        target_fmap = jnp.where(is_stereo[:, None, None, None], feats_i.fmap_right, feats_j.fmap)
        pyramid = self.model.corr_pyramid(feats_i.fmap, target_fmap)
        return _LearnedEdges(pyramid, feats_i.net, feats_i.ctx, ii)

    def update(self, edges, coords1, target):
        h, w = coords1.shape[1:3]
        coords0 = pixel_grid(h, w, coords1.dtype)
        out = self.model.update_step(edges.pyramid, edges.net, edges.ctx, coords0, coords1, target, edges.ii)
        rev = EdgeRevision(coords1 + out.delta, out.confidence, out.eta)
        return eqx.tree_at(lambda e: e.net, edges, out.net), rev


class _OracleFeatures(eqx.Module):
    gt_pose: Float[Array, "7"]
    gt_invdepth: Float[Array, "h w"]


class _FixedEdges(eqx.Module):
    """Edges whose targets do not depend on the current coordinates, with a confidence."""

    target: Float[Array, "E h w 2"]
    valid: Float[Array, "E h w"]


class _FixedSource(CorrespondenceSource):
    """A source whose edges are fixed at creation: every update returns the same
    revision, with their confidence and a fixed damping `eta`."""

    eta: eqx.AbstractVar[Float[Array, ""]]

    def update(self, edges, coords1, target):
        eta = jnp.broadcast_to(self.eta, edges.valid.shape)
        return edges, EdgeRevision(edges.target, edges.valid, eta)


class OracleSource(_FixedSource):
    """Ground-truth correspondences from depth and poses (synthetic sequences only).

    The target of pixel (u, v) of frame i in frame j (or i's right camera for a stereo
    edge) is its reprojection with the true inverse depth and the true relative pose;
    the confidence is 1 where that lands in frame j in front of the camera, else 0.
    """

    rig: StereoRig  # at feature resolution
    eta: Float[Array, ""]

    def features(self, frame: FrameData) -> _OracleFeatures:
        return _OracleFeatures(frame.gt_pose, frame.gt_invdepth)

    def init_edges(self, feats_i, feats_j, is_stereo, ii):
        cam: Pinhole = self.rig.cam
        h, w = feats_i.gt_invdepth.shape[1:]
        T_w_i = jaxlie.SE3(feats_i.gt_pose)
        T_w_j = jaxlie.SE3(feats_j.gt_pose)
        T_j_i = T_w_j.inverse() @ T_w_i
        T_stereo = jax.tree.map(lambda x: jnp.broadcast_to(x, T_j_i.wxyz_xyz.shape), self.rig.T_right_left())
        T = jax.tree.map(lambda a, b: jnp.where(is_stereo[:, None], a, b), T_stereo, T_j_i)
        grid = pixel_grid(h, w, feats_i.gt_invdepth.dtype)
        inv = feats_i.gt_invdepth
        uv, ok = jax.vmap(lambda Tk, d: reproject(cam, cam, Tk, grid, d))(T, inv)
        inside = (uv[..., 0] >= 0) & (uv[..., 0] <= w - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= h - 1)
        valid = ok & inside & (inv > 0)
        return _FixedEdges(jnp.where(valid[..., None], uv, grid[None]), valid.astype(uv.dtype))


class _ClassicalFeatures(eqx.Module):
    left: Float[Array, "H W"]
    right: Float[Array, "H W"]


class _EdgeCache:
    """Memo of classical edge results keyed by the images' bytes.

    A keyframe window re-creates the same edges at every keyframe (34 edges with 8
    keyframes and radius 2, of which 5 are new), and a new keyframe's edge from its
    predecessor is the frame's tracking edge: remembering results makes a keyframe cost
    its new edges only. The callback stays a function of its inputs (same images, same
    result), so the step is still pure; the key is a digest of the images themselves.
    """

    def __init__(self, size: int = 512):
        self.size = size
        self.items: collections.OrderedDict = collections.OrderedDict()
        self.lock = threading.Lock()

    def get(self, key, compute):
        with self.lock:
            if key in self.items:
                self.items.move_to_end(key)
                return self.items[key]
        val = compute()
        with self.lock:
            self.items[key] = val
            if len(self.items) > self.size:
                self.items.popitem(last=False)
        return val


_CACHE = _EdgeCache()


def _digest(img: np.ndarray) -> bytes:
    return hashlib.blake2b(np.ascontiguousarray(img).tobytes(), digest_size=16).digest()


def _classical_edges_host(cfg, src, dst_left, dst_right, is_stereo):
    src, dst_left, dst_right, is_stereo = (np.asarray(a) for a in (src, dst_left, dst_right, is_stereo))
    E, H, W = src.shape
    h, w = H // 8, W // 8
    target = np.zeros((E, h, w, 2), np.float32)
    conf = np.zeros((E, h, w), np.float32)
    for e in range(E):
        key_l, key_r = _digest(src[e]), _digest(dst_right[e])
        # the source frame's left-right-checked disparity (its stereo edge, and the mask
        # of its temporal edges)
        stereo = lambda a=src[e], b=dst_right[e]: classical.stereo_disparity(a, b, cfg)  # noqa: E731
        disp, ok_st = _CACHE.get(("stereo", cfg, key_l, key_r), stereo)
        if bool(is_stereo[e]):
            pooled = lambda: classical.block_targets(np.stack([-disp, np.zeros_like(disp)], -1), ok_st, cfg.min_valid_frac)  # noqa: E731
            target[e], conf[e] = _CACHE.get(("stereo8", cfg, key_l, key_r), pooled)
            continue

        # A temporal match counts where the source pixel also has a checked disparity:
        # BA moves a pose by a cell's flow through that cell's depth, and a cell without
        # one (sky, a lens drop that differs between the cameras, a one-camera occlusion)
        # only has the keyframe's mean depth — its flow, however consistent, is an outlier.
        def temporal(a=src[e], b=dst_left[e], ok_st=ok_st):
            flow, ok = classical.dense_flow(a, b, cfg)
            return classical.block_targets(flow, ok & ok_st, cfg.min_valid_frac)

        target[e], conf[e] = _CACHE.get(("flow8", cfg, key_l, key_r, _digest(dst_left[e])), temporal)
    return target, conf


class ClassicalSource(_FixedSource):
    """OpenCV correspondences on the 1/8 grid (:mod:`jaxloc.classical`), through
    ``jax.pure_callback``: SGBM disparity (left–right checked) for a stereo edge, DIS
    flow (forward–backward checked) for a temporal one. The targets do not depend on
    the current coordinates, so every update returns the same revision, the fraction of
    consistent pixels in a cell as its confidence and a fixed damping `eta`.
    """

    cfg: ClassicalConfig = eqx.field(static=True)
    eta: Float[Array, ""]

    def features(self, frame: FrameData) -> _ClassicalFeatures:
        return _ClassicalFeatures(frame.left, frame.right)

    def init_edges(self, feats_i, feats_j, is_stereo, ii):
        E, H, W = feats_i.left.shape
        shapes = (
            jax.ShapeDtypeStruct((E, H // 8, W // 8, 2), jnp.float32),
            jax.ShapeDtypeStruct((E, H // 8, W // 8), jnp.float32),
        )
        f = lambda a, b, c, d: _classical_edges_host(self.cfg, a, b, c, d)  # noqa: E731
        target, conf = jax.pure_callback(
            f, shapes, feats_i.left.astype(jnp.float32), feats_j.left.astype(jnp.float32),
            feats_i.right.astype(jnp.float32), is_stereo, vmap_method="sequential",
        )  # fmt: skip
        return _FixedEdges(target, conf)
