"""The ConvGRU update operator and its heads (DROID-SLAM's design, unbatched per edge).

Inputs per edge i→j at 1/8 resolution: correlation features around the current target
coordinates, the motion features (current flow ``coords1 - coords0`` and the residual
``target - coords1`` that dense BA left), and the context features of frame i, entered
as their share of the GRU's gates (computed once per frame: :meth:`ConvGRU.context`). Outputs:
a revision of the target coordinates, a per-pixel confidence in (0, 1), a BA damping
term and the convex-upsampling mask.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray

from jaxloc.net._config import DOWNSAMPLE, NetConfig
from jaxloc.net._layers import conv

__all__ = ["ConvGRU", "UpdateOperator", "UPMASK_CHANNELS"]

# Convex upsampling: 3×3 neighbour weights for each of the 8×8 sub-pixels (RAFT).
UPMASK_CHANNELS = 9 * DOWNSAMPLE * DOWNSAMPLE


def _conv_same(x: Float[Array, "I y x"], weight: Float[Array, "O I k k"], bias: Float[Array, "O 1 1"] | None) -> Float[Array, "O y x"]:
    """'Same'-padded stride-1 convolution of one map with explicit weights."""
    p = weight.shape[-1] // 2
    y = jax.lax.conv_general_dilated(x[None], weight, (1, 1), ((p, p), (p, p)))[0]
    return y if bias is None else y + bias


class ConvGRU(eqx.Module):
    """3×3 convolutional GRU: ``h' = (1 - z) h + z tanh(W_q [r h, x, c])``, with
    ``z = σ(W_z [h, x, c])`` and ``r = σ(W_r [h, x, c])``.

    The context features ``c`` of an edge's source frame are the same at every update
    of that edge, so their share of the three gates (``W_{z,r,q}`` restricted to the
    context channels, biases included) is computed once per frame by :meth:`context`
    and added to the convolutions of ``[h, x]``: a 3×3 convolution is linear in its
    input channels, so this is the same GRU (to float rounding), with 96 instead of 128
    input channels per gate at every update at the shipped widths.
    """

    convz: eqx.nn.Conv2d
    convr: eqx.nn.Conv2d
    convq: eqx.nn.Conv2d
    n_context: int = eqx.field(static=True)

    def __init__(self, hidden: int, inputs: int, context: int, key: PRNGKeyArray):
        kz, kr, kq = jax.random.split(key, 3)
        n = hidden + inputs + context
        self.convz = conv(n, hidden, 3, kz)
        self.convr = conv(n, hidden, 3, kr)
        self.convq = conv(n, hidden, 3, kq)
        self.n_context = context

    def context(self, c: Float[Array, "Cd y x"]) -> Float[Array, "G y x"]:
        """The context's share of the ``z``, ``r`` and ``q`` pre-activations, stacked
        (``G = 3·Hd`` channels, biases included)."""
        gates = (self.convz, self.convr, self.convq)
        w = jnp.concatenate([g.weight[:, -self.n_context :] for g in gates], axis=0)
        b = jnp.concatenate([g.bias for g in gates], axis=0)
        return _conv_same(c, w, b)

    def __call__(self, h: Float[Array, "Hd y x"], x: Float[Array, "I y x"], ctx: Float[Array, "G y x"]) -> Float[Array, "Hd y x"]:
        """One step from state `h`, inputs `x` and the :meth:`context` term `ctx`."""
        hd, nc = h.shape[0], self.n_context
        hx = jnp.concatenate([h, x], axis=0)
        z = jax.nn.sigmoid(_conv_same(hx, self.convz.weight[:, :-nc], None) + ctx[:hd])
        r = jax.nn.sigmoid(_conv_same(hx, self.convr.weight[:, :-nc], None) + ctx[hd : 2 * hd])
        rhx = jnp.concatenate([r * h, x], axis=0)
        q = jnp.tanh(_conv_same(rhx, self.convq.weight[:, :-nc], None) + ctx[2 * hd :])
        return (1.0 - z) * h + z * q


class _Head(eqx.Module):
    c1: eqx.nn.Conv2d
    c2: eqx.nn.Conv2d

    def __init__(self, cin: int, mid: int, cout: int, k2: int, key: PRNGKeyArray):
        a, b = jax.random.split(key)
        self.c1 = conv(cin, mid, 3, a)
        self.c2 = conv(mid, cout, k2, b)

    def __call__(self, x: Float[Array, "C y x"]) -> Float[Array, "D y x"]:
        return self.c2(jax.nn.relu(self.c1(x)))


class UpdateOperator(eqx.Module):
    """Motion encoder + ConvGRU + heads. All methods act on one edge, ``(C, h, w)``."""

    corr1: eqx.nn.Conv2d
    corr2: eqx.nn.Conv2d
    flow1: eqx.nn.Conv2d
    flow2: eqx.nn.Conv2d
    motion: eqx.nn.Conv2d
    gru: ConvGRU
    delta_head: _Head
    conf_head: _Head
    mask_head: _Head
    agg1: eqx.nn.Conv2d
    agg2: _Head

    def __init__(self, cfg: NetConfig, key: PRNGKeyArray):
        ks = jax.random.split(key, 11)
        md, hd = cfg.motion_dim, cfg.hidden_dim
        self.corr1 = eqx.nn.Conv2d(cfg.corr_channels, 2 * md, 1, key=ks[0])
        self.corr2 = conv(2 * md, md, 3, ks[1])
        self.flow1 = conv(4, 32, 7, ks[2])
        self.flow2 = conv(32, 16, 3, ks[3])
        self.motion = conv(md + 16, md - 4, 3, ks[4])
        self.gru = ConvGRU(hd, md, cfg.context_dim, ks[5])
        self.delta_head = _Head(hd, cfg.head_dim, 2, 3, ks[6])
        self.conf_head = _Head(hd, cfg.head_dim, 1, 3, ks[7])
        self.mask_head = _Head(hd, 2 * cfg.head_dim, UPMASK_CHANNELS, 1, ks[8])
        self.agg1 = conv(hd, cfg.head_dim, 3, ks[9])
        self.agg2 = _Head(cfg.head_dim, cfg.head_dim, 1, 3, ks[10])

    def motion_features(
        self, corr: Float[Array, "C y x"], flow: Float[Array, "2 y x"], residual: Float[Array, "2 y x"]
    ) -> Float[Array, "M y x"]:
        fr = jnp.concatenate([flow, residual], axis=0)
        c = jax.nn.relu(self.corr2(jax.nn.relu(self.corr1(corr))))
        f = jax.nn.relu(self.flow2(jax.nn.relu(self.flow1(fr))))
        m = jax.nn.relu(self.motion(jnp.concatenate([c, f], axis=0)))
        return jnp.concatenate([m, fr], axis=0)

    def context(self, inp: Float[Array, "Cd y x"]) -> Float[Array, "G y x"]:
        """The context features' share of the GRU gates (:meth:`ConvGRU.context`), once per frame."""
        return self.gru.context(inp)

    def step(
        self,
        net: Float[Array, "Hd y x"],
        ctx: Float[Array, "G y x"],
        corr: Float[Array, "C y x"],
        flow: Float[Array, "2 y x"],
        residual: Float[Array, "2 y x"],
    ) -> tuple[Float[Array, "Hd y x"], Float[Array, "2 y x"], Float[Array, "y x"], Float[Array, "U y x"]]:
        """One GRU iteration: ``(net', delta (1/8 px), confidence (0, 1), upsampling mask)``.

        `ctx` is the source frame's :meth:`context` term."""
        m = self.motion_features(corr, flow, residual)
        net = self.gru(net, m, ctx)
        delta = self.delta_head(net)
        conf = jax.nn.sigmoid(self.conf_head(net)[0])
        # Scaled as in RAFT so that the softmax starts close to bilinear-like averaging.
        upmask = 0.25 * self.mask_head(net)
        return net, delta, conf, upmask

    def damping_features(self, net: Float[Array, "Hd y x"]) -> Float[Array, "A y x"]:
        return jax.nn.relu(self.agg1(net))

    def damping(self, feats: Float[Array, "A y x"]) -> Float[Array, "y x"]:
        """BA damping (DROID's eta), positive, from (possibly edge-averaged) features."""
        return 0.01 * jax.nn.softplus(self.agg2(feats)[0])
