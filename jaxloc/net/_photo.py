"""Label-free losses of a stereo window through the BA's poses and depths.

After each bundle adjustment of a training window (:mod:`jaxloc.net._ba_loss`) the
window's poses and its 1/8-resolution inverse depths explain the images: warping a
source frame into a target frame through them must reproduce the target. The losses are
Monodepth2's, computed on the BA's solution so that their gradients reach the network's
targets, confidence and damping through the Cholesky solves:

- **photometric**: per target pixel, the minimum over its temporal source frames of
  ``0.85 (1 − SSIM)/2 + 0.15 |Δ|`` (3×3 SSIM), so a pixel occluded in one source is scored
  on another; **auto-masked**: a pixel counts only where the warp beats the unwarped
  source (static camera, objects moving with the car, textureless sky);
- **stereo**: the same error of the right image warped into the left through the known
  baseline: the only term that fixes metric scale without labels;
- **smoothness**: edge-aware first differences of the mean-normalised inverse depth,
  ``|∂ρ*| e^{−|∂I|}``;
- **confidence**: ``c·e − λ log c`` per edge and pixel (``c`` the network's confidence,
  ``e`` the edge's photometric error): its minimiser is ``c = min(1, λ/e)``, so the weight
  falls where the images disagree and cannot collapse to 0 (``−log c`` grows without
  bound).

Nothing here needs poses, depths or flow labels: a window of raw stereo video and a
starting guess for the poses are enough. In training the weather is applied to the
network's input only; these losses compare the frames without it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, Bool, Float, Int

from jaxloc.geometry import Pinhole, pixel_grid, reproject
from jaxloc.image import bilinear_sample, resize, separable_filter
from jaxloc.net._edges import edge_transforms

__all__ = ["ssim_distance", "photometric_error", "edge_aware_smoothness", "photo_losses", "PHOTO_CONF_LAMBDA"]

# Monodepth2's mix of SSIM and L1 (its `ssim` weight 0.85).
_ALPHA = 0.85
# SSIM's stabilisers for intensities in [0, 1]: (0.01 L)^2 and (0.03 L)^2 with L = 1.
_C1, _C2 = 0.01**2, 0.03**2
# The confidence term's scale λ: the photometric error of a correctly matched pixel of a
# real 96x320 frame (sensor noise, small misalignments) is 0.02-0.06; λ = 0.05 keeps the
# weight of such pixels near 1 and divides that of a pixel 10x worse by 10.
PHOTO_CONF_LAMBDA = 0.05
# Error assigned to a warp that leaves the image: larger than any real error (≤ 1), so the
# per-pixel minimum takes another source, and excluded from the means.
_OUT = 10.0


def _box3(x: Float[Array, "... H W"]) -> Float[Array, "... H W"]:
    """3×3 mean with reflected borders (``cv2.BORDER_REFLECT_101``)."""
    taps = jnp.full((3,), 1.0 / 3.0, x.dtype)
    return separable_filter(x, taps, taps)


def ssim_distance(x: Float[Array, "*b H W"], y: Float[Array, "*b H W"]) -> Float[Array, "*b H W"]:
    """``(1 − SSIM) / 2`` per pixel, SSIM over 3×3 windows (uniform weights, population
    statistics, reflected borders), clipped to [0, 1]."""
    mx, my = _box3(x), _box3(y)
    sxx = _box3(x * x) - mx * mx
    syy = _box3(y * y) - my * my
    sxy = _box3(x * y) - mx * my
    ssim = ((2 * mx * my + _C1) * (2 * sxy + _C2)) / ((mx * mx + my * my + _C1) * (sxx + syy + _C2))
    return jnp.clip((1.0 - ssim) / 2.0, 0.0, 1.0)


def photometric_error(x: Float[Array, "*b H W"], y: Float[Array, "*b H W"]) -> Float[Array, "*b H W"]:
    """Monodepth2's per-pixel error ``0.85 (1 − SSIM)/2 + 0.15 |x − y|``."""
    return _ALPHA * ssim_distance(x, y) + (1.0 - _ALPHA) * jnp.abs(x - y)


def edge_aware_smoothness(invdepth: Float[Array, "*b H W"], image: Float[Array, "*b H W"]) -> Float[Array, ""]:
    """Mean of ``|∂x ρ*| e^{−|∂x I|} + |∂y ρ*| e^{−|∂y I|}`` with ``ρ* = ρ / mean(ρ)`` per
    image (the normalisation keeps the term from shrinking the depth scale)."""
    r = invdepth / (jnp.mean(invdepth, axis=(-2, -1), keepdims=True) + 1e-7)
    dx = jnp.abs(r[..., :, 1:] - r[..., :, :-1]) * jnp.exp(-jnp.abs(image[..., :, 1:] - image[..., :, :-1]))
    dy = jnp.abs(r[..., 1:, :] - r[..., :-1, :]) * jnp.exp(-jnp.abs(image[..., 1:, :] - image[..., :-1, :]))
    return dx.mean() + dy.mean()


def _warp_errors(left, right, cam: Pinhole, baseline, T: jaxlie.SE3, rho, ii, jj, st):
    """Per edge: photometric error of the source view warped into frame ``ii`` (``(E, H, W)``,
    `_OUT` where the warp leaves the image) and of the unwarped source (auto-mask)."""
    F, H, W = left.shape
    rho_full = resize(rho, H, W, method="bilinear")
    T_ji = edge_transforms(T, baseline, ii, jj, st)
    grid = pixel_grid(H, W, left.dtype)
    uv, front = jax.vmap(lambda Tk, d: reproject(cam, cam, Tk, grid, d))(T_ji, rho_full[ii])
    source = jnp.where(st[:, None, None], right[ii], left[jj])
    warped, inside = bilinear_sample(source, uv)
    target = left[ii]
    ok = inside & front
    err = jnp.where(ok, photometric_error(target, warped), _OUT)
    ident = photometric_error(target, source)
    return err, ident, ok, rho_full


def photo_losses(
    left: Float[Array, "F H W"],
    right: Float[Array, "F H W"],
    cam: Pinhole,
    baseline: Float[Array, ""],
    T: jaxlie.SE3,
    invdepth8: Float[Array, "F h w"],
    confidence8: Float[Array, "E h w"],
    ii: Int[Array, " E"],
    jj: Int[Array, " E"],
    st: Bool[Array, " E"],
) -> dict[str, Float[Array, ""]]:
    """The four label-free losses of one window (see the module docstring).

    `cam`: full-resolution intrinsics of `left`/`right`; `T` ``(F,)`` T_world_cam and
    `invdepth8` the BA's solution (1/m, upsampled bilinearly to full resolution);
    `confidence8` the network's per-edge confidence in (0, 1]; edges ``(ii, jj, st)`` as
    :func:`jaxloc.net._ba_loss.window_graph` (stereo edges: ``jj == ii``, source the right
    image). Returns ``photo``, ``stereo``, ``smooth``, ``conf`` and ``automask`` (the
    share of target pixels the auto-mask keeps).
    """
    F, H, W = left.shape
    err, ident, ok, rho_full = _warp_errors(left, right, cam, baseline, T, invdepth8, ii, jj, st)
    temporal = ~st
    of_frame = (ii[:, None] == jnp.arange(F)[None]) & temporal[:, None]  # (E, F)
    sel = of_frame[:, :, None, None]
    best = jnp.min(jnp.where(sel, err[:, None], _OUT), axis=0)  # (F, H, W)
    best_ident = jnp.min(jnp.where(sel, ident[:, None], _OUT), axis=0)
    keep = (best < best_ident) & (best < _OUT)
    photo = (best * keep).sum() / jnp.maximum(keep.sum(), 1.0)
    st_ok = ok & st[:, None, None]
    stereo = (err * st_ok).sum() / jnp.maximum(st_ok.sum(), 1.0)
    smooth = edge_aware_smoothness(rho_full, left)
    c = jnp.clip(resize(confidence8, H, W, method="bilinear"), 1e-4, 1.0)
    e = jax.lax.stop_gradient(jnp.where(ok, err, 0.0))  # the term teaches the weight, not the warp
    conf = ((c * e - PHOTO_CONF_LAMBDA * jnp.log(c)) * ok).sum() / jnp.maximum(ok.sum(), 1.0)
    return {"photo": photo, "stereo": stereo, "smooth": smooth, "conf": conf, "automask": keep.mean()}
