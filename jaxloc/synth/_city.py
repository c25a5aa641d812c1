"""Procedural city: a road network with buildings, parked cars and lamp posts along it.

Built on the host with NumPy (once per city; it is the costly part of the sampler and is
cached there), in the **map frame**: x east, y north, z up, metres. The renderer turns
the arrays into a JAX :class:`~jaxloc.synth.Scene`.

The road network is a jittered grid (blocks of varied size; jitter makes intersections
with other than 90° turns), with a fraction of edges removed (merged blocks, T-junctions)
and a fraction drawn as curved roads (quadratic Bézier). Every solid object is an
oriented box standing on the ground (yaw about z), which is what the column ray caster
in :mod:`jaxloc.synth._render` can intersect cheaply.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxloc.synth._config import CityConfig

__all__ = ["City", "Boxes", "build_city", "MAT_SIZE", "CLASS_BUILDING", "CLASS_CAR", "CLASS_BUS", "CLASS_POLE"]

# Box classes (material slot 0).
CLASS_BUILDING, CLASS_CAR, CLASS_BUS, CLASS_POLE = 0, 1, 2, 3
# Material vector layout (float32), read by the shader in _texture.py:
#  0 class, 1 texture seed, 2 base albedo, 3 facade style (0 plaster, 1 brick, 2 glass, 3 panels),
#  4 floor height (m), 5 window period (m), 6 window width fraction, 7 window height fraction,
#  8 shop front flag, 9 window glass albedo, 10 weathering contrast, 11 dynamic flag
MAT_SIZE = 12


@dataclasses.dataclass(frozen=True, eq=False)
class Boxes:
    """Oriented boxes standing on the ground (map frame), NumPy float32.

    - `center`: (B, 2) footprint centre (m).
    - `half`: (B, 2) half extents along the box's local x (yaw direction) and y (m).
    - `yaw`: (B,) rad, local x axis = (cos yaw, sin yaw).
    - `height`: (B,) top above the ground (m).
    - `material`: (B, MAT_SIZE) shader parameters (layout in this module).
    """

    center: np.ndarray
    half: np.ndarray
    yaw: np.ndarray
    height: np.ndarray
    material: np.ndarray

    def __len__(self) -> int:
        return int(self.center.shape[0])

    @staticmethod
    def concatenate(parts: list["Boxes"]) -> "Boxes":
        return Boxes(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in dataclasses.fields(Boxes)))

    def corners(self) -> np.ndarray:
        """(B, 4, 2) footprint corners (m, map frame)."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        ax = np.stack([c, s], -1) * self.half[:, :1]
        ay = np.stack([-s, c], -1) * self.half[:, 1:]
        signs = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], np.float32)
        return self.center[:, None] + signs[None, :, :1] * ax[:, None] + signs[None, :, 1:] * ay[:, None]


@dataclasses.dataclass(frozen=True, eq=False)
class City:
    """A procedural city in the map frame (x east, y north; metres).

    - `nodes`: (N, 2) intersections. `edges`: (E, 2) node indices.
    - `edge_points`: per edge a (P_e, 2) centreline polyline from ``edges[e, 0]`` to
      ``edges[e, 1]`` (2 points for straight roads, more for curved ones).
    - `edge_lane_half`: (E,) half width of the carriageway lanes (one lane each way).
    - `edge_road_half`: (E,) half width kerb to kerb (lanes plus parking lanes).
    - `edge_sidewalk`: (E,) sidewalk width. `edge_curved`, `edge_parking`: (E,) bool.
    - `boxes`: every static solid (buildings, parked cars, lamp posts).
    - `seed`, `config`: how it was made.
    """

    nodes: np.ndarray
    edges: np.ndarray
    edge_points: tuple[np.ndarray, ...]
    edge_lane_half: np.ndarray
    edge_road_half: np.ndarray
    edge_sidewalk: np.ndarray
    edge_curved: np.ndarray
    edge_parking: np.ndarray
    boxes: Boxes
    seed: int
    config: CityConfig

    def neighbours(self, node: int) -> list[tuple[int, int]]:
        """``(edge, other node)`` pairs of the edges at ``node``."""
        out = []
        for e, (a, b) in enumerate(self.edges):
            if a == node:
                out.append((e, int(b)))
            elif b == node:
                out.append((e, int(a)))
        return out

    def edge_polyline(self, e: int, from_node: int) -> np.ndarray:
        """Centreline of edge ``e`` oriented to start at ``from_node``."""
        pts = self.edge_points[e]
        return pts if self.edges[e, 0] == from_node else pts[::-1]

    def segments(self) -> dict[str, np.ndarray]:
        """All centreline segments: a, b (S, 2), edge id (S,), arclength at a along the edge (S,)."""
        a, b, eid, s0 = [], [], [], []
        for e, pts in enumerate(self.edge_points):
            seg_len = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            a.append(pts[:-1])
            b.append(pts[1:])
            eid.append(np.full(len(pts) - 1, e))
            s0.append(np.concatenate([[0.0], np.cumsum(seg_len)[:-1]]))
        return {
            "a": np.concatenate(a).astype(np.float32),
            "b": np.concatenate(b).astype(np.float32),
            "edge": np.concatenate(eid).astype(np.int32),
            "s0": np.concatenate(s0).astype(np.float32),
        }

    def node_radius(self) -> np.ndarray:
        """(N,) radius of each intersection's junction area (widest incident road + 1 m)."""
        r = np.zeros(len(self.nodes), np.float32)
        for e, (a, b) in enumerate(self.edges):
            w = self.edge_road_half[e] + 1.0
            r[a] = max(r[a], w)
            r[b] = max(r[b], w)
        return r

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Map-frame (min xy, max xy) of the road network."""
        return self.nodes.min(0), self.nodes.max(0)


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (P, S) of points (P, 2) to segments a→b (S, 2)."""
    d = b - a
    L2 = np.maximum((d**2).sum(-1), 1e-12)
    t = np.clip(((p[:, None] - a[None]) * d[None]).sum(-1) / L2[None], 0.0, 1.0)
    q = a[None] + t[..., None] * d[None]
    return np.linalg.norm(p[:, None] - q, axis=-1)


def _connected(n_nodes: int, edges: list[tuple[int, int]]) -> bool:
    adj = [[] for _ in range(n_nodes)]
    for a, b in edges:
        adj[a].append(b)
        adj[b].append(a)
    seen = {0}
    stack = [0]
    while stack:
        for m in adj[stack.pop()]:
            if m not in seen:
                seen.add(m)
                stack.append(m)
    return len(seen) == n_nodes


def _bezier(p0, p1, c, n):
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * c + t**2 * p1


def _material(rng, cls: int, n: int) -> np.ndarray:
    m = np.zeros((n, MAT_SIZE), np.float32)
    m[:, 0] = cls
    m[:, 1] = rng.integers(0, 2**20, n)
    if cls == CLASS_BUILDING:
        m[:, 2] = rng.uniform(0.3, 0.8, n)
        m[:, 3] = rng.choice(4, n, p=[0.35, 0.35, 0.12, 0.18])
        m[:, 4] = rng.uniform(2.9, 3.8, n)
        m[:, 5] = rng.uniform(2.2, 4.2, n)
        m[:, 6] = rng.uniform(0.35, 0.7, n)
        m[:, 7] = rng.uniform(0.4, 0.65, n)
        m[:, 8] = rng.random(n) < 0.45
        m[:, 9] = rng.uniform(0.08, 0.3, n)
        m[:, 10] = rng.uniform(0.1, 0.35, n)
        glass = m[:, 3] == 2
        m[glass, 6] = rng.uniform(0.8, 0.92, glass.sum())
        m[glass, 7] = rng.uniform(0.7, 0.85, glass.sum())
    elif cls in (CLASS_CAR, CLASS_BUS):
        m[:, 2] = rng.choice([0.12, 0.25, 0.45, 0.6, 0.8, 0.9], n)
        m[:, 9] = rng.uniform(0.05, 0.15, n)
        m[:, 10] = 0.08
    else:
        m[:, 2] = rng.uniform(0.3, 0.5, n)
        m[:, 10] = 0.1
    return m


def vehicle_boxes(rng, center, yaw, kind: np.ndarray, dynamic: bool) -> Boxes:
    """Boxes of cars (kind 0), vans (1) and buses (2) at given footprint centres/yaws."""
    n = len(yaw)
    dims = np.array([[2.25, 0.9, 1.5], [2.6, 1.0, 2.3], [5.8, 1.25, 3.2]], np.float32)  # half L, half W, H
    d = dims[kind] * rng.uniform(0.93, 1.07, (n, 3)).astype(np.float32)
    cls = np.where(kind == 2, CLASS_BUS, CLASS_CAR)
    mat = np.concatenate([_material(rng, int(c), 1) for c in cls]) if n else np.zeros((0, MAT_SIZE), np.float32)
    mat[:, 11] = float(dynamic)
    return Boxes(
        np.asarray(center, np.float32).reshape(n, 2),
        d[:, :2].copy(),
        np.asarray(yaw, np.float32),
        d[:, 2].copy(),
        mat,
    )


def build_city(cfg: CityConfig, seed: int) -> City:
    """Build the city of ``seed`` (deterministic in ``(cfg, seed)``)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xC17]))
    nx, ny = cfg.blocks_x + 1, cfg.blocks_y + 1
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(cfg.block_min_m, cfg.block_max_m, nx - 1))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(cfg.block_min_m, cfg.block_max_m, ny - 1))])
    xs -= xs.mean()
    ys -= ys.mean()
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    nodes = np.stack([gx, gy], -1).reshape(-1, 2)
    nodes = nodes + rng.uniform(-cfg.node_jitter_m, cfg.node_jitter_m, nodes.shape)
    idx = np.arange(nx * ny).reshape(nx, ny)
    edges = [(int(idx[i, j]), int(idx[i + 1, j])) for i in range(nx - 1) for j in range(ny)]
    edges += [(int(idx[i, j]), int(idx[i, j + 1])) for i in range(nx) for j in range(ny - 1)]

    # Remove edges (merge blocks) while keeping the graph connected and every node of degree >= 2
    # on the inside (a dead end would trap the route planner).
    order = rng.permutation(len(edges))
    n_remove = int(round(cfg.removed_fraction * len(edges)))
    removed = 0
    for k in order:
        if removed >= n_remove:
            break
        a, b = edges[k]
        if a < 0:
            continue
        trial = [e for e in edges if e[0] >= 0 and e != (a, b)]
        deg = np.bincount(np.asarray(trial).ravel(), minlength=len(nodes))
        if deg[a] < 2 or deg[b] < 2 or not _connected(len(nodes), trial):
            continue
        edges[k] = (-1, -1)
        removed += 1
    edges = np.asarray([e for e in edges if e[0] >= 0], np.int64)
    E = len(edges)

    curved = rng.random(E) < cfg.curved_fraction
    parking = rng.random(E) < cfg.parking_fraction
    lane_half = np.full(E, cfg.lane_width_m, np.float32)  # one lane each way
    road_half = lane_half + np.where(parking, 2.2, 0.3).astype(np.float32)
    sidewalk = rng.uniform(cfg.sidewalk_min_m, cfg.sidewalk_max_m, E).astype(np.float32)
    edge_points = []
    for e, (a, b) in enumerate(edges):
        p0, p1 = nodes[a], nodes[b]
        if curved[e]:
            d = p1 - p0
            n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
            c = 0.5 * (p0 + p1) + n * rng.choice([-1, 1]) * cfg.curve_bulge * np.linalg.norm(d) * rng.uniform(0.7, 1.3)
            npts = max(6, int(np.linalg.norm(d) / 6.0))
            edge_points.append(_bezier(p0, p1, c, npts).astype(np.float32))
        else:
            edge_points.append(np.stack([p0, p1]).astype(np.float32))

    city_wo_boxes = City(
        nodes.astype(np.float32), edges, tuple(edge_points), lane_half, road_half, sidewalk, curved, parking,
        Boxes(*(np.zeros(s, np.float32) for s in [(0, 2), (0, 2), (0,), (0,), (0, MAT_SIZE)])), int(seed), cfg,
    )
    segs = city_wo_boxes.segments()
    seg_clear = road_half[segs["edge"]] + sidewalk[segs["edge"]]  # keep solids off road and sidewalk
    node_r = city_wo_boxes.node_radius()

    bld_c, bld_h, bld_yaw, bld_H = [], [], [], []
    car_c, car_yaw, car_kind = [], [], []
    pole_c = []
    for e in range(E):
        pts = edge_points[e]
        seg = np.diff(pts, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        s_cum = np.concatenate([[0.0], np.cumsum(seg_len)])
        L = s_cum[-1]

        def frame_at(s):
            k = np.clip(np.searchsorted(s_cum, s, side="right") - 1, 0, len(seg) - 1)
            t = (s - s_cum[k]) / seg_len[k]
            p = pts[k] + t[:, None] * seg[k]
            tan = seg[k] / seg_len[k][:, None]
            return p, tan, np.stack([-tan[:, 1], tan[:, 0]], -1)

        clear_a = node_r[edges[e, 0]] + sidewalk[e] + 1.0
        clear_b = node_r[edges[e, 1]] + sidewalk[e] + 1.0
        fmax = cfg.frontage_max_m * (0.45 if curved[e] else 1.0)
        for side in (-1.0, 1.0):
            s = clear_a + rng.uniform(0, 3)
            while True:
                f = rng.uniform(cfg.frontage_min_m, max(cfg.frontage_min_m, fmax))
                if s + f > L - clear_b:
                    break
                depth = rng.uniform(cfg.building_depth_min_m, cfg.building_depth_max_m)
                setback = road_half[e] + sidewalk[e] + rng.choice([0.0, rng.uniform(0.3, 3.0)])
                p, tan, nrm = frame_at(np.array([s + 0.5 * f]))
                bld_c.append(p[0] + side * nrm[0] * (setback + 0.5 * depth))
                bld_h.append((0.5 * f, 0.5 * depth))
                bld_yaw.append(np.arctan2(tan[0, 1], tan[0, 0]))
                tall = rng.random() < cfg.tall_fraction
                bld_H.append(rng.uniform(30, 45) if tall else rng.uniform(cfg.height_min_m, cfg.height_max_m))
                s += f + (0.0 if rng.random() < 0.5 else rng.uniform(0, cfg.building_gap_max_m))
            # lamp posts at the kerb
            for sl in np.arange(clear_a + rng.uniform(0, cfg.lamp_spacing_m), L - clear_b, cfg.lamp_spacing_m):
                p, tan, nrm = frame_at(np.array([sl]))
                pole_c.append(p[0] + side * nrm[0] * (road_half[e] + 0.6))
            if parking[e]:
                for sc in np.arange(clear_a + 3.0, L - clear_b - 3.0, 6.0):
                    if rng.random() < cfg.parked_car_fill:
                        p, tan, nrm = frame_at(np.array([sc + rng.uniform(-0.4, 0.4)]))
                        car_c.append(p[0] + side * nrm[0] * (lane_half[e] + 1.1))
                        car_yaw.append(np.arctan2(tan[0, 1], tan[0, 0]) + rng.normal(0, 0.03))
                        car_kind.append(0 if rng.random() < 0.85 else 1)

    buildings = Boxes(
        np.asarray(bld_c, np.float32).reshape(-1, 2),
        np.asarray(bld_h, np.float32).reshape(-1, 2),
        np.asarray(bld_yaw, np.float32),
        np.asarray(bld_H, np.float32),
        _material(rng, CLASS_BUILDING, len(bld_c)),
    )
    # Drop buildings whose footprint reaches into a road or sidewalk (curved roads, junctions).
    corners = buildings.corners()
    mid = 0.5 * (corners + np.roll(corners, -1, axis=1))
    probe = np.concatenate([corners, mid, buildings.center[:, None]], axis=1)
    dist = _point_segment_distance(probe.reshape(-1, 2), segs["a"], segs["b"]).reshape(len(buildings), -1, len(seg_clear))
    ok = (dist >= seg_clear[None, None] - 0.05).all(axis=(1, 2))
    buildings = Boxes(*(getattr(buildings, f.name)[ok] for f in dataclasses.fields(Boxes)))

    cars = vehicle_boxes(rng, np.asarray(car_c).reshape(-1, 2), np.asarray(car_yaw), np.asarray(car_kind, np.int64), False)
    if len(cars):
        dc = _point_segment_distance(cars.center, segs["a"], segs["b"])
        # only cars in a parking lane of their own road: none in junctions or other roads' lanes
        keep = (dc >= (lane_half[segs["edge"]] + 0.9)[None]).all(axis=1)
        cars = Boxes(*(getattr(cars, f.name)[keep] for f in dataclasses.fields(Boxes)))
    pc = np.asarray(pole_c, np.float32).reshape(-1, 2)
    if len(pc):
        dp = _point_segment_distance(pc, segs["a"], segs["b"])
        pc = pc[(dp >= road_half[segs["edge"]][None] + 0.3).all(axis=1)]
    poles = Boxes(
        pc, np.full((len(pc), 2), 0.12, np.float32), np.zeros(len(pc), np.float32),
        rng.uniform(5.5, 7.0, len(pc)).astype(np.float32), _material(rng, CLASS_POLE, len(pc)),
    )
    # A ring of buildings beyond the outermost roads, so that views out of the city end in
    # facades (as in a real town) rather than in an empty plain.
    lo, hi = nodes.min(0), nodes.max(0)
    ring_c, ring_h, ring_yaw, ring_H = [], [], [], []
    for axis in (0, 1):
        for sign in (-1.0, 1.0):
            edge_pos = (hi if sign > 0 else lo)[axis] + sign * rng.uniform(45.0, 60.0)
            t = lo[1 - axis] - 80.0
            while t < hi[1 - axis] + 80.0:
                f = rng.uniform(12.0, 30.0)
                depth = rng.uniform(10.0, 20.0)
                c = np.zeros(2)
                c[axis] = edge_pos + sign * (0.5 * depth + rng.uniform(0, 10))
                c[1 - axis] = t + 0.5 * f
                ring_c.append(c)
                ring_h.append((0.5 * f, 0.5 * depth))
                ring_yaw.append(0.0 if axis == 1 else 0.5 * np.pi)
                ring_H.append(rng.uniform(8.0, 32.0))
                t += f + rng.uniform(0.0, 2.0)
    ring = Boxes(
        np.asarray(ring_c, np.float32), np.asarray(ring_h, np.float32), np.asarray(ring_yaw, np.float32),
        np.asarray(ring_H, np.float32), _material(rng, CLASS_BUILDING, len(ring_c)),
    )
    boxes = Boxes.concatenate([buildings, ring, cars, poles])
    return dataclasses.replace(city_wo_boxes, boxes=boxes)
