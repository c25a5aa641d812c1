"""Haar-wavelet blur index of Tong, Li, Zhang & Zhang (ICME 2004).

"Blur detection for digital images using wavelet transform": a 3-level Haar transform,
edge maps ``Emap_i = sqrt(LH_i² + HL_i² + HH_i²)``, local maxima ``Emax_i`` over windows
of 8, 4 and 2 coefficients at levels 1, 2 and 3 (all three cover the same 16×16-pixel
image block, so ``Emax_i`` are aligned maps of size ``H/16 × W/16``), then per block:

- rule 1: edge point if ``max_i Emax_i > threshold``;
- rule 2: Dirac / A-step if ``Emax1 > Emax2 > Emax3``;
- rule 3: Roof / G-step if ``Emax1 < Emax2 < Emax3``;
- rule 4: Roof if ``Emax2 > Emax1`` and ``Emax2 > Emax3``;
- rule 5: a Roof / G-step point (rules 3, 4) with ``Emax1 < threshold`` is blurred.

``Per = N_da / N_edge`` (fraction of sharp structures; the paper calls an image sharp
when ``Per > MinZero``) and ``BlurExtent = N_brg / N_rg`` (fraction of blurred
Roof/G-step edges; 0 = sharp, 1 = blurred). The threshold 35 is on the 0..255
intensity scale with the orthonormal Haar transform (:mod:`jaxloc.image._wavelet`),
the normalisation of the widely used PyWavelets implementations of this index.

The image is cropped at the bottom / right to a multiple of 16 pixels. Ratios whose
denominator is zero (no edge / no Roof-G-step point) are NaN: "undefined", not "sharp".
"""

from __future__ import annotations

from collections.abc import Iterable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from jaxloc.image._wavelet import haar_wavedec2

__all__ = ["BlurIndex", "BLUR_THRESHOLD", "edge_maxima", "blur_index", "blur_index_frames", "mean_blur_extent"]

# Tong et al. 2004, on the 0..255 scale.
BLUR_THRESHOLD = 35.0

_WINDOWS = (8, 4, 2)  # window sizes at levels 1, 2, 3 (16×16 image pixels each)


class BlurIndex(eqx.Module):
    """Per-image result of :func:`blur_index` (fields carry the batch axes).

    - `blur_extent`: ``N_brg / N_rg`` in [0, 1] (NaN without Roof/G-step edges).
    - `per`: ``N_da / N_edge`` in [0, 1] (NaN without edges).
    - `n_edge`, `n_da`, `n_rg`, `n_brg`: the block counts of rules 1–5.
    """

    blur_extent: Float[Array, "*batch"]
    per: Float[Array, "*batch"]
    n_edge: Int[Array, "*batch"]
    n_da: Int[Array, "*batch"]
    n_rg: Int[Array, "*batch"]
    n_brg: Int[Array, "*batch"]


def _crop16(img: Array) -> Array:
    H, W = img.shape[-2:]
    h, w = (H // 16) * 16, (W // 16) * 16
    if h == 0 or w == 0:
        raise ValueError(f"the blur index needs an image of at least 16x16 pixels, got {H}x{W}")
    return img[..., :h, :w]


def edge_maxima(img: Float[Array, "*batch H W"], *, scale: Float[ArrayLike, ""] = 255.0) -> Float[Array, "*batch 3 h w"]:
    """``(Emax1, Emax2, Emax3)`` stacked on axis -3, ``h, w = H // 16, W // 16``.

    `img` is grayscale; it is multiplied by `scale` first (255 for [0, 1] images, so
    the values are on the paper's 0..255 scale).
    """
    x = _crop16(img) * scale
    _, details = haar_wavedec2(x, 3)
    out = []
    for (lh, hl, hh), win in zip(details, _WINDOWS):
        emap = jnp.sqrt(lh**2 + hl**2 + hh**2)
        h, w = emap.shape[-2] // win, emap.shape[-1] // win
        out.append(emap.reshape(emap.shape[:-2] + (h, win, w, win)).max(axis=(-3, -1)))
    return jnp.stack(out, axis=-3)


def blur_index(
    img: Float[Array, "*batch H W"],
    *,
    threshold: Float[ArrayLike, ""] = BLUR_THRESHOLD,
    scale: Float[ArrayLike, ""] = 255.0,
) -> BlurIndex:
    """Blur extent and Per of grayscale images (``(*batch, H, W)``, [0, 1] by default).

    Jittable; `threshold` is on the 0..255 scale (after multiplying by `scale`).
    """
    emax = edge_maxima(img, scale=scale)
    e1, e2, e3 = emax[..., 0, :, :], emax[..., 1, :, :], emax[..., 2, :, :]
    edge = (e1 > threshold) | (e2 > threshold) | (e3 > threshold)
    da = edge & (e1 > e2) & (e2 > e3)
    rg = edge & (((e1 < e2) & (e2 < e3)) | ((e2 > e1) & (e2 > e3)))
    brg = rg & (e1 < threshold)

    def count(m):
        return jnp.sum(m, axis=(-2, -1)).astype(jnp.int32)

    n_edge, n_da, n_rg, n_brg = count(edge), count(da), count(rg), count(brg)

    def ratio(a, b):
        return jnp.where(b > 0, a / jnp.maximum(b, 1), jnp.nan).astype(img.dtype)

    return BlurIndex(ratio(n_brg, n_rg), ratio(n_da, n_edge), n_edge, n_da, n_rg, n_brg)


_blur_index_jit = jax.jit(blur_index)


def blur_index_frames(frames: Iterable[ArrayLike], *, threshold: float = BLUR_THRESHOLD) -> BlurIndex:
    """Blur index of a stream of grayscale [0, 1] frames, stacked on a leading axis
    (NumPy arrays).

    One compilation per image size (shared by every call); frames are scored one at a
    time, so memory stays flat for long sequences.
    """
    thr = np.float32(threshold)
    results = [jax.device_get(_blur_index_jit(jnp.asarray(f, jnp.float32), threshold=thr)) for f in frames]
    if not results:
        raise ValueError("no frames to score")
    return jax.tree_util.tree_map(lambda *xs: np.stack(xs), *results)


def mean_blur_extent(index: BlurIndex | ArrayLike) -> float:
    """Sequence mean of per-frame blur extents (a stacked :class:`BlurIndex` or the
    values), ignoring undefined (NaN) frames; NaN when every frame is undefined."""
    be = np.asarray(index.blur_extent if isinstance(index, BlurIndex) else index, dtype=np.float64)
    ok = np.isfinite(be)
    return float(be[ok].mean()) if ok.any() else float("nan")
