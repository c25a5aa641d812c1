"""Training losses of the correspondence network (flow over iterations + calibrated confidence)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from jaxloc.net._config import DOWNSAMPLE
from jaxloc.net._model import CorrespondenceNet, _run_updates, coords_grid, upsample_flow

__all__ = ["Batch", "block_labels", "flow_losses", "CONF_EPE_PX"]

# A pixel's flow counts as right when its end-point error is below this (full-res px).
CONF_EPE_PX = 1.0


class Batch(eqx.Module):
    """B training pairs: images ``(B, H, W)`` in [0, 1], flow 1→2 ``(B, H, W, 2)`` (px),
    `valid` ``(B, H, W)``, `step_fraction` ``(B,)`` in (0, 1] (simulated BA), and
    `init_flow8` ``(B, h, w, 2)``: the flow the iterations start from (1/8 px; zero =
    from identity, else a perturbed ground truth — the VO starts from a prediction)."""

    image1: Float[Array, "B H W"]
    image2: Float[Array, "B H W"]
    flow: Float[Array, "B H W 2"]
    valid: Bool[Array, "B H W"]
    step_fraction: Float[Array, " B"]
    init_flow8: Float[Array, "B h w 2"]


def block_labels(
    epe: Float[Array, "B H W"], valid: Bool[Array, "B H W"], thresh: float = CONF_EPE_PX
) -> tuple[Float[Array, "B h w"], Float[Array, "B h w"]]:
    """Per 8×8 block: ``(label, mean EPE)``; label 1 when the block is mostly valid and
    its mean end-point error over valid pixels is below `thresh` px."""
    B, H, W = epe.shape
    s = DOWNSAMPLE
    v = valid.astype(epe.dtype).reshape(B, H // s, s, W // s, s)
    e = (epe * valid).reshape(B, H // s, s, W // s, s)
    n = v.sum((2, 4))
    mean = e.sum((2, 4)) / jnp.maximum(n, 1.0)
    label = ((n >= 0.5 * s * s) & (mean < thresh)).astype(epe.dtype)
    return label, mean


def flow_losses(
    model: CorrespondenceNet, batch: Batch, n_iters: int, gamma: float, conf_weight: float, max_flow: float = 400.0
) -> tuple[Float[Array, ""], dict[str, Float[Array, ""]]]:
    """γ-weighted L1 flow loss at full resolution over the iterations + BCE of the confidence
    against "block EPE < 1 px" (labels are not differentiated). Returns ``(loss, metrics)``."""
    B = batch.image1.shape[0]
    fmaps = model.encode_features(jnp.concatenate([batch.image1, batch.image2], 0))
    net, ctx = model.encode_context(batch.image1)
    pyr = model.corr_pyramid(fmaps[:B], fmaps[B:])
    h, w = fmaps.shape[-2:]
    c0 = jnp.broadcast_to(coords_grid(h, w), (B, h, w, 2))
    it = _run_updates(model, pyr, net, ctx, c0 + batch.init_flow8, n_iters, batch.step_fraction, trace=True)
    valid = batch.valid & (jnp.linalg.norm(batch.flow, axis=-1) < max_flow)
    vf = valid.astype(jnp.float32)
    nv = jnp.maximum(vf.sum(), 1.0)
    total = jnp.zeros(())
    metrics = {}
    for k in range(n_iters):
        wk = gamma ** (n_iters - 1 - k)
        up = upsample_flow(it.targets[k] - c0, it.upmask[k])
        diff = up - batch.flow
        l_flow = (jnp.abs(diff).sum(-1) * vf).sum() / nv
        epe = jnp.sqrt((diff**2).sum(-1) + 1e-12)
        label, _ = block_labels(jax.lax.stop_gradient(epe), valid)
        p = jnp.clip(it.confidence[k], 1e-6, 1 - 1e-6)
        l_conf = -(label * jnp.log(p) + (1 - label) * jnp.log1p(-p)).mean()
        total = total + wk * (l_flow + conf_weight * l_conf)
        if k == n_iters - 1:
            metrics = {
                "flow_l1": l_flow,
                "conf_bce": l_conf,
                "epe": (epe * vf).sum() / nv,
                "px1": ((epe < 1.0) * vf).sum() / nv,
                "conf_mean": it.confidence[k].mean(),
                "label_mean": label.mean(),
            }
    metrics["loss"] = total
    return total, metrics
