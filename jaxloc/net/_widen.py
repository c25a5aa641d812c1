"""Widening the encoders of a trained network without changing what it computes.

A fine-tune that adds capacity should start where the narrow network stands, not from
random weights: on 2 CPU cores a network costs hours to train. :func:`widen` embeds a
trained network into one with wider encoder stages (Net2Net's "function-preserving"
growth, in its zero-embedding form):

- every old weight is kept at its place (old channels first on both axes);
- the weights from a *new* input channel to an *old* output channel are zero, so old
  channels see exactly what they saw before;
- the weights into a new channel are the fresh initialisation of the wide network.

Each new channel therefore computes something, but nothing reads it until training
moves the zero block: the first gradient of that block is ``dL/d(old output) ·
(new activation)``, non-zero, so the new channels join from the first step.

The encoders are the only part widened. Their layers are convolutions followed by a
per-channel norm (instance norm, one group per channel) or nothing, so a channel's
value never depends on a channel added beside it. The matching features' and the GRU's
widths stay: a wider `feature_dim` changes the correlation's ``1/sqrt(D)`` scale, and
the update operator concatenates its inputs, so appended channels would land between
old ones. Those widths must match.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxloc.net._config import NetConfig
from jaxloc.net._model import CorrespondenceNet

__all__ = ["widen", "widening_error"]


def widening_error(old: NetConfig, new: NetConfig) -> str | None:
    """Why a network of config `old` cannot be widened into `new`, or None when it can."""
    fixed = {f.name for f in dataclasses.fields(NetConfig)} - {"encoder_dims"}
    changed = sorted(n for n in fixed if getattr(old, n) != getattr(new, n))
    if changed:
        return (
            "only encoder_dims can grow from trained weights; "
            + ", ".join(f"{n} {getattr(old, n)!r} -> {getattr(new, n)!r}" for n in changed)
            + " would change what the trained layers compute"
        )
    if any(b < a for a, b in zip(old.encoder_dims, new.encoder_dims)):
        return f"encoder_dims can only grow, not {tuple(old.encoder_dims)} -> {tuple(new.encoder_dims)}"
    return None


def _embed(old: np.ndarray, fresh: np.ndarray) -> np.ndarray:
    """`old` in the leading corner of `fresh`; for a conv weight ``(O, I, ...)`` the new
    inputs of old outputs (``[:O_old, I_old:]``) are zero."""
    if old.ndim != fresh.ndim or any(a > b for a, b in zip(old.shape, fresh.shape)):
        raise ValueError(f"cannot embed an array of shape {old.shape} into {fresh.shape}")
    out = np.array(fresh, dtype=old.dtype, copy=True)
    if old.ndim >= 2:
        out[: old.shape[0], old.shape[1] :] = 0
    out[tuple(slice(0, n) for n in old.shape)] = old
    return out


def widen(model: CorrespondenceNet, into: CorrespondenceNet) -> CorrespondenceNet:
    """`model` embedded in `into`, a network with wider `encoder_dims`: same outputs.

    The new channels' incoming weights are those of `into` (a fresh initialisation).
    Raises ``ValueError`` (with :func:`widening_error`'s reason) for any other change.
    """
    why = widening_error(model.cfg, into.cfg)
    if why is not None:
        raise ValueError(why)
    old_leaves, _ = jax.tree.flatten(eqx.filter(model, eqx.is_array))
    new_params, static = eqx.partition(into, eqx.is_array)
    new_leaves, treedef = jax.tree.flatten(new_params)
    if len(old_leaves) != len(new_leaves):  # a layer that exists in only one of them
        raise ValueError(f"the networks have {len(old_leaves)} and {len(new_leaves)} weight arrays")
    leaves = [jnp.asarray(_embed(np.asarray(a), np.asarray(b))) for a, b in zip(old_leaves, new_leaves)]
    return eqx.combine(jax.tree.unflatten(treedef, leaves), static)
