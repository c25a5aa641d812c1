"""An analytic test world for the VO: a ground plane and a large cylindrical wall.

Depth is closed-form (ray–plane, ray–cylinder), so the oracle source's correspondences
are exact and the VO must recover the drive up to float32 noise.
"""

from __future__ import annotations

import jax.numpy as jnp
import jaxlie
import numpy as np

from jaxloc import geometry as g

GROUND_Y = 1.5  # the ground is 1.5 m below the camera (world y points down)
WALL_CENTRE = (0.0, 15.0)
WALL_RADIUS = 40.0


def scene_invdepth(T_world_cam: jaxlie.SE3, cam: g.Pinhole, h: int, w: int) -> np.ndarray:
    """Inverse depth (1/m) of every pixel; 0 where the ray hits nothing."""
    uv = np.asarray(g.pixel_grid(h, w), np.float64)
    d_cam = np.stack([(uv[..., 0] - float(cam.cx)) / float(cam.fx), (uv[..., 1] - float(cam.cy)) / float(cam.fy), np.ones((h, w))], -1)
    M = np.asarray(T_world_cam.as_matrix(), np.float64)
    d = d_cam @ M[:3, :3].T  # ray direction scaled so that its camera z is 1: t = depth
    o = M[:3, 3]
    dy = np.where(np.abs(d[..., 1]) > 1e-9, d[..., 1], 1e-9)
    tg = (GROUND_Y - o[1]) / dy
    z = np.where(tg > 0, tg, np.inf)
    ox, oz = o[0] - WALL_CENTRE[0], o[2] - WALL_CENTRE[1]
    A = d[..., 0] ** 2 + d[..., 2] ** 2
    B = 2 * (ox * d[..., 0] + oz * d[..., 2])
    C = ox * ox + oz * oz - WALL_RADIUS**2
    disc = B * B - 4 * A * C
    tc = (-B + np.sqrt(np.maximum(disc, 0))) / (2 * A)
    z = np.minimum(z, np.where(disc > 0, tc, np.inf))
    return np.where(np.isfinite(z), 1.0 / z, 0.0).astype(np.float32)


def _arc_length(t: float, v: float, braking: bool) -> float:
    if not braking:
        return v * t
    # 10 m/s for 1 s, braking at 2 m/s² to 6 m/s (into the turn), then 6 m/s
    if t < 1.0:
        return 10.0 * t
    if t < 3.0:
        u = t - 1.0
        return 10.0 + 10.0 * u - u * u
    return 26.0 + 6.0 * (t - 3.0)


def drive(n: int, fps: float = 16.0, v: float = 8.0, braking: bool = False) -> list[jaxlie.SE3]:
    """15 m straight, a right turn of radius 12 m, then straight (T_world_cam per frame).

    Constant speed `v`, or with `braking` a car that slows from 10 to 6 m/s into the turn.
    """
    out = []
    r = 12.0
    arc = np.pi / 2 * r
    for k in range(n):
        s = _arc_length(k / fps, v, braking)
        if s < 15:
            psi, x, z = 0.0, 0.0, s
        elif s < 15 + arc:
            a = (s - 15) / r
            psi, x, z = a, r - r * np.cos(a), 15 + r * np.sin(a)
        else:
            psi, x, z = np.pi / 2, r + (s - 15 - arc), 15 + r
        out.append(jaxlie.SE3.from_rotation_and_translation(jaxlie.SO3.from_y_radians(psi), jnp.array([x, 0.0, z])))
    return out


def textures(n: int, h: int, w: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Random images (the oracle ignores them; they only have to look like frames)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(0.1, 0.9, (n, h, w)).astype(np.float32), rng.uniform(0.1, 0.9, (n, h, w)).astype(np.float32)


# The oracle method the CLI tests run on this world: thresholds in 1/8 px of the working
# image, one tracking round, the GRP prediction used at every keyframe when it is on.
ORACLE_FRONTEND = {"buffer_size": 5, "cull_threshold": 0.3, "flow_ref_width": 0.0, "track_rounds": 1, "prediction_init": "always"}


def write_oracle_config(tmp, name: str, height: int, width: int, grp: bool = False, threshold: float = 0.6, **extra):
    """`tmp/<name>.yaml`: the oracle source at `height` × `width`, chunks of 20, the GRP
    on or off, heuristics off with a fixed keyframe threshold; `extra` sets top-level
    fields. Tests that write the same config share its compiled step (the persistent
    cache of tests/conftest.py)."""
    import pathlib

    import yaml

    cfg = {
        "name": name,
        "source": "oracle",
        "height": height,
        "width": width,
        "chunk": 20,
        "frontend": dict(ORACLE_FRONTEND),
        "grp": {"enabled": grp},
        "heuristics": {"enabled": False, "fixed_threshold": threshold},
    }
    cfg.update(extra)
    p = pathlib.Path(tmp) / f"{name}.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p
