"""Bilinear sampling and backward warping (pixel-centre convention).

Coordinates are ``(u, v)`` in pixels of the sampled image, integer values at pixel
centres (``jaxloc.geometry.pixel_grid``), the convention of ``cv2.remap``. Sampling is
differentiable in both the image and the coordinates (piecewise linear).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from jaxloc.geometry import pixel_grid
from jaxloc.image._layout import check_padding

__all__ = ["bilinear_sample", "warp_backward"]


def _sample_one(img: Array, coords: Array, padding: str) -> tuple[Array, Array]:
    """``img`` (H, W, C), ``coords`` (..., 2) -> values (..., C), mask (...)."""
    H, W, C = img.shape
    u = coords[..., 0]
    v = coords[..., 1]
    finite = jnp.isfinite(u) & jnp.isfinite(v)
    u = jnp.where(finite, u, -2.0)
    v = jnp.where(finite, v, -2.0)
    # Inside the hull of pixel centres every tap is a real pixel.
    inside = finite & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    if padding == "border":
        # Clamping the point replicates the border pixels (cv2.BORDER_REPLICATE).
        u = jnp.clip(u, 0.0, W - 1.0)
        v = jnp.clip(v, 0.0, H - 1.0)
    u0 = jnp.floor(u)
    v0 = jnp.floor(v)
    fu = (u - u0)[..., None]
    fv = (v - v0)[..., None]
    u0 = u0.astype(jnp.int32)
    v0 = v0.astype(jnp.int32)
    flat = img.reshape(H * W, C)

    def tap(ui, vi):
        ok = (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
        idx = jnp.clip(vi, 0, H - 1) * W + jnp.clip(ui, 0, W - 1)
        val = jnp.take(flat, idx, axis=0, mode="clip")
        # Zero padding: a tap outside the image contributes 0 (cv2.BORDER_CONSTANT, 0).
        return jnp.where(ok[..., None], val, 0.0)

    out = (
        tap(u0, v0) * ((1 - fu) * (1 - fv))
        + tap(u0 + 1, v0) * (fu * (1 - fv))
        + tap(u0, v0 + 1) * ((1 - fu) * fv)
        + tap(u0 + 1, v0 + 1) * (fu * fv)
    )
    out = jnp.where(finite[..., None], out, 0.0)
    return out, inside


def bilinear_sample(
    img: Float[Array, "..."],
    coords: Float[Array, "*bc h w 2"],
    *,
    padding: str = "zeros",
    channels_last: bool = False,
) -> tuple[Float[Array, "..."], Bool[Array, "*b h w"]]:
    """Sample ``img`` at sub-pixel positions with bilinear interpolation.

    **Arguments:**

    - `img`: ``(*bi, H, W)``, or ``(*bi, H, W, C)`` with ``channels_last=True``.
    - `coords`: ``(*bc, h, w, 2)`` positions ``(u, v)`` in pixels of `img` (integer =
      pixel centre; ``u`` along W, ``v`` along H). ``*bi`` and ``*bc`` broadcast.
    - `padding`: ``"zeros"`` (taps outside the image read 0, = ``cv2.remap`` with
      ``BORDER_CONSTANT``) or ``"border"`` (the point is clamped into the image, =
      ``BORDER_REPLICATE``).

    **Returns:** ``(values, mask)``: values ``(*b, h, w[, C])`` in the image's units;
    ``mask`` is True where the point lies inside the hull of pixel centres
    ``[0, W-1] × [0, H-1]`` (all four taps real) and is finite. Non-finite coordinates
    sample 0.
    """
    check_padding(padding)
    if not channels_last:
        img = img[..., None]
    if img.ndim < 3:
        raise ValueError(f"image shape {img.shape} has no (H, W) axes")
    bi = img.shape[:-3]
    bc = coords.shape[:-3]
    b = jnp.broadcast_shapes(bi, bc)
    if math.prod(bi) == 1:
        vals, mask = _sample_one(img.reshape(img.shape[-3:]), jnp.broadcast_to(coords, b + coords.shape[-3:]), padding)
    else:
        imgs = jnp.broadcast_to(img, b + img.shape[-3:]).reshape((-1,) + img.shape[-3:])
        crd = jnp.broadcast_to(coords, b + coords.shape[-3:]).reshape((-1,) + coords.shape[-3:])
        vals, mask = jax.vmap(lambda i, c: _sample_one(i, c, padding))(imgs, crd)
        vals = vals.reshape(b + vals.shape[1:])
        mask = mask.reshape(b + mask.shape[1:])
    if not channels_last:
        vals = vals[..., 0]
    return vals, mask


def warp_backward(
    img: Float[Array, "..."],
    flow: Float[Array, "*bf h w 2"],
    *,
    padding: str = "zeros",
    channels_last: bool = False,
) -> tuple[Float[Array, "..."], Bool[Array, "*b h w"]]:
    """Backward warp: ``out[v, u] = img(u + flow_u[v, u], v + flow_v[v, u])``.

    `flow` is ``(*bf, h, w, 2)`` in pixels ``(du, dv)``, defined on the output grid
    (usually ``h, w = H, W``): the flow from the output (target) frame into `img`.
    Returns ``(warped, mask)`` as :func:`bilinear_sample`.
    """
    h, w = flow.shape[-3], flow.shape[-2]
    coords = pixel_grid(h, w, dtype=flow.dtype) + flow
    return bilinear_sample(img, coords, padding=padding, channels_last=channels_last)
