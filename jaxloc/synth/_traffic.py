"""Moving vehicles along the ego route: a lead van or bus in the ego lane, oncoming traffic.

Large vehicles that fill the view are a failure case of dense VO (the paper's
Section on limitations); the renderer marks their pixels so training and evaluation can
treat them separately, and :class:`Traffic` keeps their poses so ground-truth flow can
follow them.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxloc.synth._city import Boxes, vehicle_boxes
from jaxloc.synth._config import TrafficConfig
from jaxloc.synth._drive import Drive

__all__ = ["Traffic", "plan_traffic", "MAX_VEHICLES"]

MAX_VEHICLES = 6  # slots per frame (a static size keeps the renderer to one compilation)


@dataclasses.dataclass(frozen=True, eq=False)
class Traffic:
    """Moving vehicles at the given frame times (map frame).

    - `pose`: (F, M, 3) x, y (m), yaw (rad, CCW from east) per frame and slot.
    - `active`: (F, M) bool, the vehicle exists in that frame.
    - `template`: M :class:`Boxes` rows (size, material) of the slots.
    """

    pose: np.ndarray
    active: np.ndarray
    template: Boxes

    def boxes(self) -> list[Boxes]:
        """Per-frame box lists (inactive slots get height -1, i.e. absent)."""
        out = []
        for f in range(self.pose.shape[0]):
            h = np.where(self.active[f], self.template.height, -1.0).astype(np.float32)
            out.append(Boxes(self.pose[f, :, :2].astype(np.float32), self.template.half, self.pose[f, :, 2].astype(np.float32), h, self.template.material))
        return out

    def T_map_obj(self) -> np.ndarray:
        """(F, M, 4, 4) vehicle poses (z up, at the road)."""
        F, M, _ = self.pose.shape
        c, s = np.cos(self.pose[..., 2]), np.sin(self.pose[..., 2])
        T = np.tile(np.eye(4), (F, M, 1, 1))
        T[..., 0, 0], T[..., 0, 1], T[..., 1, 0], T[..., 1, 1] = c, -s, s, c
        T[..., :2, 3] = self.pose[..., :2]
        return T


def plan_traffic(drive: Drive, cfg: TrafficConfig, lane_width: float, drive_side: str, times: np.ndarray, seed: int) -> Traffic:
    """Vehicles around ``drive`` at ``times`` (s); deterministic in ``seed``."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7AF]))
    M = MAX_VEHICLES
    F = len(times)
    pose = np.zeros((F, M, 3))
    active = np.zeros((F, M), bool)
    kinds = np.zeros(M, np.int64)
    if not cfg.moving_objects:
        return Traffic(pose, active, vehicle_boxes(rng, np.zeros((M, 2)), np.zeros(M), kinds, True))
    slot = 0
    if rng.random() < cfg.lead_vehicle_prob:
        kinds[slot] = rng.choice([1, 2])
        ahead_s = rng.uniform(0.8, 3.0)
        gap = (6.0 if kinds[slot] == 2 else 2.8) + rng.uniform(5.0, 12.0)
        s_lead = drive.s_at_time(times + ahead_s) + gap
        xy, yaw = drive.pose_at_s(s_lead)
        pose[:, slot, :2], pose[:, slot, 2] = xy, yaw
        active[:, slot] = s_lead < drive.path_s[-1] - 1.0
        slot += 1
    # oncoming traffic in the opposite lane of the route's centreline
    c_xy, c_s = drive.centreline_dense, drive.centreline_s
    c_yaw = np.unwrap(np.arctan2(np.gradient(c_xy[:, 1]), np.gradient(c_xy[:, 0])))
    side = 1.0 if drive_side == "left" else -1.0
    nrm = np.stack([-np.sin(c_yaw), np.cos(c_yaw)], -1)
    opp = c_xy - nrm * side * 0.5 * lane_width
    scale = c_s[-1] / drive.path_s[-1]
    T = float(times[-1] - times[0]) + 6.0
    length_km = max(drive.s_at_time(np.array([times[-1]]))[0] - drive.s_at_time(np.array([times[0]]))[0], 50.0) / 1000.0
    n_on = min(M - slot, rng.poisson(cfg.oncoming_per_km * length_km + 0.3))
    for _ in range(n_on):
        kinds[slot] = rng.choice([0, 0, 1, 2])
        v = rng.uniform(6.0, 11.0)
        t_meet = times[0] + rng.uniform(-2.0, T)
        c_meet = drive.s_at_time(np.array([t_meet]))[0] * scale
        c = c_meet + v * (t_meet - times)
        ok = (c > 0) & (c < c_s[-1])
        cc = np.clip(c, 0, c_s[-1])
        pose[:, slot, 0] = np.interp(cc, c_s, opp[:, 0])
        pose[:, slot, 1] = np.interp(cc, c_s, opp[:, 1])
        pose[:, slot, 2] = np.interp(cc, c_s, c_yaw) + np.pi
        active[:, slot] = ok
        slot += 1
    template = vehicle_boxes(rng, np.zeros((M, 2)), np.zeros(M), kinds, True)
    return Traffic(pose, active, template)
