"""Convolutional building blocks (equinox, unbatched ``(C, H, W)`` like ``eqx.nn.Conv2d``)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray

__all__ = ["conv", "ResBlock", "Encoder"]


def conv(cin: int, cout: int, k: int, key: PRNGKeyArray, stride: int = 1) -> eqx.nn.Conv2d:
    """'Same'-padded k×k convolution."""
    return eqx.nn.Conv2d(cin, cout, k, stride=stride, padding=k // 2, key=key)


class _Norm(eqx.Module):
    """Instance norm (GroupNorm with one group per channel) or identity."""

    gn: eqx.nn.GroupNorm | None

    def __init__(self, channels: int, kind: str):
        self.gn = eqx.nn.GroupNorm(channels, channels) if kind == "instance" else None

    def __call__(self, x: Float[Array, "C H W"]) -> Float[Array, "C H W"]:
        return x if self.gn is None else self.gn(x)


class ResBlock(eqx.Module):
    """Two 3×3 convolutions with a (strided 1×1 when needed) shortcut, ReLU after the sum."""

    conv1: eqx.nn.Conv2d
    conv2: eqx.nn.Conv2d
    norm1: _Norm
    norm2: _Norm
    shortcut: eqx.nn.Conv2d | None

    def __init__(self, cin: int, cout: int, stride: int, norm: str, key: PRNGKeyArray):
        k1, k2, k3 = jax.random.split(key, 3)
        self.conv1 = conv(cin, cout, 3, k1, stride)
        self.conv2 = conv(cout, cout, 3, k2)
        self.norm1 = _Norm(cout, norm)
        self.norm2 = _Norm(cout, norm)
        self.shortcut = None if (stride == 1 and cin == cout) else eqx.nn.Conv2d(cin, cout, 1, stride=stride, key=k3)

    def __call__(self, x: Float[Array, "C H W"]) -> Float[Array, "D h w"]:
        y = jax.nn.relu(self.norm1(self.conv1(x)))
        y = self.norm2(self.conv2(y))
        s = x if self.shortcut is None else self.shortcut(x)
        return jax.nn.relu(s + y)


class Encoder(eqx.Module):
    """Grayscale image -> features at 1/8 resolution.

    A strided 5×5 stem (1/2), then a strided residual block per stage (1/4, 1/8), one
    more residual block at 1/8 and a 1×1 projection. Deliberately light: on a CPU the
    encoders dominate the cost of a training step.
    """

    stem: eqx.nn.Conv2d
    stem_norm: _Norm
    blocks: tuple[ResBlock, ...]
    out: eqx.nn.Conv2d

    def __init__(self, dims: tuple[int, int, int], out_dim: int, norm: str, key: PRNGKeyArray):
        ks = jax.random.split(key, 5)
        d1, d2, d3 = dims
        self.stem = conv(1, d1, 5, ks[0], stride=2)
        self.stem_norm = _Norm(d1, norm)
        self.blocks = (
            ResBlock(d1, d2, 2, norm, ks[1]),
            ResBlock(d2, d3, 2, norm, ks[2]),
            ResBlock(d3, d3, 1, norm, ks[3]),
        )
        self.out = eqx.nn.Conv2d(d3, out_dim, 1, key=ks[4])

    def __call__(self, image: Float[Array, "H W"]) -> Float[Array, "C h w"]:
        # Centre the [0, 1] intensities so that the first layer sees zero-mean input.
        x = (image[None] - 0.5) * 2.0
        x = jax.nn.relu(self.stem_norm(self.stem(x)))
        for b in self.blocks:
            x = b(x)
        return self.out(x)
