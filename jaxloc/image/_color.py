"""Colour conversion."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["rgb_to_gray"]

# ITU-R BT.601 luma weights, as cv2.COLOR_RGB2GRAY.
_BT601 = (0.299, 0.587, 0.114)


def rgb_to_gray(img: Float[Array, "*batch H W 3"], *, order: str = "rgb") -> Float[Array, "*batch H W"]:
    """Luma ``0.299 R + 0.587 G + 0.114 B`` of a channels-last colour image.

    `order` is ``"rgb"`` or ``"bgr"`` (OpenCV's channel order). Units are kept (a [0, 1]
    image stays in [0, 1]).
    """
    if order not in ("rgb", "bgr"):
        raise ValueError(f"order must be 'rgb' or 'bgr', got {order!r}")
    w = jnp.asarray(_BT601 if order == "rgb" else _BT601[::-1], img.dtype)
    return img @ w
