"""Resizing and pyramids with the pixel-centre convention of ``jaxloc.geometry``.

Output pixel ``i`` of a resize from ``N`` to ``n`` samples the input at
``x = (i + 0.5) N / n - 0.5`` (``Pinhole.scaled``), as ``cv2.resize`` does. Both
methods are separable, linear in the image, and differentiable.
"""

from __future__ import annotations

import numpy as np
import jax.numpy as jnp
from jaxtyping import Array, Float

from jaxloc.image._layout import from_channels_first, to_channels_first

__all__ = ["resize", "avg_pool", "pyramid"]


def _linear_taps(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left tap, right tap and right weight of bilinear resampling along one axis."""
    x = (np.arange(n_out, dtype=np.float64) + 0.5) * (n_in / n_out) - 0.5
    x = np.clip(x, 0.0, n_in - 1.0)  # clamp like cv2 INTER_LINEAR (border replicate)
    i0 = np.floor(x).astype(np.int32)
    f = x - i0
    i1 = np.minimum(i0 + 1, n_in - 1)
    return i0, i1, f


def _area_matrix(n_in: int, n_out: int) -> np.ndarray:
    """(n_out, n_in) box-filter weights: output cell i averages input [i s, (i+1) s)."""
    s = n_in / n_out
    lo = np.arange(n_out)[:, None] * s
    hi = lo + s
    j = np.arange(n_in)[None, :]
    overlap = np.clip(np.minimum(hi, j + 1) - np.maximum(lo, j), 0.0, None)
    return overlap / s


def _resize_axis(img: Array, n_out: int, axis: int, method: str) -> Array:
    n_in = img.shape[axis]
    if n_in == n_out:
        return img
    if method == "bilinear":
        i0, i1, f = _linear_taps(n_in, n_out)
        shape = [1] * img.ndim
        shape[axis] = n_out
        f = jnp.asarray(f, img.dtype).reshape(shape)
        return jnp.take(img, i0, axis=axis) * (1 - f) + jnp.take(img, i1, axis=axis) * f
    # area
    if n_out > n_in:
        raise ValueError(f"method='area' only shrinks (axis of {n_in} -> {n_out}); use 'bilinear' to enlarge")
    if n_in % n_out == 0:
        k = n_in // n_out
        x = jnp.moveaxis(img, axis, -1)
        x = x.reshape(x.shape[:-1] + (n_out, k)).mean(-1)
        return jnp.moveaxis(x, -1, axis)
    A = jnp.asarray(_area_matrix(n_in, n_out), img.dtype)
    x = jnp.moveaxis(img, axis, -1)
    return jnp.moveaxis(x @ A.T, -1, axis)


def resize(
    img: Float[Array, "..."],
    height: int,
    width: int,
    *,
    method: str = "bilinear",
    channels_last: bool = False,
) -> Float[Array, "..."]:
    """Resize the ``(H, W)`` axes of `img` to (`height`, `width`) pixels.

    - ``method="bilinear"``: linear interpolation at the pixel-centre positions, edge
      samples clamped; equals ``cv2.resize(..., interpolation=cv2.INTER_LINEAR)`` on
      float images. No anti-aliasing: shrink with ``"area"``.
    - ``method="area"``: each output pixel is the mean of the input area it covers
      (fractional overlaps weighted), = ``cv2.INTER_AREA`` when shrinking; an integer
      factor is plain average pooling. Only shrinks.
    """
    if method not in ("bilinear", "area"):
        raise ValueError(f"method must be 'bilinear' or 'area', got {method!r}")
    if height < 1 or width < 1:
        raise ValueError(f"output size must be positive, got {height}x{width}")
    x = to_channels_first(img, channels_last)
    x = _resize_axis(x, int(height), x.ndim - 2, method)
    x = _resize_axis(x, int(width), x.ndim - 1, method)
    return from_channels_first(x, channels_last)


def avg_pool(
    img: Float[Array, "..."],
    factor: int,
    *,
    channels_last: bool = False,
) -> Float[Array, "..."]:
    """Average pooling by an integer `factor` (``h = H // factor``).

    Rows and columns beyond a multiple of `factor` are dropped (at the bottom / right),
    so pixel ``k`` of the result covers input pixels ``factor·k .. factor·k+factor-1``
    and intrinsics follow ``Pinhole.scaled(1/factor, 1/factor)``.
    """
    factor = int(factor)
    if factor < 1:
        raise ValueError(f"factor must be >= 1, got {factor}")
    x = to_channels_first(img, channels_last)
    H, W = x.shape[-2:]
    h, w = H // factor, W // factor
    if h < 1 or w < 1:
        raise ValueError(f"image {H}x{W} is smaller than the pooling factor {factor}")
    x = x[..., : h * factor, : w * factor]
    x = x.reshape(x.shape[:-2] + (h, factor, w, factor)).mean(axis=(-3, -1))
    return from_channels_first(x, channels_last)


def pyramid(
    img: Float[Array, "..."],
    num_levels: int,
    *,
    channels_last: bool = False,
) -> list[Array]:
    """``[img, pool2(img), pool4(img), ...]``: `num_levels` levels, each the previous one
    average-pooled by 2 (:func:`avg_pool`, odd edges dropped)."""
    if num_levels < 1:
        raise ValueError(f"num_levels must be >= 1, got {num_levels}")
    levels = [img]
    for _ in range(num_levels - 1):
        levels.append(avg_pool(levels[-1], 2, channels_last=channels_last))
    return levels
