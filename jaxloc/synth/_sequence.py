"""Render a whole synthetic drive and write it in jaxloc's sequence format.

Output folder (docs/formats.md, "Synthetic sequences"): ``image_0/`` ``image_1/``
(8-bit PNG), ``calib.txt``, ``times.txt``, ``poses.txt`` (T_world_cam0, first =
identity), ``meta.json``, plus ``depth_0/NNNNNN.png`` (16-bit, left z-depth × 256,
0 = sky, as KITTI's depth maps),
``route.geojson`` and ``route.gpx``, ``map.osm`` (the city's roads as an OpenStreetMap
extract, :mod:`jaxloc.synth._osm`) and, on request, ``preview.png``. The route is the
road centreline of the driven route (``route_source="centreline"``) or what
``jaxloc route map.osm`` returns from the start to the goal (``"routed"``, needs
``jaxloc[osm]``). Byte-identical for the same arguments.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib

import cv2
import jax.numpy as jnp
import numpy as np

from jaxloc.config import config_to_dict
from jaxloc.data import SequenceWriter
from jaxloc.errors import JaxlocError
from jaxloc.geometry import Pinhole, StereoRig
from jaxloc.io import atomic_write_bytes
from jaxloc.synth._city import City, build_city
from jaxloc.synth._config import SynthConfig
from jaxloc.synth._drive import Drive, plan_drive
from jaxloc.synth._render import DynamicBoxes, Lighting, Scene, render_stereo
from jaxloc.synth._osm import routed_route, write_city_osm
from jaxloc.synth._route import map_projection, map_to_lonlat, route_centreline, write_route_geojson, write_route_gpx
from jaxloc.synth._traffic import Traffic, plan_traffic
from jaxloc.synth._weather import apply_weather, preset_config, sun_facing

__all__ = ["SynthDrive", "prepare_drive", "render_batches", "rig_from_config", "lighting_for_seed", "write_synth_sequence", "ALT_ROUTE_SEED"]

ALT_ROUTE_SEED = 7919  # the alternate route walks the same city with seed + this
DEPTH_SCALE = 256.0  # depth_0 PNG value = depth (m) * 256


def rig_from_config(cfg: SynthConfig) -> StereoRig:
    c = cfg.camera
    f = c.fx_per_width * c.width
    return StereoRig(Pinhole(f, f, 0.5 * (c.width - 1), c.cy_per_height * (c.height - 1)), c.baseline_m, c.height, c.width)


def lighting_for_seed(seed: int) -> Lighting:
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5E7]))
    return Lighting(sun_azimuth=float(rng.uniform(-np.pi, np.pi)), sun_elevation=float(rng.uniform(0.25, 0.9)))


@dataclasses.dataclass(frozen=True, eq=False)
class SynthDrive:
    """Everything needed to render (and describe) one synthetic sequence."""

    cfg: SynthConfig
    seed: int
    route_variant: str
    city: City
    scene: Scene
    drive: Drive
    traffic: Traffic
    rig: StereoRig
    light: Lighting

    @property
    def T_map_world(self) -> np.ndarray:
        """(4, 4) the SLAM world frame (first left camera) in the map frame."""
        return self.drive.T_map_cam(self.cfg.camera.mount_height_m)[0]

    def T_world_cam(self) -> np.ndarray:
        return self.drive.T_world_cam(self.cfg.camera.mount_height_m)


def prepare_drive(cfg: SynthConfig, n_frames: int, seed: int, route_variant: str = "main") -> SynthDrive:
    """City of ``seed``, the route (``main`` or ``alt``: another walk in the same city), traffic, rig."""
    if route_variant not in ("main", "alt"):
        raise ValueError(f"route_variant must be 'main' or 'alt', got {route_variant!r}")
    city = build_city(cfg.city, seed)
    drive_seed = seed + (ALT_ROUTE_SEED if route_variant == "alt" else 0)
    drive = plan_drive(city, cfg.drive, n_frames, drive_seed)
    traffic = plan_traffic(drive, cfg.traffic, cfg.city.lane_width_m, cfg.drive.drive_side, drive.t, drive_seed)
    return SynthDrive(cfg, seed, route_variant, city, Scene.from_city(city), drive, traffic, rig_from_config(cfg), lighting_for_seed(seed))


def render_batches(sd: SynthDrive, preset: str, batch: int = 8, progress: bool = False):
    """Yield ``(first_frame, left, right, depth, valid, dynamic_id)`` NumPy batches, weather applied.

    Every batch has ``batch`` frames (the last one padded and trimmed) so the renderer
    compiles once.
    """
    wcfg = preset_config(preset)
    n = len(sd.drive.t)
    h = sd.cfg.camera.mount_height_m
    boxes = sd.traffic.boxes()
    facing = sun_facing(sd.drive.yaw, float(sd.light.sun_azimuth), float(sd.light.sun_elevation))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, unit="frame", desc="rendering", leave=False)
    for f0 in range(0, n, batch):
        idx = np.minimum(np.arange(f0, f0 + batch), n - 1)
        dyn = DynamicBoxes.from_numpy([boxes[i] for i in idx], sd.traffic.pose.shape[1])
        out = render_stereo(sd.scene, sd.rig, jnp.asarray(sd.drive.xy[idx]), jnp.asarray(sd.drive.yaw[idx]), h, dyn, sd.light)
        left, right = out.left, out.right
        if preset != "clear":
            left, right = apply_weather(wcfg, sd.seed, idx, sd.drive.t[idx], left, right, facing[idx], out.depth)
        k = min(batch, n - f0)
        yield (f0, np.asarray(left)[:k], np.asarray(right)[:k], np.asarray(out.depth)[:k], np.asarray(out.valid)[:k],
               np.asarray(out.dynamic_id)[:k])
        if bar is not None:
            bar.update(k)
    if bar is not None:
        bar.close()


def sequence_meta(sd: SynthDrive, preset: str) -> dict:
    d = sd.drive
    geo = sd.cfg.geo
    start_ll = map_to_lonlat(d.xy[0], geo)
    yaw0 = float(d.yaw[0])
    return {
        "generator": "jaxloc synth",
        "preset": preset,
        "seed": int(sd.seed),
        "route_variant": sd.route_variant,
        "alternate_route": sd.route_variant == "alt",
        "frames": int(len(d.t)),
        "fps": float(d.fps),
        "origin_latlon": [geo.origin_lat, geo.origin_lon],
        "start_latlon": [round(float(start_ll[1]), 9), round(float(start_ll[0]), 9)],
        # compass bearing of the initial optical axis (degrees clockwise from north)
        "start_heading_deg": round(float((90.0 - np.degrees(yaw0)) % 360.0), 6),
        "map_frame": "x east, y north, z up (m); local transverse Mercator at origin_latlon",
        "map_projection": map_projection(geo),
        "T_map_world": np.round(sd.T_map_world, 9).tolist(),
        "world_frame": "first left camera (x right, y down, z forward); ground plane x-z",
        "depth": {"folder": "depth_0", "scale": DEPTH_SCALE, "unit": "m", "invalid": 0, "kind": "left camera z"},
        "camera": config_to_dict(sd.cfg.camera),
        "city": config_to_dict(sd.cfg.city),
        "drive": config_to_dict(sd.cfg.drive),
        "traffic": config_to_dict(sd.cfg.traffic),
        "route": {
            "turns": int(d.n_turns),
            "stops_s": [round(float(x), 3) for x in d.stop_duration],
            "length_m": round(float(d.s[-1]), 3),
            "nodes": [int(n) for n in d.route_nodes],
        },
        "lighting": {"sun_azimuth_rad": round(float(sd.light.sun_azimuth), 6), "sun_elevation_rad": round(float(sd.light.sun_elevation), 6)},
    }


def write_synth_sequence(
    out: str | os.PathLike,
    cfg: SynthConfig,
    preset: str,
    n_frames: int,
    seed: int,
    route_variant: str = "main",
    preview: bool = False,
    progress: bool = False,
    overwrite: bool = False,
    batch: int = 8,
    route_source: str = "centreline",
) -> pathlib.Path:
    """Render and write a synthetic sequence; returns the folder.

    `route_source`: ``"centreline"`` (the drive's road centreline) or ``"routed"``
    (shortest drivable route on the written ``map.osm``, see the module docstring).
    """
    preset_config(preset)  # unknown preset: one-line error before any work
    if route_source not in ("centreline", "routed"):
        raise JaxlocError("--route-source", f"must be 'centreline' or 'routed', got {route_source!r}")
    sd = prepare_drive(cfg, n_frames, seed, route_variant)
    out = pathlib.Path(out)
    meta = sequence_meta(sd, preset)
    meta["route"]["source"] = route_source
    T_world_cam = sd.T_world_cam()
    (out / "depth_0").mkdir(parents=True, exist_ok=True)
    keep = {}
    with SequenceWriter(out, sd.rig, meta=meta, overwrite=overwrite) as w:
        for f0, left, right, depth, valid, _ in render_batches(sd, preset, batch, progress):
            for k in range(len(left)):
                i = f0 + k
                w.add(left[k], right[k], float(sd.drive.t[i]), T_world_cam[i])
                dpng = np.where(valid[k], np.clip(np.rint(depth[k] * DEPTH_SCALE), 1, 65535), 0).astype(np.uint16)
                ok, buf = cv2.imencode(".png", dpng, [cv2.IMWRITE_PNG_COMPRESSION, 3])
                atomic_write_bytes(out / "depth_0" / f"{i:06d}.png", buf.tobytes())
                if preview and i in _preview_frames(n_frames):
                    keep[i] = (left[k], depth[k])
    write_city_osm(out / "map.osm", sd.city, cfg.geo)
    props = {"source": "jaxloc synth", "seed": int(seed), "route_variant": route_variant}
    if route_source == "routed":
        lonlat, n_via = routed_route(out / "map.osm", sd.drive, cfg.geo, follow_distance_m(cfg))
        props.update(kind="shortest drivable route on map.osm (jaxloc route)", via_points=n_via)
    else:
        lonlat = map_to_lonlat(route_centreline(sd.drive), cfg.geo)
        props.update(kind="road centreline")
    write_route_geojson(out / "route.geojson", lonlat, props)
    write_route_gpx(out / "route.gpx", lonlat)
    if preview:
        from jaxloc.synth._preview import write_preview

        write_preview(out / "preview.png", sd, preset, keep)
    return out


def follow_distance_m(cfg: SynthConfig) -> float:
    """Largest distance (m) of the driven path from a route along its streets: the lane
    centre (half a lane), the lane wander, what a fillet of the turn radius cuts off at
    a 90° corner (r·(1 − 1/√2)), and 0.25 m for the 0.25 m path sampling."""
    return 0.5 * cfg.city.lane_width_m + cfg.drive.lane_wander_m + (1.0 - 2**-0.5) * cfg.drive.turn_radius_m + 0.25


def _preview_frames(n: int) -> list[int]:
    return sorted({0, n // 3, (2 * n) // 3, n - 1})
