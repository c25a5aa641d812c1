"""`CorrespondenceNet`: encoders + correlation + update operator, and the jitted drivers.

Shapes: images ``(B, H, W)`` grayscale in [0, 1] with H and W divisible by 8; feature
maps channel-first ``(B, C, h, w)`` at ``h = H/8, w = W/8``; coordinates channel-last
``(E, h, w, 2)`` as ``(x, y)`` pixel centres of the 1/8 map; flows in 1/8-resolution
pixels unless a name says ``full``.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, Int, PRNGKeyArray

from jaxloc.errors import JaxlocError
from jaxloc.net._config import DOWNSAMPLE, NetConfig
from jaxloc.net._corr import CorrPyramid, corr_lookup, corr_pyramid
from jaxloc.net._layers import Encoder
from jaxloc.net._update import UPMASK_CHANNELS, UpdateOperator

__all__ = [
    "CorrespondenceNet",
    "UpdateOutput",
    "Iterates",
    "check_image_size",
    "coords_grid",
    "upsample_flow",
    "encode",
    "run_updates",
    "motion_filter_flow",
    "predict_flow",
]


def check_image_size(height: int, width: int, what: str = "<images>") -> None:
    """Raise :class:`JaxlocError` unless both sizes are positive multiples of 8."""
    if height % DOWNSAMPLE or width % DOWNSAMPLE or height < DOWNSAMPLE or width < DOWNSAMPLE:
        raise JaxlocError(
            what,
            f"image size {height}x{width} (HxW) is not divisible by {DOWNSAMPLE}: the correspondence "
            f"network works at 1/{DOWNSAMPLE} resolution; crop or resize to a multiple of {DOWNSAMPLE}",
        )


def coords_grid(h: int, w: int, dtype=jnp.float32) -> Float[Array, "h w 2"]:
    """Identity coordinates ``grid[y, x] = (x, y)`` of an h×w map."""
    y, x = jnp.meshgrid(jnp.arange(h, dtype=dtype), jnp.arange(w, dtype=dtype), indexing="ij")
    return jnp.stack([x, y], axis=-1)


class UpdateOutput(eqx.Module):
    """Result of one update iteration on E edges.

    - `net`: new GRU state ``(E, hidden, h, w)``.
    - `delta`: revision of the target coordinates ``(E, h, w, 2)``, 1/8 px.
    - `confidence`: ``(E, h, w)`` in (0, 1): probability that the revised flow is within
      1 px (full resolution) of the truth.
    - `eta`: BA damping ``(E, h, w)`` (> 0), averaged over edges of the same source frame
      when `ii` was given.
    - `upmask`: convex-upsampling logits ``(E, 576, h, w)``.
    """

    net: Float[Array, "E Hd h w"]
    delta: Float[Array, "E h w 2"]
    confidence: Float[Array, "E h w"]
    eta: Float[Array, "E h w"]
    upmask: Float[Array, "E U h w"]


class Iterates(eqx.Module):
    """Result of :func:`run_updates`.

    - `net`: final GRU state ``(E, hidden, h, w)``.
    - `coords1`: coordinates after the last iteration ``(E, h, w, 2)``.
    - `targets`: ``coords1_k + delta_k`` per iteration ``(N, E, h, w, 2)`` (N = n_iters with
      ``trace=True``, else 1: the last).
    - `confidence`: ``(N, E, h, w)``; `upmask`: ``(N, E, 576, h, w)``; `eta`: last ``(E, h, w)``.
    """

    net: Float[Array, "E Hd h w"]
    coords1: Float[Array, "E h w 2"]
    targets: Float[Array, "N E h w 2"]
    confidence: Float[Array, "N E h w"]
    upmask: Float[Array, "N E U h w"]
    eta: Float[Array, "E h w"]


class CorrespondenceNet(eqx.Module):
    """DROID-style dense correspondence network (feature/context encoders + update operator).

    Construct with ``CorrespondenceNet(cfg, key)``; `cfg` is static (it sets shapes).
    """

    fnet: Encoder
    cnet: Encoder
    update: UpdateOperator
    cfg: NetConfig = eqx.field(static=True)

    def __init__(self, cfg: NetConfig, key: PRNGKeyArray):
        kf, kc, ku = jax.random.split(key, 3)
        self.cfg = cfg
        self.fnet = Encoder(cfg.encoder_dims, cfg.feature_dim, cfg.norm, kf)
        self.cnet = Encoder(cfg.encoder_dims, cfg.hidden_dim + cfg.context_dim, "none", kc)
        self.update = UpdateOperator(cfg, ku)

    def encode_features(self, images: Float[Array, "B H W"]) -> Float[Array, "B D h w"]:
        """Matching features of grayscale images in [0, 1], at 1/8 resolution."""
        check_image_size(*images.shape[-2:])
        return jax.vmap(self.fnet)(images)

    def encode_context(self, images: Float[Array, "B H W"]) -> tuple[Float[Array, "B Hd h w"], Float[Array, "B G h w"]]:
        """Initial GRU state ``net = tanh(.)`` and context term ``ctx`` of source frames.

        The context features ``relu(.)`` enter every update of an edge unchanged, so
        they are returned as their share of the GRU's gates (``G = 3·hidden_dim``
        channels, ``ConvGRU.context`` in jaxloc/net/_update.py), computed here once per
        frame.
        """
        check_image_size(*images.shape[-2:])
        c = jax.vmap(self.cnet)(images)
        hd = self.cfg.hidden_dim
        return jnp.tanh(c[:, :hd]), jax.vmap(self.update.context)(jax.nn.relu(c[:, hd:]))

    def corr_pyramid(self, fmap_i: Float[Array, "E D h w"], fmap_j: Float[Array, "E D h w"]) -> CorrPyramid:
        """Correlation pyramid of the edges ``i → j`` (features of sources and targets)."""
        return corr_pyramid(fmap_i, fmap_j, self.cfg.corr_levels, self.cfg.corr_radius)

    def lookup(self, pyramid: CorrPyramid, coords1: Float[Array, "E h w 2"]) -> Float[Array, "E C h w"]:
        """Correlation features around the target coordinates (1/8 px)."""
        return corr_lookup(pyramid, coords1)

    def update_step(
        self,
        pyramid: CorrPyramid,
        net: Float[Array, "E Hd h w"],
        ctx: Float[Array, "E G h w"],
        coords0: Float[Array, "h w 2"],
        coords1: Float[Array, "E h w 2"],
        target: Float[Array, "E h w 2"] | None = None,
        ii: Int[ArrayLike, " E"] | None = None,
    ) -> UpdateOutput:
        """One update iteration on E edges.

        `net` and `ctx` are the GRU state and the source frame's context term
        (:meth:`encode_context`) of each edge; `coords1` are the current target coordinates (e.g. induced by the BA's poses and
        depths), `target` the previous iteration's ``coords1 + delta`` (BA's residual is
        ``target - coords1``; None means zero). With `ii` (source frame of each edge), the
        damping is averaged over edges that share a source frame (DROID's GraphAgg).
        """
        corr = self.lookup(pyramid, coords1)
        flow = coords1 - coords0[None]
        resid = jnp.zeros_like(coords1) if target is None else target - coords1
        net, delta, conf, upmask = jax.vmap(self.update.step)(
            net, ctx, corr, jnp.moveaxis(flow, -1, 1), jnp.moveaxis(resid, -1, 1)
        )
        feats = jax.vmap(self.update.damping_features)(net)
        if ii is not None:
            ii = jnp.asarray(ii)
            same = (ii[:, None] == ii[None, :]).astype(feats.dtype)
            feats = jnp.einsum("ef,fayx->eayx", same / same.sum(1, keepdims=True), feats)
        eta = jax.vmap(self.update.damping)(feats)
        return UpdateOutput(net=net, delta=jnp.moveaxis(delta, 1, -1), confidence=conf, eta=eta, upmask=upmask)


def upsample_flow(flow: Float[Array, "E h w 2"], upmask: Float[Array, "E U h w"]) -> Float[Array, "E H W 2"]:
    """Convex upsampling (RAFT) of a 1/8-resolution flow to full resolution, in full-res px.

    Each full-resolution pixel is a softmax-weighted average of the 3×3 coarse
    neighbourhood of its coarse pixel (replicated at the border), times 8.
    """
    E, h, w, _ = flow.shape
    s = DOWNSAMPLE
    m = jax.nn.softmax(upmask.reshape(E, 9, s, s, h, w), axis=1)
    f = jnp.pad(flow * s, ((0, 0), (1, 1), (1, 1), (0, 0)), mode="edge")
    nb = jnp.stack([f[:, dy : dy + h, dx : dx + w] for dy in range(3) for dx in range(3)], axis=1)  # E 9 h w 2
    up = jnp.einsum("eksthw,ekhwc->ehswtc", m, nb)  # E h s w t 2
    return up.reshape(E, h * s, w * s, 2)


@eqx.filter_jit
def encode(
    model: CorrespondenceNet, images: Float[Array, "B H W"]
) -> tuple[Float[Array, "B D h w"], Float[Array, "B Hd h w"], Float[Array, "B G h w"]]:
    """Jitted ``(fmap, net, ctx)`` of a batch of frames (:meth:`CorrespondenceNet.encode_context`)."""
    net, ctx = model.encode_context(images)
    return model.encode_features(images), net, ctx


def _run_updates(
    model: CorrespondenceNet,
    pyramid: CorrPyramid,
    net: Float[Array, "E Hd h w"],
    ctx: Float[Array, "E G h w"],
    coords1: Float[Array, "E h w 2"],
    n_iters: int,
    step_fraction: Float[ArrayLike, "*e"] = 1.0,
    ii: Int[ArrayLike, " E"] | None = None,
    trace: bool = False,
) -> Iterates:
    """Jitted: `n_iters` update iterations on a batch of E edges (static `n_iters`, `trace`).
    
    Arguments: `model`, the edges' correlation `pyramid`, initial GRU state `net` and
    context term `ctx` of each edge's source frame (:meth:`CorrespondenceNet.encode_context`), initial target coordinates `coords1`
    (1/8 px; identity = ``coords_grid``), `step_fraction` (scalar or per edge; 1 = adopt
    each revision fully, as without BA), optional source-frame ids `ii`. Returns
    :class:`Iterates`.
    """
    h, w = coords1.shape[1:3]
    coords0 = coords_grid(h, w, coords1.dtype)
    frac = jnp.broadcast_to(jnp.asarray(step_fraction, coords1.dtype), coords1.shape[:1])[:, None, None, None]

    # A Python loop (unrolled): XLA:CPU runs convolutions inside a while loop several
    # times slower than unrolled ones, and n_iters is small.
    c1, target = coords1, coords1
    ys = []
    for _ in range(n_iters):
        out = model.update_step(pyramid, net, ctx, coords0, c1, target, ii)
        tgt = c1 + out.delta
        ys.append((tgt, out.confidence, out.upmask, out.eta))
        net = out.net
        # Coordinates are not differentiated through across iterations (RAFT/DROID);
        # a fraction < 1 imitates a BA that adopts only part of the revision.
        c1 = jax.lax.stop_gradient(c1 + frac * out.delta)
        target = jax.lax.stop_gradient(tgt)
    if not trace:
        ys = ys[-1:]
    targets, conf, upmask = (jnp.stack([y[k] for y in ys]) for k in range(3))
    return Iterates(net=net, coords1=c1, targets=targets, confidence=conf, upmask=upmask, eta=ys[-1][3])



run_updates = eqx.filter_jit(_run_updates)


@eqx.filter_jit
def motion_filter_flow(
    model: CorrespondenceNet,
    fmap_key: Float[Array, "D h w"],
    fmap_new: Float[Array, "D h w"],
    net_key: Float[Array, "Hd h w"],
    ctx_key: Float[Array, "G h w"],
) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """DROID's motion filter: one update at identity flow from the last keyframe to a new frame.

    Returns ``(mean |delta| in 1/8-resolution px, mean confidence)``.
    """
    h, w = fmap_key.shape[1:]
    pyr = model.corr_pyramid(fmap_key[None], fmap_new[None])
    c0 = coords_grid(h, w, fmap_key.dtype)
    out = model.update_step(pyr, net_key[None], ctx_key[None], c0, c0[None])
    return jnp.linalg.norm(out.delta, axis=-1).mean(), out.confidence.mean()


@functools.partial(eqx.filter_jit)
def predict_flow(
    model: CorrespondenceNet, images_i: Float[Array, "E H W"], images_j: Float[Array, "E H W"], n_iters: int
) -> tuple[Float[Array, "E H W 2"], Float[Array, "E h w"], Float[Array, "E h w 2"]]:
    """Jitted flow from `images_i` to `images_j` starting at zero flow.

    Returns ``(flow at full resolution (full-res px), confidence (1/8 res), flow at 1/8 (1/8 px))``.
    """
    E = images_i.shape[0]
    fmaps = model.encode_features(jnp.concatenate([images_i, images_j], axis=0))
    net, ctx = model.encode_context(images_i)
    pyr = model.corr_pyramid(fmaps[:E], fmaps[E:])
    h, w = fmaps.shape[-2:]
    c0 = jnp.broadcast_to(coords_grid(h, w, fmaps.dtype), (E, h, w, 2))
    it = _run_updates(model, pyr, net, ctx, c0, n_iters)
    flow8 = it.targets[-1] - c0
    return upsample_flow(flow8, it.upmask[-1]), it.confidence[-1], flow8

