"""The route prior on a drifting VO: it removes drift with the right route and does no
harm with a wrong one (offset, rotated, scaled, a wrong branch, a route that ends, a
route of another city), and its state is visible per frame.

The VO is the oracle source on the analytic world of :mod:`slam_scene`, fed a
trajectory that yaws away from the true one at a constant rate: its correspondences are
exact for the drifting trajectory, so the VO follows that drift as a real one follows
its heading error, and the ATE of MDS is that drift.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest

from jaxloc import geometry as g
from jaxloc import grp, slam
from jaxloc.data import Trajectory
from jaxloc.grp import RoutePriorConfig
from jaxloc.heuristics import HeuristicsConfig
from jaxloc.metrics import ate
from jaxloc.slam import FrontendConfig, MethodConfig

from slam_scene import drive, scene_invdepth, textures

H, W, N, CHUNK, FPS = 64, 192, 64, 32, 16.0
DRIFT = math.radians(2.0)  # rad/s of yaw drift: 8.0° over the 4 s drive
LANE = 1.75  # the car drives this far right of the route (the road's centreline)

# The oracle's targets are exact (its drift is a rotation of all of them, not outliers), so
# nothing is reweighted by its residual (robust_px 0), as when the worlds' figures in
# docs/results.md were measured.
MDS = MethodConfig(
    name="MDS-oracle", source="oracle", height=H, width=W, chunk=CHUNK,
    frontend=FrontendConfig(buffer_size=5, cull_threshold=0.3, flow_ref_width=0.0, track_rounds=1, robust_px=0.0),
    heuristics=HeuristicsConfig(enabled=False, fixed_threshold=0.6),
)  # fmt: skip
RP_H = MethodConfig(
    name="MDS+RP+H-oracle", source="oracle", height=H, width=W, chunk=CHUNK,
    frontend=MDS.frontend,
    # the heuristics' thresholds scaled to these small images (1/8 px of a 192-wide one)
    heuristics=HeuristicsConfig(enabled=True, threshold_low=0.45, threshold_high=0.6, fixed_threshold=0.6, minimised_threshold=2.0),
    route_prior=RoutePriorConfig(enabled=True),
)  # fmt: skip


class TrajectoryOracle(slam.CorrespondenceSource):
    """The oracle's correspondences for another trajectory than the true one, `poses`
    (N, 7) looked up by frame time: a VO that follows that trajectory's error as a real
    one follows its own (:func:`_drifted`, :func:`_under_turned`)."""

    oracle: slam.OracleSource
    poses: jax.Array
    fps: float = eqx.field(static=True)

    def features(self, frame):
        f = self.oracle.features(frame)
        k = jnp.clip(jnp.round(frame.t * self.fps).astype(jnp.int32), 0, self.poses.shape[0] - 1)
        return eqx.tree_at(lambda x: x.gt_pose, f, self.poses[k].astype(f.gt_pose.dtype))

    def init_edges(self, feats_i, feats_j, is_stereo, ii):
        return self.oracle.init_edges(feats_i, feats_j, is_stereo, ii)

    def update(self, edges, coords1, target):
        return self.oracle.update(edges, coords1, target)


def _road(offset_m: float = LANE) -> np.ndarray:
    """The road the car drives, `offset_m` to the left of its path, 90 m of it."""
    path = drive(int(90 / 8.0 * FPS), FPS)
    xz = np.array([[float(T.translation()[0]), float(T.translation()[2])] for T in path])
    psi = np.array([float(g.ground_heading(T)) for T in path])
    left = np.stack([-np.cos(psi), np.sin(psi)], 1)
    return xz + offset_m * left


def _rot(theta, xz):
    return np.asarray(grp.rotate_ground(theta, xz))


ROUTES = {
    "right": lambda r: r,
    "offset_5m": lambda r: r,  # the road's centreline drawn 5 m to its left (see _route)
    "shifted_5m": lambda r: r + np.array([-5.0, 0.0]),  # the whole route 5 m west: across the first leg, along the second
    "rotated_3deg": lambda r: _rot(math.radians(3.0), r - r[0]) + r[0],
    "scaled_3pct": lambda r: (r - r[0]) * 1.03 + r[0],
    "wrong_branch": lambda r: np.array([r[0], r[0] + [0.0, 90.0]]),  # straight on where the car turns
    "ends_halfway": lambda r: r[: len(r) // 6],  # the route stops 15 m in, before the turn
    "other_city": lambda r: r[0] + np.array([[0.0, 0.0], [0.0, 8.0], [-20.0, 14.0], [-20.0, 60.0]]),
}


def _drifted(poses, rate):
    """`poses` yawed by `rate` × t about the world origin (a heading error growing at
    `rate` rad/s)."""
    return [jaxlie.SE3.from_rotation(jaxlie.SO3.from_y_radians(rate * k / FPS)) @ T for k, T in enumerate(poses)]


def _under_turned(poses, gain):
    """`poses` with each frame-to-frame yaw scaled by `gain`, the motions kept (a VO
    that falls short of the flows of a bend and is otherwise exact)."""
    out = [poses[0]]
    for a, b in zip(poses[:-1], poses[1:]):
        dpsi = float(g.ground_heading(b)) - float(g.ground_heading(a))
        out.append(out[-1] @ jaxlie.SE3.from_rotation_and_translation(jaxlie.SO3.from_y_radians(gain * dpsi), (a.inverse() @ b).translation()))
    return out


def _oracle_world(poses, vo):
    """(rig, source, frames, ground truth) of the true `poses` on the analytic world, the
    source following the trajectory `vo` instead."""
    n = len(poses)
    rig = g.StereoRig(g.Pinhole(160.0, 160.0, W / 2 - 0.5, H / 2 - 0.5), 0.24, H, W)
    rf = rig.downsampled(8)
    inv = np.stack([scene_invdepth(T, rf.cam, H // 8, W // 8) for T in poses])
    left, right = textures(n, H, W)
    frames = slam.FrameData(
        left=jnp.asarray(left), right=jnp.asarray(right), t=jnp.arange(n, dtype=jnp.float32) / FPS,
        present=jnp.ones(n, bool), gt_pose=jnp.stack([T.wxyz_xyz for T in poses]).astype(jnp.float32), gt_invdepth=jnp.asarray(inv),
    )  # fmt: skip
    source = TrajectoryOracle(slam.OracleSource(rig=rf, eta=jnp.asarray(1e-3, jnp.float32)), jnp.stack([T.wxyz_xyz for T in vo]), FPS)
    gt = Trajectory.from_matrices(np.asarray(frames.t, np.float64), np.stack([np.asarray(T.as_matrix()) for T in poses]))
    return rig, source, frames, gt


def make_world(n=N, under_turn=None):
    """(rig, source, frames, ground truth) of the drive's first `n` frames; the source
    drifts in yaw at DRIFT, or with `under_turn` turns by that fraction of every turn."""
    poses = drive(n, FPS)
    return _oracle_world(poses, _drifted(poses, DRIFT) if under_turn is None else _under_turned(poses, under_turn))


@pytest.fixture(scope="module")
def world():
    return make_world()


def _run(world, cfg, route):
    rig, source, frames, gt = world
    pipe = slam.make_pipeline(cfg, rig, source=source)
    params = cfg.to_params()
    state = slam.init_state(pipe, jax.tree.map(lambda x: x[0], frames))
    outs = []
    for a in range(0, frames.t.shape[0], CHUNK):
        state, o = slam.run_frames(pipe, params, route, state, jax.tree.map(lambda x: x[a : a + CHUNK], frames))
        outs.append(slam.outputs_to_numpy(o))
    o = {k: np.concatenate([x[k] for x in outs]) for k in outs[0]}
    est = Trajectory.from_matrices(gt.timestamps, np.stack([np.asarray(jaxlie.SE3(q).as_matrix()) for q in o["T_world_cam"]]))
    return ate(gt, est, "sim3").rmse, o


@pytest.fixture(scope="module")
def mds_ate(world):
    return _run(world, MDS, grp.empty_route())[0]


def _route(name):
    road = _road(LANE + 5.0) if name == "offset_5m" else _road()
    return grp.prepare_route(ROUTES[name](road), 0.5, 6.0, max_points=512)


def test_the_drifting_vo_drifts(mds_ate):
    print(f"MDS ATE {mds_ate:.3f} m")
    assert 0.2 < mds_ate < 2.0  # the drift is there to be removed (and the VO is otherwise exact)


def test_the_right_route_removes_most_of_the_drift(world, mds_ate):
    err, o = _run(world, RP_H, _route("right"))
    print(f"MDS {mds_ate:.3f} m, MDS+RP+H {err:.3f} m; prior on {o['prior_on'].mean():.0%} of frames")
    assert o["on_route"].all() and o["prior_on"][5:].mean() > 0.9
    assert err < 0.5 * mds_ate


SHIFT_XFAIL = pytest.mark.xfail(
    strict=True,
    reason="a route shifted 5 m in the world (not across its own track) is a 5 m cross-track error only after "
    "the turn, where the start's lane offset no longer explains it; before the gate trips the prior costs "
    "+35 % ATE here (the online alignment, which could learn the shift, follows the VO's drift instead)",
)


@pytest.mark.parametrize("fault", [pytest.param(k, marks=SHIFT_XFAIL) if k == "shifted_5m" else k for k in ROUTES if k != "right"])
def test_a_wrong_route_does_no_harm(world, mds_ate, fault):
    err, o = _run(world, RP_H, _route(fault))
    off = ~o["on_route"].astype(bool)
    print(f"{fault}: MDS {mds_ate:.3f} m, MDS+RP+H {err:.3f} m; off the route from frame "
          f"{np.argmax(off) if off.any() else '-'}, prior on {o['prior_on'].mean():.0%} of frames")  # fmt: skip
    assert err <= 1.05 * mds_ate
    if fault in ("wrong_branch", "ends_halfway", "other_city"):
        # the prior's state is visible: switched off where the route stops fitting
        assert off.any() and not o["prior_on"][-8:].any()


# The whole bend and 22 m of straight after it (8 s), a VO that turns 85 % of every turn:
# it leaves the 90° bend 13.5° off, more than the off-route heading gate's 10°.
UNDER_N, UNDER_GAIN = 128, 0.85


@pytest.fixture(scope="module")
def under_world():
    return make_world(UNDER_N, under_turn=UNDER_GAIN)


@pytest.fixture(scope="module")
def under_mds_ate(under_world):
    return _run(under_world, MDS, grp.empty_route())[0]


def test_the_prior_takes_out_a_vo_short_of_the_bend(under_world, under_mds_ate):
    err, o = _run(under_world, RP_H, _route("right"))
    after = np.arange(UNDER_N) / FPS * 8.0 > 15.0 + 6.0 * math.pi + 2.0  # 2 m past the bend's end
    kf = after & o["is_keyframe"].astype(bool)
    print(f"MDS {under_mds_ate:.3f} m, MDS+RP+H {err:.3f} m; prior on at {o['prior_on'][kf].mean():.0%} of the keyframes after the bend")
    assert err < 0.5 * under_mds_ate
    # alone the VO leaves the bend 13.5° off, beyond the 10° off-route gate; with the
    # prior the gate never trips, and every keyframe after the bend is held to the road
    assert kf.sum() >= 8 and o["prior_on"][kf].all()


UNDER_BRANCH_XFAIL = pytest.mark.xfail(
    strict=True,
    reason="a route straight on where an under-turning VO turns: until the gate trips the prior holds the start "
    "of the bend to the straight route, +12 % ATE here (the same without the turn allowance)",
)


@pytest.mark.parametrize("fault", ["shifted_5m", "other_city", pytest.param("wrong_branch", marks=UNDER_BRANCH_XFAIL)])
def test_a_wrong_route_does_no_harm_to_a_vo_short_of_the_bend(under_world, under_mds_ate, fault):
    err, _ = _run(under_world, RP_H, _route(fault))
    print(f"{fault}: MDS {under_mds_ate:.3f} m, MDS+RP+H {err:.3f} m")
    assert err <= 1.05 * under_mds_ate


# --- a routing service's zig-zag polyline, a VO in rain ------------------------------
#
# A straight street drawn as a routing service draws it: vertices every 8 m, alternately
# 0.3 m left and right of the road, so that its chords turn by ±4.3° where the road does
# not (the KITTI clip's route: ±4°). The VO drifts in yaw as above and sees through rain:
# its confidence is 0.05 of the oracle's (the learned network's in heavy rain is ~0.02,
# in clear weather ~0.05-0.1: configs/mds_rp_h.yaml's calibrated bounds), so the prior
# weighs 20x more against it. The car keeps its lane with a 0.15 m sway (±1.35°).

ZZ_N, ZZ_CONF, ZZ_SPEED = 96, 0.05, 8.0


class WeakSource(slam.CorrespondenceSource):
    """`inner`'s correspondences with every confidence and depth damping scaled by `c`:
    the same solution for a VO alone, `c` times the information against a prior."""

    inner: slam.CorrespondenceSource
    c: float = eqx.field(static=True)

    def features(self, frame):
        return self.inner.features(frame)

    def init_edges(self, feats_i, feats_j, is_stereo, ii):
        return self.inner.init_edges(feats_i, feats_j, is_stereo, ii)

    def update(self, edges, coords1, target):
        edges, rev = self.inner.update(edges, coords1, target)
        return edges, eqx.tree_at(lambda r: (r.confidence, r.eta), rev, (rev.confidence * self.c, rev.eta * self.c))


def _street_poses(n):
    out = []
    for k in range(n):
        z = ZZ_SPEED * k / FPS
        w = 2 * math.pi / 40.0  # the sway: 0.15 m, a 40 m period
        psi = math.atan(0.15 * w * math.cos(w * z))
        out.append(jaxlie.SE3.from_rotation_and_translation(jaxlie.SO3.from_y_radians(psi), jnp.array([0.15 * math.sin(w * z), 0.0, z])))
    return out


@pytest.fixture(scope="module")
def street_world():
    poses = _street_poses(ZZ_N)
    rig, oracle, frames, gt = _oracle_world(poses, _drifted(poses, DRIFT))
    return rig, WeakSource(oracle, ZZ_CONF), frames, gt


def _street_route(zigzag: bool, zigzag_m: float):
    length = ZZ_SPEED * ZZ_N / FPS + 20.0
    if not zigzag:  # the road's centreline, LANE left of the car
        return grp.prepare_route(np.stack([np.full(200, -LANE), np.linspace(0.0, length, 200)], 1), 0.5, 6.0, max_points=512)
    z = np.arange(0.0, length, 8.0)
    xy = np.stack([-LANE + 0.3 * np.where(np.arange(len(z)) % 2, 1.0, -1.0), z], 1)
    return grp.prepare_route(xy, 0.5, 6.0, max_points=512, zigzag_m=zigzag_m)


RP_STREET = dataclasses.replace(RP_H, heuristics=MDS.heuristics)  # the prior alone


@pytest.fixture(scope="module")
def street_centreline_ate(street_world):
    return _run(street_world, RP_STREET, _street_route(False, 0.0))[0]


def test_a_zigzag_route_is_the_road_once_its_zigzags_are_dropped(street_world, street_centreline_ate):
    # the route as drawn: the prior holds each pose to chords 4.3 deg off the road
    raw, _ = _run(street_world, RP_STREET, _street_route(True, 0.0))
    # de-zig-zagged (the configs' grp.zigzag_m, 0.5 m): the chord of the whole street
    dezz, o = _run(street_world, RP_STREET, _street_route(True, 0.5))
    print(f"route prior on the centreline {street_centreline_ate:.3f} m; on the zig-zag route as drawn {raw:.3f} m, de-zig-zagged {dezz:.3f} m")
    assert raw > 3.0 * street_centreline_ate  # this world is one where the zig-zags derail it
    assert dezz <= 1.05 * street_centreline_ate and o["prior_on"].mean() > 0.9


WEAK_XFAIL = pytest.mark.xfail(
    strict=True,
    reason="against a VO whose correspondences say little (confidence 0.05) the cross-track residual shortens "
    "the steps instead of turning the window (a yaw drift curves the VO's path off the road; shorter steps put it "
    "back nearer): the estimated street is ~20 % short and the prior costs +37 % ATE here even on the exact centreline",
)


@WEAK_XFAIL
def test_the_route_prior_does_no_harm_to_a_weak_drifting_vo(street_world, street_centreline_ate):
    mds, _ = _run(street_world, MDS, grp.empty_route())
    print(f"MDS {mds:.3f} m, route prior on the centreline {street_centreline_ate:.3f} m")
    assert street_centreline_ate <= 1.05 * mds
