"""Bridge from rendered frames to the weather models of :mod:`jaxloc.image`."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from jaxloc.errors import JaxlocError
from jaxloc.image import WEATHER_PRESETS, WeatherConfig, corrupt_stereo

__all__ = ["preset_names", "preset_config", "apply_weather", "sun_facing"]


def preset_names() -> tuple[str, ...]:
    """Weather presets a sequence can be rendered with."""
    return tuple(WEATHER_PRESETS)


def preset_config(name: str, where: str = "--preset") -> WeatherConfig:
    if name not in WEATHER_PRESETS:
        raise JaxlocError(where, f"unknown weather preset {name!r}; known: {sorted(WEATHER_PRESETS)}")
    return WEATHER_PRESETS[name]


@jax.jit
def _corrupt_frames(cfg, key, frame_index, t_s, left, right, facing, depth):
    depth = jnp.where(depth > 0, depth, jnp.inf)  # sky: infinitely far for the fog model
    return jax.vmap(lambda i, t, l, r, f, d: corrupt_stereo(cfg, key, i, t, l, r, f, d))(frame_index, t_s, left, right, facing, depth)


def apply_weather(
    cfg: WeatherConfig,
    seed: int,
    frame_index: np.ndarray,
    t_s: np.ndarray,
    left: Float[Array, "F H W"],
    right: Float[Array, "F H W"],
    facing: np.ndarray,
    depth: Float[Array, "F H W"],
) -> tuple[Float[Array, "F H W"], Float[Array, "F H W"]]:
    """Corrupt F stereo frames; deterministic in (``seed``, frame index). Depth 0 = sky."""
    key = jax.random.key(int(seed) % (2**31))
    return _corrupt_frames(
        cfg, key, jnp.asarray(frame_index, jnp.int32), jnp.asarray(t_s, jnp.float32), left, right,
        jnp.asarray(facing, jnp.float32), depth,
    )


def sun_facing(yaw: np.ndarray, sun_azimuth: float, sun_elevation: float) -> np.ndarray:
    """How directly a level camera with map yaw ``yaw`` (rad) faces a low sun, in [0, 1]."""
    low = np.clip((0.7 - sun_elevation) / 0.5, 0.0, 1.0)
    return (np.clip(np.cos(yaw - sun_azimuth), 0.0, 1.0) ** 3 * low).astype(np.float32)
