"""All-pairs correlation pyramid and its windowed lookup (RAFT / DROID-SLAM).

For an edge i→j the volume ``C[y, x, v, u] = <f_i(y, x), f_j(v, u)> / sqrt(D)`` is built
once; coarser levels average-pool its last two axes by 2 (ceil mode: an odd trailing
row/column is averaged on its own, so that odd feature-map sizes keep every pixel).
The lookup samples, for each source pixel, a (2r+1)² window around its current target
coordinate at every level by bilinear interpolation (zero outside the image).

Coordinates are pixel centres of the 1/8-resolution feature map, ``(x, y)`` with
``x`` the column. Level l's pixel k averages level-0 pixels ``2^l k ... 2^l k + 2^l - 1``,
so a level-0 coordinate maps to ``(x + 0.5) / 2^l - 0.5`` there.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["CorrPyramid", "corr_pyramid", "corr_lookup", "pool2_ceil", "bilinear_gather"]


class CorrPyramid(eqx.Module):
    """Correlation volumes of a batch of edges.

    `levels[l]` has shape ``(E, h, w, ceil(h / 2^l), ceil(w / 2^l))``; `radius` is static.
    """

    levels: tuple[Float[Array, "E h w _ _"], ...]
    radius: int = eqx.field(static=True)


def pool2_ceil(x: Float[Array, "*b H W"]) -> Float[Array, "*b h w"]:
    """2×2 average pooling of the last two axes, ceil mode (partial windows averaged)."""
    H, W = x.shape[-2:]
    ph, pw = H % 2, W % 2
    pad = [(0, 0)] * (x.ndim - 2) + [(0, ph), (0, pw)]
    xs = jnp.pad(x, pad)
    ones = jnp.pad(jnp.ones((H, W), x.dtype), [(0, ph), (0, pw)])
    def s(a):
        return a[..., 0::2, 0::2] + a[..., 1::2, 0::2] + a[..., 0::2, 1::2] + a[..., 1::2, 1::2]
    return s(xs) / s(ones)


def corr_pyramid(
    fmap_i: Float[Array, "E D h w"], fmap_j: Float[Array, "E D h w"], levels: int = 4, radius: int = 3
) -> CorrPyramid:
    """All-pairs correlation of ``fmap_i`` (sources) against ``fmap_j`` (targets), pooled ``levels`` times."""
    D = fmap_i.shape[1]
    c = jnp.einsum("edyx,edvu->eyxvu", fmap_i, fmap_j) / jnp.sqrt(jnp.asarray(D, fmap_i.dtype))
    out = [c]
    for _ in range(levels - 1):
        out.append(pool2_ceil(out[-1]))
    return CorrPyramid(levels=tuple(out), radius=radius)


def bilinear_gather(
    vol: Float[Array, "N h w"], x: Float[Array, "N K"], y: Float[Array, "N K"]
) -> Float[Array, "N K"]:
    """Sample each of N 2-D maps at its own K points (pixel-centre coords, zero outside)."""
    N, h, w = vol.shape
    flat = vol.reshape(N, h * w)
    x0 = jnp.floor(x)
    y0 = jnp.floor(y)
    fx = x - x0
    fy = y - y0
    x0 = x0.astype(jnp.int32)
    y0 = y0.astype(jnp.int32)
    out = jnp.zeros(x.shape, vol.dtype)
    for dy, dx, wgt in ((0, 0, (1 - fx) * (1 - fy)), (0, 1, fx * (1 - fy)), (1, 0, (1 - fx) * fy), (1, 1, fx * fy)):
        xi = x0 + dx
        yi = y0 + dy
        inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
        idx = jnp.clip(yi, 0, h - 1) * w + jnp.clip(xi, 0, w - 1)
        out = out + jnp.where(inside, jnp.take_along_axis(flat, idx, axis=1), 0.0) * wgt
    return out


def corr_lookup(pyramid: CorrPyramid, coords1: Float[Array, "E h w 2"]) -> Float[Array, "E C h w"]:
    """Correlation features around ``coords1`` (target coordinates at 1/8 resolution, px).

    Channel ``l·(2r+1)² + (dy+r)·(2r+1) + (dx+r)`` holds level l sampled at
    ``coords1_l + (dx, dy)``; returns ``(E, levels·(2r+1)², h, w)``.
    """
    r = pyramid.radius
    E, h, w, _ = coords1.shape
    d = jnp.arange(-r, r + 1, dtype=coords1.dtype)
    dy, dx = jnp.meshgrid(d, d, indexing="ij")
    dx = dx.reshape(-1)
    dy = dy.reshape(-1)
    feats = []
    for lvl, vol in enumerate(pyramid.levels):
        s = 2.0**lvl
        c = (coords1.reshape(E * h * w, 2) + 0.5) / s - 0.5
        xs = c[:, :1] + dx[None]
        ys = c[:, 1:] + dy[None]
        v = vol.reshape(E * h * w, vol.shape[-2], vol.shape[-1])
        feats.append(bilinear_gather(v, xs, ys))
    f = jnp.concatenate(feats, axis=1).reshape(E, h, w, -1)
    return jnp.moveaxis(f, -1, 1)
