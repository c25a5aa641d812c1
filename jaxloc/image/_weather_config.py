"""Weather corruption parameters and named presets.

Lengths are fractions of the image height (so a preset looks the same at 192×640 and
at 370×1226); intensities are on the [0, 1] image scale. The config is a JAX pytree
whose float fields are leaves (so it can be traced, vmapped and differentiated through
:func:`jaxloc.image.corrupt_stereo`) and whose ``max_*`` ints are static shape settings.
"""

from __future__ import annotations

import dataclasses
import math

import jax

from jaxloc.errors import JaxlocError

__all__ = ["WeatherConfig", "WEATHER_PRESETS", "weather_preset", "DROP_RADIUS_CAP", "DEFOCUS_SIGMA_CAP", "GLARE_RADIUS_CAP"]

# Static caps (fractions of image height) that fix sprite / kernel sizes.
DROP_RADIUS_CAP = 0.08
DEFOCUS_SIGMA_CAP = 0.01
GLARE_RADIUS_CAP = 0.12

_NONNEG = (
    "drop_radius", "drop_refraction", "drop_drift", "streak_length", "streak_brightness",
    "fog_density", "fog_ref_depth_m", "defocus_sigma", "flare_intensity", "night_gain",
    "glare_intensity", "glare_radius", "noise_shot", "noise_read",
)  # fmt: skip
_UNIT = (
    "drop_density", "drop_radius_spread", "drop_opacity", "streak_density", "fog_airlight",
    "flare_threshold", "flare_u", "flare_v", "glare_density",
)  # fmt: skip


@dataclasses.dataclass(frozen=True)
class WeatherConfig:
    """Intensity knobs of the rain / fog / flare / night / noise models (all floats).

    **Lens raindrops** (refracting, blurred, drifting; different per camera):

    - `drop_density`: fraction of `max_drops` on the lens, [0, 1].
    - `drop_radius`: mean drop radius, fraction of image height (capped at 0.08).
    - `drop_radius_spread`: radii are uniform in ``r (1 ± spread)``.
    - `drop_opacity`: peak coverage of a drop, [0, 1].
    - `drop_refraction`: radius of the scene patch seen through a drop over the drop's
      radius; the view is flipped (a water lens inverts), > 1 is a wider view.
    - `drop_drift`: downward slide speed, image heights per second.
    - `drop_lifetime_s`: mean time a drop stays (fades in, slides, fades out, reappears
      elsewhere), seconds.

    **Rain streaks** (per frame, motion-blurred bright thin lines):
    `streak_density` (fraction of `max_streaks`), `streak_length` (fraction of height),
    `streak_brightness` (added intensity, screen blend), `streak_angle_deg` (wind tilt
    from vertical, degrees).

    **Fog**: ``I' = I T + A (1 - T)``, ``T = exp(-fog_density · depth)``:
    `fog_density` (1/m), `fog_airlight` ``A`` (intensity), `fog_ref_depth_m` (depth used
    when no depth map is given, m).

    **Defocus**: `defocus_sigma`, Gaussian σ as a fraction of height (capped at 0.01).

    **Lens flare / over-exposure** when driving toward the sun: strength
    ``flare_intensity · smoothstep(flare_threshold, 1, sun_facing)``; the sun is at
    (`flare_u` W, `flare_v` H).

    **Night**: exposure ``I' = night_gain · I^night_gamma``; headlight / street-light
    glare blobs: `glare_density` (fraction of `max_glares`), `glare_intensity`,
    `glare_radius` (halo radius, fraction of height, capped at 0.12).

    **Sensor noise**: ``I' = I + sqrt(noise_shot · I + noise_read²) · n``, ``n ~ N(0, 1)``
    (shot noise variance per unit intensity; read noise std).

    **Static**: `max_drops`, `max_streaks`, `max_glares` fix the array shapes.

    To trace or batch a field (gradients, sweeps), replace it as a pytree leaf, e.g.
    ``eqx.tree_at(lambda c: c.fog_density, cfg, beta)``; the constructor (and
    ``dataclasses.replace``) validates concrete floats.
    """

    drop_density: float = 0.0
    drop_radius: float = 0.035
    drop_radius_spread: float = 0.5
    drop_opacity: float = 0.9
    drop_refraction: float = 2.0
    drop_drift: float = 0.01
    drop_lifetime_s: float = 12.0
    streak_density: float = 0.0
    streak_length: float = 0.1
    streak_brightness: float = 0.25
    streak_angle_deg: float = 8.0
    fog_density: float = 0.0
    fog_airlight: float = 0.75
    fog_ref_depth_m: float = 30.0
    defocus_sigma: float = 0.0
    flare_intensity: float = 0.0
    flare_threshold: float = 0.8
    flare_u: float = 0.62
    flare_v: float = 0.18
    night_gain: float = 1.0
    night_gamma: float = 1.0
    glare_density: float = 0.0
    glare_intensity: float = 0.8
    glare_radius: float = 0.05
    noise_shot: float = 0.0
    noise_read: float = 0.0
    max_drops: int = 48
    max_streaks: int = 160
    max_glares: int = 8

    def __post_init__(self):
        # Only concrete values are checked: inside jit the fields are tracers.
        for name in _NONNEG + _UNIT + ("drop_lifetime_s", "streak_angle_deg", "night_gamma"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)):
                continue
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v}")
            if name in _NONNEG and v < 0:
                raise ValueError(f"{name} must be >= 0, got {v}")
            if name in _UNIT and not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v}")
            if name in ("drop_lifetime_s", "night_gamma") and v <= 0:
                raise ValueError(f"{name} must be > 0, got {v}")
        for name in ("max_drops", "max_streaks", "max_glares"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")


_META = ("max_drops", "max_streaks", "max_glares")
_DATA = tuple(f.name for f in dataclasses.fields(WeatherConfig) if f.name not in _META)


def _flatten(cfg: WeatherConfig):
    children = [(jax.tree_util.GetAttrKey(n), getattr(cfg, n)) for n in _DATA]
    return children, tuple(getattr(cfg, n) for n in _META)


def _unflatten(meta, children) -> WeatherConfig:
    # Bypass __init__ / __post_init__: JAX rebuilds pytrees with tracers and with
    # placeholder leaves (vmap axis specs, None), which are not configs to validate.
    cfg = object.__new__(WeatherConfig)
    for n, v in zip(_DATA, children):
        object.__setattr__(cfg, n, v)
    for n, v in zip(_META, meta):
        object.__setattr__(cfg, n, v)
    return cfg


jax.tree_util.register_pytree_with_keys(WeatherConfig, _flatten, _unflatten)


WEATHER_PRESETS: dict[str, WeatherConfig] = {
    # Exactly the identity: clean rendered images.
    "clear": WeatherConfig(),
    # A real camera on a clear day: sensor noise only.
    "clear_noisy": WeatherConfig(noise_shot=0.0004, noise_read=0.004),
    # Clear day driving into a low sun: flare bursts.
    "sun_glare": WeatherConfig(flare_intensity=0.9, flare_threshold=0.7, noise_shot=0.0004, noise_read=0.004),
    "fog": WeatherConfig(fog_density=0.03, fog_airlight=0.8, defocus_sigma=0.003, noise_shot=0.0004, noise_read=0.005),
    "light_rain": WeatherConfig(
        drop_density=0.3, drop_radius=0.035, streak_density=0.3, streak_brightness=0.18,
        fog_density=0.004, fog_airlight=0.7, flare_intensity=0.4,
        noise_shot=0.0005, noise_read=0.005,
    ),  # fmt: skip
    "heavy_rain": WeatherConfig(
        drop_density=0.85, drop_radius=0.045, drop_opacity=0.95, streak_density=0.9,
        streak_brightness=0.3, streak_length=0.14, streak_angle_deg=12.0,
        fog_density=0.015, fog_airlight=0.7, defocus_sigma=0.005, flare_intensity=0.25,
        noise_shot=0.0008, noise_read=0.008,
    ),  # fmt: skip
    "night": WeatherConfig(
        night_gain=0.4, night_gamma=1.4, glare_density=0.5, glare_intensity=0.9,
        noise_shot=0.002, noise_read=0.015,
    ),  # fmt: skip
    "night_rain": WeatherConfig(
        drop_density=0.6, drop_radius=0.04, streak_density=0.5, streak_brightness=0.2,
        fog_density=0.008, fog_airlight=0.35, defocus_sigma=0.003,
        night_gain=0.35, night_gamma=1.4, glare_density=0.75, glare_intensity=0.95, glare_radius=0.09,
        noise_shot=0.002, noise_read=0.02,
    ),  # fmt: skip
}


def weather_preset(name: str) -> WeatherConfig:
    """The preset `name` of :data:`WEATHER_PRESETS`; an unknown name is a user error."""
    try:
        return WEATHER_PRESETS[name]
    except KeyError:
        raise JaxlocError("<weather preset>", f"unknown weather preset {name!r}; known: {sorted(WEATHER_PRESETS)}") from None
