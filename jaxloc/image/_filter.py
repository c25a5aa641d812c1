"""Separable Gaussian filtering (``cv2.GaussianBlur`` semantics, in JAX)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from jaxloc.image._layout import from_channels_first, to_channels_first

__all__ = ["gaussian_kernel1d", "gaussian_radius", "gaussian_blur", "separable_filter"]


def gaussian_radius(sigma: float) -> int:
    """Default kernel radius for a concrete `sigma` (pixels): OpenCV's choice for float
    images, ``ksize = round(8 σ + 1) | 1`` (so ±4σ)."""
    ksize = int(round(float(sigma) * 8 + 1)) | 1
    return (ksize - 1) // 2


def gaussian_kernel1d(sigma: Float[ArrayLike, ""], radius: int) -> Float[Array, " K"]:
    """Normalised 1-D Gaussian taps at offsets ``-radius .. radius`` (σ in pixels).

    `sigma` may be traced (the taps are differentiable in it); ``σ -> 0`` gives the
    identity kernel exactly.
    """
    x = jnp.arange(-int(radius), int(radius) + 1, dtype=jnp.result_type(float))
    s = jnp.maximum(jnp.asarray(sigma, x.dtype), 1e-3)
    k = jnp.exp(-0.5 * (x / s) ** 2)
    return k / jnp.sum(k)


def _filter_axis(x: Array, taps: Array, axis: int) -> Array:
    r = (taps.shape[0] - 1) // 2
    if r == 0:
        return x * taps[0]
    n = x.shape[axis]
    if r >= n:
        raise ValueError(f"filter radius {r} needs an axis longer than {r}, got {n}")
    pad = [(0, 0)] * x.ndim
    pad[axis] = (r, r)
    # numpy "reflect" = OpenCV BORDER_REFLECT_101 (edge pixel not repeated).
    xp = jnp.pad(x, pad, mode="reflect")
    taps = taps.astype(x.dtype)
    out = jnp.zeros_like(x)
    for k in range(2 * r + 1):  # shifted sums fuse into one loop in XLA
        out = out + taps[k] * _slice(xp, k, n, axis)
    return out


def _slice(x: Array, start: int, size: int, axis: int) -> Array:
    idx = [slice(None)] * x.ndim
    idx[axis] = slice(start, start + size)
    return x[tuple(idx)]


def separable_filter(
    img: Float[Array, "..."],
    taps_y: Float[Array, " Ky"],
    taps_x: Float[Array, " Kx"],
    *,
    channels_last: bool = False,
) -> Float[Array, "..."]:
    """Correlate the ``(H, W)`` axes with odd-length taps (centre tap at the middle),
    border ``BORDER_REFLECT_101`` (``cv2.sepFilter2D`` default)."""
    if taps_y.shape[0] % 2 != 1 or taps_x.shape[0] % 2 != 1:
        raise ValueError("filter taps must have odd length")
    x = to_channels_first(img, channels_last)
    x = _filter_axis(x, taps_y, x.ndim - 2)
    x = _filter_axis(x, taps_x, x.ndim - 1)
    return from_channels_first(x, channels_last)


def gaussian_blur(
    img: Float[Array, "..."],
    sigma: Float[ArrayLike, ""],
    *,
    radius: int | None = None,
    channels_last: bool = False,
) -> Float[Array, "..."]:
    """Isotropic Gaussian blur with standard deviation `sigma` (pixels).

    `radius` (static) defaults to :func:`gaussian_radius` of a concrete `sigma`, which
    makes this ``cv2.GaussianBlur(img, (0, 0), sigma)`` for float images (border
    ``BORDER_REFLECT_101``). Pass `radius` to blur with a traced `sigma`.
    """
    if radius is None:
        try:
            s = float(np.asarray(sigma))
        except Exception as e:  # a tracer
            raise ValueError("gaussian_blur with a traced sigma needs an explicit static radius") from e
        radius = gaussian_radius(s)
    taps = gaussian_kernel1d(sigma, int(radius))
    return separable_filter(img, taps, taps, channels_last=channels_last)
