"""Atmospheric, optical and exposure effects on grayscale [0, 1] images.

Each is a pure function of a :class:`WeatherConfig` (traceable floats), random keys
and the image; none loops over the full image per primitive.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray, Real

from jaxloc.geometry import pixel_grid
from jaxloc.image._filter import gaussian_blur
from jaxloc.image._sprites import patch_offsets, splat, splat_bilinear
from jaxloc.image._weather_config import DEFOCUS_SIGMA_CAP, GLARE_RADIUS_CAP, WeatherConfig

__all__ = ["add_fog", "defocus", "add_rain_streaks", "add_lens_flare", "apply_night_exposure", "add_glare"]

_FAR_M = 1.0e4  # depth used for inf (sky): fully fogged, and no 0 · inf = NaN


def _smoothstep(e0, e1, x):
    t = jnp.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _screen(img: Array, light: Array) -> Array:
    """Screen blend: adds light without exceeding 1 (``1 - (1-a)(1-b)``)."""
    return 1 - (1 - img) * (1 - jnp.clip(light, 0.0, 1.0))


def add_fog(cfg: WeatherConfig, img: Float[Array, "H W"], depth: Float[Array, "H W"] | None = None) -> Float[Array, "H W"]:
    """Koschmieder's law ``I T + A (1 - T)``, ``T = exp(-fog_density · depth)``.

    `depth` is metric z-depth (m, ``inf`` for sky); without it every pixel is at
    `fog_ref_depth_m` (a uniform contrast loss).
    """
    d = jnp.asarray(cfg.fog_ref_depth_m, img.dtype) if depth is None else jnp.minimum(depth, _FAR_M)
    T = jnp.exp(-cfg.fog_density * d)  # a scalar without depth: no per-pixel exp
    return img * T + cfg.fog_airlight * (1 - T)


def defocus(cfg: WeatherConfig, img: Float[Array, "H W"]) -> Float[Array, "H W"]:
    """Gaussian defocus, σ = `defocus_sigma` · H pixels (capped; static kernel radius)."""
    H = img.shape[-2]
    radius = max(1, math.ceil(3 * DEFOCUS_SIGMA_CAP * H))
    sigma = jnp.clip(cfg.defocus_sigma, 0.0, DEFOCUS_SIGMA_CAP) * H
    return gaussian_blur(img, sigma, radius=radius)


def streak_samples(height: int) -> int:
    """Points rasterised per streak (static): sub-pixel spacing for the longest streaks."""
    return max(8, math.ceil(0.25 * height))


def add_rain_streaks(cfg: WeatherConfig, key: PRNGKeyArray, img: Float[Array, "H W"]) -> Float[Array, "H W"]:
    """Motion-blurred raindrops falling through the exposure: thin bright lines.

    A new random set per `key` (i.e. per frame and camera). Slot ``k`` of `max_streaks`
    is drawn when ``k < streak_density · max_streaks``; each line is tilted by the wind
    (`streak_angle_deg` ± 4°), has length `streak_length` · H (× 0.5..1.5) and a
    brightness that fades towards both ends (the drop enters and leaves the exposure).
    """
    H, W = img.shape
    m = cfg.max_streaks
    p = streak_samples(H)
    u = jax.random.uniform(key, (m, 5))
    length = cfg.streak_length * H * (0.5 + u[:, 2])
    theta = jnp.deg2rad(cfg.streak_angle_deg + 4.0 * (2 * u[:, 3] - 1))
    u0 = (1.2 * u[:, 0] - 0.1) * W
    v0 = (1.2 * u[:, 1] - 0.2) * H
    occupied = jnp.clip(cfg.streak_density * m - jnp.arange(m), 0.0, 1.0)
    brightness = cfg.streak_brightness * (0.4 + 0.6 * u[:, 4]) * occupied
    s = (jnp.arange(p, dtype=jnp.float32) + 0.5) / p
    pu = u0[:, None] + (s[None, :] * length[:, None]) * jnp.sin(theta)[:, None]
    pv = v0[:, None] + (s[None, :] * length[:, None]) * jnp.cos(theta)[:, None]
    # weight · samples-per-pixel = brightness along the line
    w = brightness[:, None] * (length[:, None] / p) * jnp.sqrt(jnp.sin(jnp.pi * s))[None, :]
    light = splat_bilinear(pu, pv, w, H, W)
    return _screen(img, light)


def _gauss1d(x: Array, centre: Array, sigma: float) -> Array:
    return jnp.exp(-0.5 * ((x - centre) / sigma) ** 2)


def add_lens_flare(cfg: WeatherConfig, img: Float[Array, "H W"], sun_facing: Real[ArrayLike, ""]) -> Float[Array, "H W"]:
    """Over-exposure burst, veiling glow, anamorphic streak and ghosts when the camera
    faces the sun (`sun_facing` in [0, 1]; 1 = sun in view).

    Strength ``f = flare_intensity · smoothstep(flare_threshold, 1, sun_facing)``: the
    image is over-exposed by ``1 + 2 f`` and screened with ``f`` times the flare
    pattern. The sun is at infinity, so it sits at the same pixel (`flare_u` W,
    `flare_v` H) in both rectified cameras. Every component is a separable Gaussian
    (an outer product of two 1-D profiles: a few operations per pixel).
    """
    H, W = img.shape
    f = cfg.flare_intensity * _smoothstep(cfg.flare_threshold, 1.0, jnp.asarray(sun_facing, img.dtype))
    xu = jnp.arange(W, dtype=img.dtype) / H  # in image heights
    xv = jnp.arange(H, dtype=img.dtype) / H
    su = jnp.asarray(cfg.flare_u * W / H, img.dtype)
    sv = jnp.asarray(cfg.flare_v, img.dtype)
    cu, cv = 0.5 * W / H, 0.5
    # (gain, sigma_u, sigma_v, position along the sun -> centre line) in image heights;
    # t = 0 is the sun itself (wide veil, bright core, horizontal streak), t > 1 ghosts
    # mirrored through the optical centre.
    parts = ((1.0, 0.3, 0.3, 0.0), (0.8, 0.05, 0.05, 0.0), (0.4, 0.6, 0.012, 0.0),
             (0.12, 0.04, 0.04, 1.4), (0.08, 0.07, 0.07, 1.8), (0.15, 0.025, 0.025, 2.3))  # fmt: skip
    glow = jnp.zeros_like(img)
    for gain, sig_u, sig_v, t in parts:
        gu = su + t * (cu - su)
        gv = sv + t * (cv - sv)
        glow = glow + gain * _gauss1d(xv, gv, sig_v)[:, None] * _gauss1d(xu, gu, sig_u)[None, :]
    exposed = img * (1 + 2.0 * f)
    return _screen(exposed, f * glow)


def apply_night_exposure(cfg: WeatherConfig, img: Float[Array, "H W"]) -> Float[Array, "H W"]:
    """Low-light exposure ``night_gain · I^night_gamma`` (gamma > 1 crushes the shadows)."""
    # exp(γ log I): XLA's pow is ~5× slower on CPU; 0 stays 0 (exp(-large) = 0).
    return cfg.night_gain * jnp.exp(cfg.night_gamma * jnp.log(jnp.maximum(img, 1e-30)))


def glare_patch_radius(height: int) -> int:
    return max(2, math.ceil(GLARE_RADIUS_CAP * height))


def add_glare(
    cfg: WeatherConfig, key: PRNGKeyArray, t_s: Real[ArrayLike, ""], camera_id: Real[ArrayLike, ""], img: Float[Array, "H W"]
) -> Float[Array, "H W"]:
    """Headlight / street-light glare: bright cores with wide halos near the horizon.

    `key` is shared by both cameras (the same lights); the right camera (`camera_id`
    1) sees each light shifted left by its disparity. Lights move sideways smoothly
    with `t_s` (seconds) and wrap around.
    """
    H, W = img.shape
    n = cfg.max_glares
    u = jax.random.uniform(key, (n, 6))
    velocity = (2 * u[:, 2] - 1) * 0.05 * W  # px / s
    span = 1.3 * W
    gu = jnp.mod(u[:, 0] * span + velocity * jnp.asarray(t_s, jnp.float32), span) - 0.15 * W
    gu = gu - jnp.asarray(camera_id, jnp.float32) * u[:, 3] * 0.01 * W
    gv = (0.38 + 0.2 * u[:, 1]) * H
    R = glare_patch_radius(H)
    halo = jnp.clip(cfg.glare_radius * H * (0.6 + 0.8 * u[:, 4]), 1.0, R - 1.0)
    occupied = jnp.clip(cfg.glare_density * n - jnp.arange(n), 0.0, 1.0)
    b = cfg.glare_intensity * (0.5 + 0.5 * u[:, 5]) * occupied
    du, dv = patch_offsets(R)
    ci_u = jnp.round(gu).astype(jnp.int32)
    ci_v = jnp.round(gv).astype(jnp.int32)
    pu = ci_u[:, None, None] + du
    pv = ci_v[:, None, None] + dv
    dx = pu - gu[:, None, None]
    dy = pv - gv[:, None, None]
    rho2 = (dx * dx + dy * dy) / halo[:, None, None] ** 2
    window = jnp.clip(1 - (dx * dx + dy * dy) / R**2, 0.0, 1.0) ** 2  # no seam at the sprite edge
    # a saturated core, then a wide halo (scattering in the optics and the wet lens)
    profile = (jnp.exp(-rho2 / (2 * 0.1**2)) + 0.5 * jnp.exp(-rho2 / (2 * 0.6**2))) * window
    light = splat(pu, pv, (b[:, None, None] * profile)[..., None], H, W)[..., 0]
    return _screen(img, light)
