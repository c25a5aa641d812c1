"""Private helpers: move an optional trailing channel axis out of the way.

Every image op works on the two axes ``(H, W)``. Images are ``(..., H, W)`` by default;
with ``channels_last=True`` they are ``(..., H, W, C)``. Ops that are naturally written
for ``(..., H, W)`` move the channel axis in front of ``H`` and back.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array


def to_channels_first(img: Array, channels_last: bool) -> Array:
    """``(..., H, W, C) -> (..., C, H, W)`` when ``channels_last``, else unchanged."""
    if channels_last:
        if img.ndim < 3:
            raise ValueError(f"channels_last image needs at least 3 axes (H, W, C), got shape {img.shape}")
        return jnp.moveaxis(img, -1, -3)
    if img.ndim < 2:
        raise ValueError(f"image needs at least 2 axes (H, W), got shape {img.shape}")
    return img


def from_channels_first(img: Array, channels_last: bool) -> Array:
    """Inverse of :func:`to_channels_first`."""
    return jnp.moveaxis(img, -3, -1) if channels_last else img


def check_padding(padding: str) -> None:
    if padding not in ("zeros", "border"):
        raise ValueError(f"padding must be 'zeros' or 'border', got {padding!r}")
