"""One entry point for weather corruption of a rendered or real stereo pair.

Order follows the light path: fog (atmosphere) → defocus → rain streaks (drops
falling close to the camera) → drops on the lens → exposure (night) → glare from
light sources → lens flare → sensor noise → clip to [0, 1]. Every stage whose
intensity is zero is skipped with ``lax.cond`` (exact identity, and no cost), so the
``clear`` preset returns the input unchanged.

Randomness: lens drops and light sources depend on the key (and camera) only and are
animated by ``t_s``; streaks and noise are fresh per (key, frame_index, camera).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, Int, PRNGKeyArray, Real

from jaxloc.image._effects import add_fog, add_glare, add_lens_flare, add_rain_streaks, apply_night_exposure, defocus
from jaxloc.image._noise import add_sensor_noise
from jaxloc.image._raindrops import raindrop_layout, render_raindrops
from jaxloc.image._weather_config import WeatherConfig

__all__ = ["corrupt_image", "corrupt_stereo"]

# Stream ids folded into the user's key (arbitrary, distinct).
_DROPS, _GLARE, _FRAME, _STREAKS, _NOISE = 11, 12, 13, 1, 2


def _when(pred, fn, img):
    return jax.lax.cond(pred, fn, lambda x: x, img)


def corrupt_image(
    cfg: WeatherConfig,
    key: PRNGKeyArray,
    frame_index: Int[ArrayLike, ""],
    t_s: Real[ArrayLike, ""],
    img: Float[Array, "H W"],
    sun_facing: Real[ArrayLike, ""] = 0.0,
    depth: Float[Array, "H W"] | None = None,
    camera_id: Int[ArrayLike, ""] = 0,
) -> Float[Array, "H W"]:
    """Weather-corrupt one camera's grayscale [0, 1] image (see :func:`corrupt_stereo`)."""
    img = jnp.asarray(img)
    H, W = img.shape
    key_drops = jax.random.fold_in(jax.random.fold_in(key, _DROPS), camera_id)
    key_glare = jax.random.fold_in(key, _GLARE)
    key_frame = jax.random.fold_in(jax.random.fold_in(key, _FRAME), frame_index)
    key_streaks = jax.random.fold_in(jax.random.fold_in(key_frame, _STREAKS), camera_id)
    key_noise = jax.random.fold_in(jax.random.fold_in(key_frame, _NOISE), camera_id)

    if depth is None:
        img = _when(cfg.fog_density > 0, lambda x: add_fog(cfg, x), img)
    else:
        img = _when(cfg.fog_density > 0, lambda x: add_fog(cfg, x, depth), img)
    img = _when(cfg.defocus_sigma > 0, lambda x: defocus(cfg, x), img)
    img = _when(
        (cfg.streak_density > 0) & (cfg.streak_brightness > 0), lambda x: add_rain_streaks(cfg, key_streaks, x), img
    )
    img = _when(
        (cfg.drop_density > 0) & (cfg.drop_opacity > 0),
        lambda x: render_raindrops(cfg, raindrop_layout(cfg, key_drops, t_s, H, W), x),
        img,
    )
    img = _when((cfg.night_gain != 1) | (cfg.night_gamma != 1), lambda x: apply_night_exposure(cfg, x), img)
    img = _when(
        (cfg.glare_density > 0) & (cfg.glare_intensity > 0), lambda x: add_glare(cfg, key_glare, t_s, camera_id, x), img
    )
    img = _when(
        (cfg.flare_intensity > 0) & (jnp.asarray(sun_facing) > cfg.flare_threshold),
        lambda x: add_lens_flare(cfg, x, sun_facing),
        img,
    )
    img = _when(
        (cfg.noise_shot > 0) | (cfg.noise_read > 0),
        lambda x: add_sensor_noise(key_noise, x, cfg.noise_shot, cfg.noise_read),
        img,
    )
    return jnp.clip(img, 0.0, 1.0)


def corrupt_stereo(
    cfg: WeatherConfig,
    key: PRNGKeyArray,
    frame_index: Int[ArrayLike, ""],
    t_s: Real[ArrayLike, ""],
    left: Float[Array, "H W"],
    right: Float[Array, "H W"],
    sun_facing: Real[ArrayLike, ""] = 0.0,
    depth: Float[Array, "H W"] | Float[Array, "2 H W"] | None = None,
) -> tuple[Float[Array, "H W"], Float[Array, "H W"]]:
    """Rain / fog / flare / night / noise corruption of a rectified stereo pair.

    Pure and jittable (``jax.jit(corrupt_stereo)``; `cfg` is a pytree of floats).

    **Arguments:**

    - `cfg`: intensities (:class:`WeatherConfig`, e.g. ``WEATHER_PRESETS["heavy_rain"]``).
    - `key`: the sequence's weather key. Lens drops and light sources depend on it
      alone (per camera), so they persist and drift across frames.
    - `frame_index`: integer frame number; streaks and noise are fresh per frame.
    - `t_s`: frame time, seconds (animates the drops and lights).
    - `left`, `right`: grayscale images in [0, 1], ``(H, W)``.
    - `sun_facing`: in [0, 1], how directly the camera faces the sun (drives flare).
    - `depth`: metric z-depth (m, ``inf`` = sky) for depth-dependent fog: ``(H, W)``
      used for both cameras (an approximation at depth edges), or ``(2, H, W)`` for
      (left, right). None: uniform fog at `fog_ref_depth_m`.

    **Returns:** ``(left, right)`` corrupted, float, in [0, 1]; deterministic in
    (`key`, `frame_index`, `t_s`). The two cameras get different drops, streaks and
    noise, but the same (disparity-shifted) glare and the same sun flare.
    """
    images = jnp.stack([jnp.asarray(left), jnp.asarray(right)])
    cams = jnp.arange(2)

    # One vmapped graph for both cameras: half the kernel launches of two calls. The
    # lax.cond predicates depend on cfg only (unbatched), so skipping survives vmap.
    if depth is None:
        out = jax.vmap(lambda img, cam: corrupt_image(cfg, key, frame_index, t_s, img, sun_facing, None, cam))(images, cams)
    else:
        depths = depth if depth.ndim == 3 else jnp.stack([depth, depth])
        out = jax.vmap(lambda img, d, cam: corrupt_image(cfg, key, frame_index, t_s, img, sun_facing, d, cam))(
            images, depths, cams
        )
    return out[0], out[1]
