"""Drive planner: a route through the road network, a lane-keeping path, a speed profile.

Everything here is on the host (NumPy) and in the map frame (x east, y north, metres;
yaw in rad counter-clockwise from east). The result, :class:`Drive`, holds the vehicle's
pose at every camera frame and converts it to the SLAM world frame (first left camera).

Speed profile: a cruise speed per road (8–14 m/s by default), capped on curves by a
lateral-acceleration and a yaw-rate limit, zero at a few stop lines (rests of a few
seconds), and bounded by acceleration / deceleration limits (forward-backward pass on an
arclength grid). Time along the path is ∫ ds / v; frames are sampled at ``fps``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxloc.synth._city import City
from jaxloc.synth._config import DriveConfig

__all__ = ["Drive", "plan_drive", "fillet_polyline", "resample_polyline", "T_map_cam_from_planar", "R_MAP_CAM0"]

_DS = 0.25  # arclength grid of the dense path (m)


def resample_polyline(pts: np.ndarray, ds: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``ds`` metres along a polyline (and their arclengths)."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    pts = pts[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    s_new = np.arange(0.0, s[-1], ds)
    if s_new.size == 0 or s[-1] - s_new[-1] > 1e-6:
        s_new = np.append(s_new, s[-1])
    return np.stack([np.interp(s_new, s, pts[:, 0]), np.interp(s_new, s, pts[:, 1])], -1), s_new


def _point_at(pts, s_cum, s):
    k = int(np.clip(np.searchsorted(s_cum, s, side="right") - 1, 0, len(pts) - 2))
    seg = pts[k + 1] - pts[k]
    L = max(s_cum[k + 1] - s_cum[k], 1e-12)
    return pts[k] + seg * (s - s_cum[k]) / L, seg / L


def fillet_polyline(pts: np.ndarray, radius: float, step: float = 0.5) -> np.ndarray:
    """Round the corners of a polyline into curves of about ``radius`` metres.

    Corners are taken in order of decreasing turn angle; each claims an arclength window
    ``±radius·tan(θ/2)`` (shrunk to stay clear of windows already claimed and of the
    ends) that it replaces by a cubic Bézier tangent to the polyline at the window ends
    (the circle-arc control length ``4/3·tan(θ/4)·r``). Vertices inside a window (the
    samples of a curved road next to a junction) are absorbed into the turn. Gentle kinks
    (< 60°) get a proportionally wider radius, as a road would.
    """
    pts = np.asarray(pts, np.float64)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    pts = pts[np.concatenate([[True], seg > 1e-9])]
    if len(pts) < 3:
        return pts
    s_cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    u = np.diff(pts, axis=0)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    theta = np.arctan2(u[:-1, 0] * u[1:, 1] - u[:-1, 1] * u[1:, 0], np.sum(u[:-1] * u[1:], axis=1))
    windows: list[tuple[float, float]] = []
    for i in np.argsort(-np.abs(theta), kind="stable"):
        th = abs(theta[i])
        sv = s_cum[i + 1]
        if th < 1e-4 or any(a <= sv <= b for a, b in windows):
            continue
        r_want = radius * min(max(np.deg2rad(60.0) / th, 1.0), 8.0)
        lo = max([b for a, b in windows if b <= sv] + [0.0])
        hi = min([a for a, b in windows if a >= sv] + [s_cum[-1]])
        d = min(r_want * np.tan(min(th, 3.0) / 2), 0.45 * (sv - lo), 0.45 * (hi - sv))
        if d > 1e-3:
            windows.append((sv - d, sv + d))
    windows.sort()
    out = [pts[0]]
    k = 1
    for a, b in windows:
        while k < len(pts) - 1 and s_cum[k] < a:
            out.append(pts[k])
            k += 1
        A, tA = _point_at(pts, s_cum, a)
        B, tB = _point_at(pts, s_cum, b)
        th = abs(np.arctan2(tA[0] * tB[1] - tA[1] * tB[0], tA @ tB))
        chord = np.linalg.norm(B - A)
        r = 0.5 * chord / max(np.sin(th / 2), 1e-9)
        c = (4.0 / 3.0) * np.tan(th / 4) * r if th > 1e-6 else chord / 3
        n = max(2, int(np.ceil((b - a) / step)) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        P1, P2 = A + c * tA, B - c * tB
        out.extend((1 - t) ** 3 * A + 3 * (1 - t) ** 2 * t * P1 + 3 * (1 - t) * t**2 * P2 + t**3 * B)
        while k < len(pts) - 1 and s_cum[k] <= b:
            k += 1
    out.extend(pts[k:])
    return np.asarray(out)


def _tangent_yaw(xy: np.ndarray) -> np.ndarray:
    d = np.gradient(xy, axis=0)
    return np.unwrap(np.arctan2(d[:, 1], d[:, 0]))


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return x
    k = np.ones(n) / n
    pad = np.pad(x, (n // 2, n - 1 - n // 2), mode="edge")
    return np.convolve(pad, k, mode="valid")


# Camera axes (x right, y down, z forward) in the map frame at yaw 0 (facing east):
# right = -y_map (south), down = -z_map, forward = +x_map.
R_MAP_CAM0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def T_map_cam_from_planar(xy: np.ndarray, yaw: np.ndarray, height: float) -> np.ndarray:
    """(N, 4, 4) poses of a level camera at map position ``xy`` (m), ``yaw`` (rad, CCW from east)."""
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.zeros((len(yaw), 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
    T = np.tile(np.eye(4), (len(yaw), 1, 1))
    T[:, :3, :3] = Rz @ R_MAP_CAM0
    T[:, :2, 3] = xy
    T[:, 2, 3] = height
    return T


@dataclasses.dataclass(frozen=True, eq=False)
class Drive:
    """A planned drive (map frame unless stated). Per-frame arrays have length N.

    - `t`: (N,) s, frame times from 0 at ``fps``. `xy`: (N, 2) m, vehicle (= left camera)
      ground position. `yaw`: (N,) rad, CCW from east. `speed`: (N,) m/s. `s`: (N,) m along
      the driven path.
    - `path_xy`, `path_s`, `path_yaw`: the dense driven lane path (0.25 m grid).
    - `profile_t`, `profile_s`, `profile_v`: the time-arclength-speed profile, also beyond
      the last frame (a lead vehicle drives the same profile ahead); constant
      acceleration between its samples.
    - `centreline`: (V, 2) the route as a routing service returns it: vertices at
      intersections and along curves only, on the road centreline.
    - `centreline_dense`: the filleted centreline (0.25 m grid), `centreline_s` its arclength.
    - `route_nodes`, `route_edges`: the graph walk. `stop_s`, `stop_duration`: rests.
    - `lane_offset`: (len(path_s),) signed lateral offset of the path from the dense
      centreline (m, left of travel positive).
    """

    t: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    s: np.ndarray
    path_xy: np.ndarray
    path_s: np.ndarray
    path_yaw: np.ndarray
    profile_t: np.ndarray
    profile_s: np.ndarray
    profile_v: np.ndarray
    centreline: np.ndarray
    centreline_dense: np.ndarray
    centreline_s: np.ndarray
    route_nodes: np.ndarray
    route_edges: np.ndarray
    stop_s: np.ndarray
    stop_duration: np.ndarray
    lane_offset: np.ndarray
    n_turns: int
    fps: float

    def pose_at_s(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map position and yaw at arclengths ``s`` of the driven path (clamped to its ends)."""
        s = np.clip(s, 0.0, self.path_s[-1])
        xy = np.stack([np.interp(s, self.path_s, self.path_xy[:, 0]), np.interp(s, self.path_s, self.path_xy[:, 1])], -1)
        return xy, np.interp(s, self.path_s, self.path_yaw)

    def s_at_time(self, t: np.ndarray) -> np.ndarray:
        """Arclength along the driven path at times ``t`` (s), constant acceleration between samples."""
        return _profile_at(self.profile_t, self.profile_s, self.profile_v, np.asarray(t, np.float64))[0]

    def T_map_cam(self, mount_height: float) -> np.ndarray:
        """(N, 4, 4) left-camera poses in the map frame."""
        return T_map_cam_from_planar(self.xy, self.yaw, mount_height)

    def T_world_cam(self, mount_height: float) -> np.ndarray:
        """(N, 4, 4) left-camera poses in the SLAM world frame (= first left camera; first = I)."""
        T = self.T_map_cam(mount_height)
        return np.linalg.inv(T[0])[None] @ T


def _profile_at(pt, ps, pv, t):
    """(s, v) at times t of a piecewise constant-acceleration profile."""
    k = np.clip(np.searchsorted(pt, t, side="right") - 1, 0, len(pt) - 2)
    dt = np.maximum(pt[k + 1] - pt[k], 1e-12)
    a = (pv[k + 1] - pv[k]) / dt
    tau = np.clip(t - pt[k], 0.0, dt)
    s = ps[k] + pv[k] * tau + 0.5 * a * tau**2
    s = np.where(t >= pt[-1], ps[-1] + pv[-1] * (t - pt[-1]), s)
    return np.minimum(s, ps[-1]), pv[k] + a * tau


def _walk(city: City, cfg: DriveConfig, rng: np.random.Generator, min_length: float):
    """Random walk on the road graph: (node list, edge list, start fraction on the first edge)."""
    E = len(city.edges)
    e0 = int(rng.integers(E))
    a, b = (int(x) for x in city.edges[e0])
    if rng.random() < 0.5:
        a, b = b, a
    nodes, edges = [a, b], [e0]
    visited = {e0}
    pts = city.edge_polyline(e0, a)
    f0 = rng.uniform(0.15, 0.4)
    length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) * (1 - f0)
    turns = 0
    while length < min_length or turns < cfg.min_turns:
        here, e_in = nodes[-1], edges[-1]
        p_in = city.edge_polyline(e_in, nodes[-2])
        d_in = p_in[-1] - p_in[-2]
        options = []
        for e, other in city.neighbours(here):
            if e == e_in:
                continue
            q = city.edge_polyline(e, here)
            d_out = q[1] - q[0]
            ang = np.arctan2(d_in[0] * d_out[1] - d_in[1] * d_out[0], d_in @ d_out)
            if abs(ang) > np.deg2rad(150):  # no near-U-turns
                continue
            options.append((e, other, ang))
        if not options:  # a dead end (should not happen): turn around
            e, other = e_in, nodes[-2]
            options = [(e, other, np.pi)]
        fresh = [o for o in options if o[0] not in visited] or options
        straight = [o for o in fresh if abs(o[2]) < np.deg2rad(30)]
        turning = [o for o in fresh if abs(o[2]) >= np.deg2rad(30)]
        want_turn = turning and (not straight or rng.random() > cfg.straight_prob or (turns < cfg.min_turns and length > 0.5 * min_length))
        pick = turning if want_turn else (straight or turning)
        e, other, ang = pick[int(rng.integers(len(pick)))]
        turns += int(abs(ang) >= np.deg2rad(30))
        nodes.append(other)
        edges.append(e)
        visited.add(e)
        q = city.edge_polyline(e, here)
        length += float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum())
        if len(edges) > 400:
            break
    return nodes, edges, f0, turns


def plan_drive(city: City, cfg: DriveConfig, n_frames: int, seed: int, min_length: float | None = None) -> Drive:
    """Plan a drive of ``n_frames`` camera frames through ``city`` (deterministic in ``seed``)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xD71E]))
    duration = n_frames / cfg.fps
    need = min_length if min_length is not None else duration * cfg.cruise_max_mps * 1.1 + 150.0
    nodes, edges, f0, turns = _walk(city, cfg, rng, need)

    # Centreline vertices: the start point on the first edge, then every edge's polyline.
    first = city.edge_polyline(edges[0], nodes[0])
    s_first = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(first, axis=0), axis=1))])
    s_start = f0 * s_first[-1]
    start = np.array([np.interp(s_start, s_first, first[:, 0]), np.interp(s_start, s_first, first[:, 1])])
    verts = [start[None], first[s_first > s_start + 1e-6]]
    for e, n_from in zip(edges[1:], nodes[1:-1]):
        verts.append(city.edge_polyline(e, n_from)[1:])
    centreline = np.concatenate(verts).astype(np.float64)
    # vertices of a straight edge are its end nodes: intersections only (plus curve samples)

    filleted = fillet_polyline(centreline, cfg.turn_radius_m)
    c_xy, c_s = resample_polyline(filleted, _DS)
    # remove residual kinks (sampled curved roads) without moving the ends
    c_xy = np.stack([_smooth(c_xy[:, 0], 9), _smooth(c_xy[:, 1], 9)], -1)
    c_xy[:4], c_xy[-4:] = resample_polyline(filleted, _DS)[0][:4], resample_polyline(filleted, _DS)[0][-4:]
    c_xy, c_s = resample_polyline(c_xy, _DS)
    c_yaw = _tangent_yaw(c_xy)
    normal = np.stack([-np.sin(c_yaw), np.cos(c_yaw)], -1)  # left of travel
    lane_centre = 0.5 * city.config.lane_width_m
    side = 1.0 if cfg.drive_side == "left" else -1.0
    lam = rng.uniform(60, 160, 2)
    ph = rng.uniform(0, 2 * np.pi, 2)
    wander = cfg.lane_wander_m * (0.6 * np.sin(2 * np.pi * c_s / lam[0] + ph[0]) + 0.4 * np.sin(2 * np.pi * c_s / lam[1] + ph[1]))
    offset = side * lane_centre + wander
    p_xy, p_s = resample_polyline(c_xy + normal * offset[:, None], _DS)
    # offset along the resampled path (nearest centreline sample by arclength ratio)
    offset_p = np.interp(p_s / p_s[-1], c_s / c_s[-1], offset)
    p_yaw = _smooth(_tangent_yaw(p_xy), 5)
    kappa = np.abs(np.gradient(p_yaw, p_s))
    # conservative: the largest curvature within ±2 m (speed caps must hold along the whole turn)
    kappa = np.max(np.stack([np.roll(kappa, k) for k in range(-8, 9)]), axis=0)

    # Cruise speed per route edge (by arclength), capped by curvature.
    edge_len = []
    for e, n_from in zip(edges, nodes[:-1]):
        q = city.edge_polyline(e, n_from)
        edge_len.append(np.linalg.norm(np.diff(q, axis=0), axis=1).sum())
    edge_len[0] *= 1 - f0
    edge_end = np.cumsum(edge_len) * (p_s[-1] / max(np.sum(edge_len), 1e-9))
    cruise_e = rng.uniform(cfg.cruise_min_mps, cfg.cruise_max_mps, len(edges))
    cruise = cruise_e[np.minimum(np.searchsorted(edge_end, p_s), len(edges) - 1)]
    yaw_rate = np.deg2rad(cfg.max_yaw_rate_dps)
    k_safe = np.maximum(kappa, 1e-6)
    v_cap = np.minimum(cruise, np.minimum(np.sqrt(cfg.lateral_accel_mps2 / k_safe), yaw_rate / k_safe))

    # Stop lines before some intersections (not too close to the start or to each other).
    node_r = city.node_radius()
    cand = []
    for k, n in enumerate(nodes[1:-1], start=1):
        s_node = edge_end[k - 1]
        s_stop = s_node - node_r[n] - 2.5
        if 40.0 < s_stop < min(p_s[-1] - 20.0, duration * cfg.cruise_min_mps * 0.9):
            cand.append(s_stop)
    cand = np.asarray(cand)
    n_stops = min(cfg.stops, len(cand))
    stop_s = np.sort(rng.choice(cand, n_stops, replace=False)) if n_stops else np.zeros(0)
    stop_dur = rng.uniform(cfg.stop_min_s, cfg.stop_max_s, n_stops)
    stop_idx = np.searchsorted(p_s, stop_s)
    v_cap[stop_idx] = 0.0
    v_cap[0] = 0.0  # start from rest

    v = v_cap.copy()
    ds = np.diff(p_s)
    for i in range(len(v) - 1):
        v[i + 1] = min(v[i + 1], np.sqrt(v[i] ** 2 + 2 * cfg.accel_mps2 * ds[i]))
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * cfg.decel_mps2 * ds[i]))

    dt = 2 * ds / np.maximum(v[:-1] + v[1:], 1e-6)
    t_grid = np.concatenate([[0.0], np.cumsum(dt)])
    # dwell at the stops: duplicate the stop sample, shifted by the dwell time
    shift = np.zeros_like(t_grid)
    for idx, dur in zip(stop_idx, stop_dur):
        shift[idx + 1:] += dur
    ins_t = t_grid[stop_idx] + shift[stop_idx] + stop_dur
    prof_t = np.concatenate([t_grid + shift, ins_t])
    prof_s = np.concatenate([p_s, p_s[stop_idx]])
    prof_v = np.concatenate([v, np.zeros(len(stop_idx))])
    order = np.argsort(prof_t, kind="stable")
    prof_t, prof_s, prof_v = prof_t[order], prof_s[order], prof_v[order]

    t = np.arange(n_frames) / cfg.fps
    if prof_t[-1] < t[-1] + 5.0:
        # route too short for the frames at these speeds: plan a longer one
        return plan_drive(city, cfg, n_frames, seed, min_length=need * 1.6)
    s, speed = _profile_at(prof_t, prof_s, prof_v, t)
    xy = np.stack([np.interp(s, p_s, p_xy[:, 0]), np.interp(s, p_s, p_xy[:, 1])], -1)
    yaw = np.interp(s, p_s, p_yaw)
    return Drive(
        t=t, xy=xy, yaw=yaw, speed=speed, s=s, path_xy=p_xy, path_s=p_s, path_yaw=p_yaw,
        profile_t=prof_t, profile_s=prof_s, profile_v=prof_v, centreline=centreline, centreline_dense=c_xy, centreline_s=c_s,
        route_nodes=np.asarray(nodes), route_edges=np.asarray(edges), stop_s=stop_s, stop_duration=stop_dur,
        lane_offset=offset_p, n_turns=int(turns), fps=float(cfg.fps),
    )
