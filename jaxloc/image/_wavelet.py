"""Orthonormal 2-D Haar wavelet transform (PyWavelets' ``'haar'`` normalisation).

For a 2×2 block ``[[a, b], [c, d]]`` (rows v, columns u) one level gives

- ``ll = (a + b + c + d) / 2``  (approximation; 2× the block mean),
- ``lh = (a + b - c - d) / 2``  (low-pass along u, high-pass along v: horizontal edges),
- ``hl = (a - b + c - d) / 2``  (high-pass along u: vertical edges),
- ``hh = (a - b - c + d) / 2``  (diagonal detail).

The transform is orthonormal (energy preserving), so level-``i`` coefficients of an
image in [0, 255] reach ``2^i · 255``. Up to the sign of the detail bands this is
``pywt.dwt2(x, 'haar')`` (``lh, hl, hh`` = ``cH, cV, cD``).
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["haar_dwt2", "haar_idwt2", "haar_wavedec2"]


def haar_dwt2(
    img: Float[Array, "*batch H W"],
) -> tuple[Float[Array, "*batch h w"], Float[Array, "*batch h w"], Float[Array, "*batch h w"], Float[Array, "*batch h w"]]:
    """One Haar level of the ``(H, W)`` axes (both even): ``(ll, lh, hl, hh)`` at half size."""
    H, W = img.shape[-2:]
    if H % 2 or W % 2:
        raise ValueError(f"haar_dwt2 needs even image sizes, got {H}x{W}")
    a = img[..., 0::2, 0::2]
    b = img[..., 0::2, 1::2]
    c = img[..., 1::2, 0::2]
    d = img[..., 1::2, 1::2]
    return (a + b + c + d) / 2, (a + b - c - d) / 2, (a - b + c - d) / 2, (a - b - c + d) / 2


def haar_idwt2(
    ll: Float[Array, "*batch h w"],
    lh: Float[Array, "*batch h w"],
    hl: Float[Array, "*batch h w"],
    hh: Float[Array, "*batch h w"],
) -> Float[Array, "*batch H W"]:
    """Inverse of :func:`haar_dwt2` (the transform is orthonormal, so it is its transpose)."""
    a = (ll + lh + hl + hh) / 2
    b = (ll + lh - hl - hh) / 2
    c = (ll - lh + hl - hh) / 2
    d = (ll - lh - hl + hh) / 2
    top = jnp.stack([a, b], axis=-1).reshape(a.shape[:-1] + (2 * a.shape[-1],))
    bot = jnp.stack([c, d], axis=-1).reshape(c.shape[:-1] + (2 * c.shape[-1],))
    return jnp.stack([top, bot], axis=-2).reshape(a.shape[:-2] + (2 * a.shape[-2], 2 * a.shape[-1]))


def haar_wavedec2(
    img: Float[Array, "*batch H W"], levels: int = 3
) -> tuple[Float[Array, "*batch h w"], list[tuple[Array, Array, Array]]]:
    """Multi-level Haar decomposition.

    Returns ``(ll_L, details)`` with ``details[i] = (lh, hl, hh)`` of level ``i + 1``
    (finest first; level ``i`` is ``H / 2^i × W / 2^i``). ``H`` and ``W`` must be
    divisible by ``2^levels``.
    """
    H, W = img.shape[-2:]
    if levels < 1:
        raise ValueError(f"levels must be >= 1, got {levels}")
    if H % (2**levels) or W % (2**levels):
        raise ValueError(f"{levels} Haar levels need sizes divisible by {2**levels}, got {H}x{W}")
    details = []
    ll = img
    for _ in range(levels):
        ll, lh, hl, hh = haar_dwt2(ll)
        details.append((lh, hl, hh))
    return ll, details
