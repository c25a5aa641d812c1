"""Sprite compositing: scatter-add small square patches into an image.

Drops, streak samples and glare blobs each touch a few hundred pixels; rendering them
as fixed-size patches (static shapes) scattered into the image costs O(sprites ×
patch) instead of O(sprites × image).
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float, Int


def patch_offsets(radius: int) -> tuple[Int[Array, "S S"], Int[Array, "S S"]]:
    """Integer offsets ``(du, dv)`` of a ``(2r+1) × (2r+1)`` patch, ``[dv, du]`` indexed."""
    r = jnp.arange(-radius, radius + 1, dtype=jnp.int32)
    dv, du = jnp.meshgrid(r, r, indexing="ij")
    return du, dv


def splat(
    u: Int[Array, "*pts"], v: Int[Array, "*pts"], values: Float[Array, "*pts C"], height: int, width: int
) -> Float[Array, "H W C"]:
    """Sum ``values`` into an ``(height, width, C)`` image at integer pixels ``(u, v)``;
    points outside the image are dropped."""
    ok = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    idx = jnp.where(ok, v * width + u, height * width).reshape(-1)
    C = values.shape[-1]
    out = jnp.zeros((height * width, C), values.dtype)
    out = out.at[idx].add(values.reshape(-1, C), mode="drop")
    return out.reshape(height, width, C)


def splat_bilinear(
    u: Float[Array, "*pts"], v: Float[Array, "*pts"], weight: Float[Array, "*pts"], height: int, width: int
) -> Float[Array, "H W"]:
    """Anti-aliased point splatting: each point spreads `weight` over its 4 nearest
    pixel centres with bilinear weights (the adjoint of bilinear sampling)."""
    u0 = jnp.floor(u)
    v0 = jnp.floor(v)
    fu = u - u0
    fv = v - v0
    u0 = u0.astype(jnp.int32)
    v0 = v0.astype(jnp.int32)
    us = jnp.stack([u0, u0 + 1, u0, u0 + 1], -1)
    vs = jnp.stack([v0, v0, v0 + 1, v0 + 1], -1)
    ws = jnp.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv], -1) * weight[..., None]
    return splat(us, vs, ws[..., None], height, width)[..., 0]
