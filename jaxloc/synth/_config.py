"""Configuration of the synthetic city, the drive, the camera and the traffic.

Frozen dataclasses mirroring ``configs/synth_*.yaml`` (loaded with
:func:`jaxloc.config.load_config`). Lengths in metres, speeds in m/s, angles in degrees
unless the name says otherwise.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

__all__ = ["CityConfig", "DriveConfig", "CameraConfig", "TrafficConfig", "GeoConfig", "SynthConfig"]


@dataclasses.dataclass(frozen=True)
class CityConfig:
    """The procedural road network and what stands along it."""

    blocks_x: int = 6  # blocks east-west (grid lines = blocks + 1)
    blocks_y: int = 6
    block_min_m: float = 45.0
    block_max_m: float = 115.0
    node_jitter_m: float = 9.0  # moves intersections off the grid: turns other than 90°
    removed_fraction: float = 0.12  # edges dropped (merged blocks), connectivity kept
    curved_fraction: float = 0.2  # edges drawn as curved roads
    curve_bulge: float = 0.16  # sideways bulge of a curved road, fraction of its length
    lane_width_m: float = 3.5
    parking_fraction: float = 0.45  # roads with a parking lane (and parked cars) each side
    parked_car_fill: float = 0.55  # fraction of parking slots taken
    sidewalk_min_m: float = 2.5
    sidewalk_max_m: float = 4.5
    frontage_min_m: float = 7.0
    frontage_max_m: float = 24.0
    building_depth_min_m: float = 8.0
    building_depth_max_m: float = 20.0
    building_gap_max_m: float = 3.0
    height_min_m: float = 5.5
    height_max_m: float = 22.0
    tall_fraction: float = 0.08  # towers of 30-45 m
    lamp_spacing_m: float = 27.0

    def __post_init__(self):
        if self.blocks_x < 2 or self.blocks_y < 2:
            raise ValueError("the city needs at least 2x2 blocks")
        if not 0 < self.block_min_m <= self.block_max_m:
            raise ValueError("need 0 < block_min_m <= block_max_m")
        if self.node_jitter_m > 0.25 * self.block_min_m:
            raise ValueError("node_jitter_m must be at most a quarter of block_min_m")
        for name in ("removed_fraction", "curved_fraction", "parking_fraction", "parked_car_fill", "tall_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1]")
        if self.height_min_m < 3.0 or self.height_max_m < self.height_min_m:
            raise ValueError("need 3 <= height_min_m <= height_max_m")


@dataclasses.dataclass(frozen=True)
class DriveConfig:
    """Route choice and the vehicle's speed profile."""

    fps: float = 16.0  # camera rate (RobotCar Bumblebee: 16 Hz)
    cruise_min_mps: float = 8.0
    cruise_max_mps: float = 14.0
    accel_mps2: float = 1.4
    decel_mps2: float = 2.2
    lateral_accel_mps2: float = 2.2  # slows the car for turns
    max_yaw_rate_dps: float = 30.0  # a car's yaw-rate limit
    turn_radius_m: float = 9.0  # centreline fillet radius at intersections
    straight_prob: float = 0.65  # at an intersection; the rest is split between turns
    min_turns: int = 3
    stops: int = 2  # rests (traffic lights) along the route
    stop_min_s: float = 2.0
    stop_max_s: float = 6.0
    drive_side: Literal["left", "right"] = "left"  # UK: keep left
    lane_wander_m: float = 0.2  # slow lateral wander within the lane

    def __post_init__(self):
        if self.fps <= 0:
            raise ValueError("fps must be positive")
        if not 0 < self.cruise_min_mps <= self.cruise_max_mps:
            raise ValueError("need 0 < cruise_min_mps <= cruise_max_mps")
        if min(self.accel_mps2, self.decel_mps2, self.lateral_accel_mps2, self.max_yaw_rate_dps) <= 0:
            raise ValueError("acceleration and yaw-rate limits must be positive")
        if self.turn_radius_m < 4.0:
            raise ValueError("turn_radius_m must be at least 4 m (lane offset plus a margin)")
        if self.stop_min_s > self.stop_max_s or self.stop_min_s < 0:
            raise ValueError("need 0 <= stop_min_s <= stop_max_s")


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """The rectified stereo rig on the car (level, looking forward)."""

    height: int = 192
    width: int = 640
    fx_per_width: float = 0.75  # fx = fy = fx_per_width * width (≈ 67° horizontal field of view)
    cy_per_height: float = 0.5  # principal point row as a fraction of the height
    baseline_m: float = 0.24  # RobotCar Bumblebee XB3 wide pair: 0.24 m
    mount_height_m: float = 1.5  # optical centre above the road

    def __post_init__(self):
        if self.height < 8 or self.width < 8:
            raise ValueError("image must be at least 8x8 pixels")
        if self.fx_per_width <= 0 or self.baseline_m <= 0:
            raise ValueError("fx_per_width and baseline_m must be positive")
        if not 0.3 <= self.mount_height_m <= 4.0:
            raise ValueError("mount_height_m must be in [0.3, 4] m")


@dataclasses.dataclass(frozen=True)
class TrafficConfig:
    """Moving vehicles (large dynamic objects are a failure case in the paper)."""

    moving_objects: bool = True
    lead_vehicle_prob: float = 0.6  # a van or bus driving ahead in the ego lane
    oncoming_per_km: float = 10.0  # vehicles in the opposite lane of the route


@dataclasses.dataclass(frozen=True)
class GeoConfig:
    """Where the map frame (x east, y north) sits on the Earth."""

    origin_lat: float = 51.7520  # Oxford
    origin_lon: float = -1.2577

    def __post_init__(self):
        if not (-80.0 <= self.origin_lat <= 80.0 and -180.0 <= self.origin_lon <= 180.0):
            raise ValueError("origin_lat must be in [-80, 80] and origin_lon in [-180, 180]")


@dataclasses.dataclass(frozen=True)
class SynthConfig:
    city: CityConfig = CityConfig()
    drive: DriveConfig = DriveConfig()
    camera: CameraConfig = CameraConfig()
    traffic: TrafficConfig = TrafficConfig()
    geo: GeoConfig = GeoConfig()
