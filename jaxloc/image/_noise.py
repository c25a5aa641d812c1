"""Fast per-pixel noise and the shot + read sensor-noise model.

``jax.random.normal`` of a 192×640 stereo pair costs ~8 ms on a CPU core (threefry +
erfinv), which alone would exceed the weather budget. Sensor noise does not need
cryptographic streams: a counter-based integer hash (Wellons' "lowbias32" mixer) of
the pixel index and a per-frame seed drawn from the JAX key gives independent uniform
bytes, and the sum of four bytes (Irwin–Hall, n = 4) is a close-to-Gaussian variate
(excess kurtosis -0.3) with exact mean 0 and variance 1 after standardisation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

__all__ = ["hash_normal", "add_sensor_noise"]

# Sum of 4 uniform bytes: mean 4 · 127.5, variance 4 · (256² - 1) / 12.
_MEAN4 = 510.0
_STD4 = float((4 * (256**2 - 1) / 12) ** 0.5)


def _mix32(x: Array) -> Array:
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


def hash_normal(key: PRNGKeyArray, shape: tuple[int, ...]) -> Float[Array, "..."]:
    """Approximately standard-normal float32 noise of `shape`, deterministic in `key`."""
    seed = _mix32(jax.random.bits(key, (), jnp.uint32))
    n = 1
    for s in shape:
        n *= int(s)
    idx = jnp.arange(n, dtype=jnp.uint32)
    h = _mix32(idx * jnp.uint32(0x9E3779B9) + seed)
    m = jnp.uint32(0xFF)
    total = (h & m) + ((h >> 8) & m) + ((h >> 16) & m) + (h >> 24)
    return ((total.astype(jnp.float32) - _MEAN4) / _STD4).reshape(shape)


def add_sensor_noise(
    key: PRNGKeyArray,
    img: Float[Array, "*batch H W"],
    shot: Float[ArrayLike, ""],
    read: Float[ArrayLike, ""],
) -> Float[Array, "*batch H W"]:
    """``img + sqrt(shot · img + read²) · n``: Poisson-like shot noise (variance `shot`
    per unit intensity) plus Gaussian read noise (std `read`). Not clipped."""
    n = hash_normal(key, img.shape).astype(img.dtype)
    return img + jnp.sqrt(shot * jnp.maximum(img, 0.0) + jnp.square(read)) * n
