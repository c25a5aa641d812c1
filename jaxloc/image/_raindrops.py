"""Raindrops on the lens: refracting, blurred, slowly sliding blobs.

A drop on the lens (or windscreen) is out of focus and acts as a small ball lens: it
shows a blurred, flipped and wider view of the scene around it, with a dark rim
(light refracted out of the aperture) and a specular highlight (Roser & Geiger,
"Realistic modeling of water droplets for monocular adherent raindrop recognition",
2009; You et al., "Adherent raindrop modeling, detection and removal in video",
TPAMI 2016).

Drop parameters are a function of (key, drop slot, life cycle) only, animated in time:
each slot cycles through lives of a few seconds (fade in, slide down, fade out,
reappear elsewhere), so consecutive frames see the same drops moved by a fraction of
a pixel, and the layout is deterministic for a given key and time.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray, Real, ArrayLike

from jaxloc.image._filter import gaussian_blur
from jaxloc.image._resize import avg_pool, resize
from jaxloc.image._sample import bilinear_sample
from jaxloc.image._sprites import patch_offsets, splat
from jaxloc.image._weather_config import DROP_RADIUS_CAP, WeatherConfig

__all__ = ["Raindrops", "raindrop_layout", "render_raindrops", "drop_patch_radius"]

_MAX_ASPECT = 1.2  # drops are slightly taller than wide (gravity)
_SCENE_POOL = 4  # the scene seen through a drop is sampled from a 1/4-size, blurred copy


def drop_patch_radius(height: int) -> int:
    """Half-size in pixels of the square sprite one drop is rendered into (static)."""
    return max(2, math.ceil(DROP_RADIUS_CAP * height))


def _smoothstep(e0, e1, x):
    t = jnp.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


class Raindrops(eqx.Module):
    """Drop layout of one camera at one time.

    - `center_uv`: ``(N, 2)`` drop centres, pixels ``(u, v)``.
    - `radius`: ``(N,)`` horizontal semi-axis, pixels.
    - `aspect`: ``(N,)`` vertical / horizontal semi-axis.
    - `alpha`: ``(N,)`` peak coverage in [0, 1] (0: slot empty or drop faded out).
    """

    center_uv: Float[Array, "N 2"]
    radius: Float[Array, " N"]
    aspect: Float[Array, " N"]
    alpha: Float[Array, " N"]


def raindrop_layout(cfg: WeatherConfig, key: PRNGKeyArray, t_s: Real[ArrayLike, ""], height: int, width: int) -> Raindrops:
    """Where the drops of one camera are at time `t_s` (seconds).

    `key` identifies the camera's lens (fold a camera id in for a stereo pair); the
    result is a smooth function of `t_s` except when an invisible drop respawns.
    Slot ``k`` is occupied when ``k < drop_density · max_drops`` (the last one fading
    in continuously with the density).
    """
    n = cfg.max_drops
    slots = jnp.arange(n)
    keys = jax.vmap(jax.random.fold_in, (None, 0))(key, slots)
    u1 = jax.vmap(lambda k: jax.random.uniform(k, (2,)))(keys)
    life_s = cfg.drop_lifetime_s * (0.5 + u1[:, 0])
    s = jnp.asarray(t_s, jnp.float32) / life_s + u1[:, 1]
    cycle = jnp.floor(s)
    age = s - cycle  # in [0, 1) of this life
    keys_c = jax.vmap(jax.random.fold_in)(keys, cycle.astype(jnp.int32))
    u2 = jax.vmap(lambda k: jax.random.uniform(k, (5,)))(keys_c)
    r_max = (drop_patch_radius(height) - 1) / _MAX_ASPECT
    radius = jnp.clip(cfg.drop_radius * height * (1 + cfg.drop_radius_spread * (2 * u2[:, 2] - 1)), 1.0, r_max)
    aspect = 1.0 + (_MAX_ASPECT - 1.0) * u2[:, 3]
    speed = 0.3 + 1.4 * u2[:, 4]  # drops slide at different speeds
    u = u2[:, 0] * width
    v = (1.1 * u2[:, 1] - 0.1) * height + cfg.drop_drift * height * speed * age * life_s
    envelope = _smoothstep(0.0, 0.08, age) * (1 - _smoothstep(0.85, 1.0, age))
    occupied = jnp.clip(cfg.drop_density * n - slots, 0.0, 1.0)
    alpha = cfg.drop_opacity * envelope * occupied
    return Raindrops(jnp.stack([u, v], -1), radius, aspect, alpha)


def render_raindrops(cfg: WeatherConfig, drops: Raindrops, img: Float[Array, "H W"]) -> Float[Array, "H W"]:
    """Composite `drops` over `img` (grayscale, [0, 1]).

    Each drop covers an ellipse with a soft (defocused) edge; inside, pixel ``p`` shows
    the blurred scene at ``c - refraction · (p - c) · (1 + ρ²/4)`` (flipped, wider,
    compressed towards the rim), darkened at the rim, plus a small highlight.
    Drops are out of focus, so they are rendered on a half-resolution grid and
    upsampled bilinearly (4× fewer sprite pixels).
    """
    H, W = img.shape
    h, w = max(1, H // 2), max(1, W // 2)
    R = (drop_patch_radius(H) + 1) // 2
    du, dv = patch_offsets(R)
    c = drops.center_uv
    c_half = (c + 0.5) / 2 - 0.5  # pixel-centre convention at half size
    ci = jnp.round(c_half).astype(jnp.int32)
    pu_h = ci[:, 0, None, None] + du  # (N, S, S) half-res pixels of each sprite
    pv_h = ci[:, 1, None, None] + dv
    pu = (pu_h + 0.5) * 2 - 0.5  # their centres in full-res pixels
    pv = (pv_h + 0.5) * 2 - 0.5
    ex = pu - c[:, 0, None, None]
    ey = pv - c[:, 1, None, None]
    r = drops.radius[:, None, None]
    x = ex / r
    y = ey / (r * drops.aspect[:, None, None])
    rho = jnp.sqrt(x * x + y * y)
    cover = drops.alpha[:, None, None] * (1 - _smoothstep(0.7, 1.0, rho))

    k = _SCENE_POOL
    scene = gaussian_blur(avg_pool(img, k), 1.0, radius=2)
    bend = cfg.drop_refraction * (1 + 0.25 * rho * rho)
    qu = c[:, 0, None, None] - bend * ex
    qv = c[:, 1, None, None] - bend * ey
    q = jnp.stack([(qu + 0.5) / k - 0.5, (qv + 0.5) / k - 0.5], -1)
    seen, _ = bilinear_sample(scene, q, padding="border")
    rim = 1 - 0.4 * _smoothstep(0.6, 1.0, rho)
    highlight = 0.35 * jnp.exp(-((x + 0.3) ** 2 + (y + 0.4) ** 2) / (2 * 0.12**2))
    color = jnp.clip(seen * rim + highlight, 0.0, 1.0)

    acc = splat(pu_h, pv_h, jnp.stack([cover, cover * color], -1), h, w)
    acc = resize(jnp.moveaxis(acc, -1, 0), H, W)
    coverage = jnp.clip(acc[0], 0.0, 1.0)
    mean_color = acc[1] / jnp.maximum(acc[0], 1e-6)
    return img * (1 - coverage) + mean_color * coverage
