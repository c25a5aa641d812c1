"""The pure VO step: one frame in, the new state and a :class:`FrameOutput` out.

Per frame (docs/design.md, "The scanned pipeline"):

1. **Encode** the stereo pair (correspondence source features).
2. **Motion filter / tracking**: an edge from the newest keyframe to the frame, started
   from the flow the constant-velocity prediction induces through the keyframe's depth;
   rounds of source updates and a motion-only BA against the keyframe's depth give the
   frame's pose. The keyframe decision's mean flow (`frontend.motion_filter`) is DROID's
   first update at identity, the source's tracked flow, or the flow the tracked pose
   induces, in the unit of `flow_ref_width`. Every input frame gets a pose this way —
   causal, so a pose is final as soon as its frame is processed (SE3 interpolation
   between keyframes would need the next keyframe, i.e. look-ahead the online localizer
   does not have).
3. **Keyframe decision**: mean flow above the threshold (fixed, or the heuristics'
   confidence-scaled one; rest, low-confidence mode and the max-gap rule included).
4. **Keyframe**: anticipate its pose (GRP at turns, constant velocity otherwise, when
   the GRP is on; else the tracked pose), insert it into the buffer (the oldest leaves
   when full), then alternate update-operator iterations with dense BA (LM) over the
   window's edges; the infeasible-turn check may replace the pose by the prediction and
   cull the previous keyframe; otherwise DROID's frame-distance rule culls a redundant one.

Failures are values: a blank frame, a stalled camera's repeated frame, a BA that fails or returns non-finite values keep
the prediction and are flagged in the output; no NaN ever reaches the state.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int, PyTree

from jaxloc import ba, grp, heuristics
from jaxloc.geometry import StereoRig, ground_forward, ground_heading, ground_right, ground_xy, pixel_grid, reproject
from jaxloc.slam._buffer import (
    EdgeStore, KeyframeBuffer, active_edge_count, buffer_init, buffer_insert, buffer_remove, edge_store_init, edge_store_lookup,
    last_slot, window_edges,
)  # fmt: skip
from jaxloc.slam._config import FrontendConfig, MethodParams
from jaxloc.slam._source import CorrespondenceSource, EdgeRevision, FrameData

# LM termination tolerance: the VO runs a fixed small number of LM updates per solve;
# optimistix's default Cauchy test (1e-4 on scaled variables) stops early, and in a
# sliding window those inexact solves compound from keyframe to keyframe.
_TOL = 1e-8
# the soft gauge of a window with the route prior holds its oldest keyframe along the
# track, in height, pitch and roll to 1 mm / 1 mrad: held, as without the prior, but as a
# residual so that the route may move it across the track and in yaw
_HELD_M = 1e-3
_HELD_RAD = 1e-3
# keyframes kept for the motion models and the curvature test: the curvature baseline
# (8 m in the shipped configs) must fit in it at turning speed with keyframes forced
# every 0.25 s. 8 keyframes spanned ~4-8 m at the suite's turns, so the GRP never
# fired there; 32 hold 8 m down to 1 m/s. A few hundred bytes of state.
HISTORY_SIZE = 32

__all__ = ["State", "FrameOutput", "Pipeline", "Decision", "Branch", "init_state", "step", "decide", "keyframe_branch", "tracking_branch", "finish"]


class State(eqx.Module):
    """The whole VO state (a pytree whose size the config fixes, never the sequence)."""

    buf: KeyframeBuffer
    edges: EdgeStore  # the window's last edge revisions (`frontend.active_keyframes`)
    T_world_cam: jaxlie.SE3  # current frame
    T_prev: jaxlie.SE3  # previous frame (constant-velocity prediction between frames)
    t_frame: Float[Array, ""]  # time of the current frame (s)
    t_fresh: Float[Array, ""]  # time of the last frame that was not a stalled repeat (s)
    history: grp.KeyframeHistory
    heur: heuristics.HeuristicsState
    route_align: grp.RouteAlignment  # online route alignment and the prior's gate
    n_frames: Int[Array, ""]
    n_keyframes: Int[Array, ""]
    held: Bool[Array, ""]  # the rest heuristic held the last frame's pose


class FrameOutput(eqx.Module):
    """Per-frame record (stacked over the scan).

    `T_world_cam` / `T_predicted`: (7,) wxyz_xyz; `flow`: motion-filter mean flow (1/8
    px); `threshold`: keyframe threshold used; `mode`: 0 normal, 1 low confidence;
    `used_grp`: the keyframe's initial pose came from the route; `replaced`: the
    infeasible-turn heuristic replaced it; `culled`: a keyframe was removed;
    `bad_frame`: blank/degenerate input or a stalled repeat, prediction kept;
    `prior_on`: the route prior constrained the frame's pose (tracking or its keyframe's
    BA); `on_route`: the route gate's state after the frame; `route_lateral`: the newest
    keyframe's cross-track residual from the re-aligned route after the lane offset (m);
    `stalled`: the frame repeats the previous one while the car moves; `held`: the rest
    heuristic kept the previous frame's pose (the images say the car stands still);
    `ba_ok`: BA (or tracking) succeeded; `ba_result`: optimistix RESULTS code of the
    last solve; `n_buffer`: keyframes in the buffer; `present`: False on chunk padding.
    """

    T_world_cam: Float[Array, "7"]
    T_predicted: Float[Array, "7"]
    is_keyframe: Bool[Array, ""]
    confidence: Float[Array, ""]
    flow: Float[Array, ""]
    threshold: Float[Array, ""]
    mode: Int[Array, ""]
    used_grp: Bool[Array, ""]
    replaced: Bool[Array, ""]
    culled: Bool[Array, ""]
    forced: Bool[Array, ""]
    bad_frame: Bool[Array, ""]
    stalled: Bool[Array, ""]
    held: Bool[Array, ""]
    prior_on: Bool[Array, ""]
    on_route: Bool[Array, ""]
    route_lateral: Float[Array, ""]
    ba_ok: Bool[Array, ""]
    ba_result: Int[Array, ""]
    ba_cost: Float[Array, ""]
    n_buffer: Int[Array, ""]
    present: Bool[Array, ""]


class Pipeline(eqx.Module):
    """Static parts of a run: the source, the rig at 1/8 resolution, the edge pattern,
    the frontend's and the route prior's static settings."""

    source: CorrespondenceSource
    rig: StereoRig  # at feature (1/8) resolution
    ii: Int[Array, " E"]
    jj: Int[Array, " E"]
    is_stereo: Bool[Array, " E"]
    cfg: FrontendConfig = eqx.field(static=True)
    prior: grp.RoutePriorConfig = eqx.field(static=True, default=grp.RoutePriorConfig())

    @staticmethod
    def make(
        source: CorrespondenceSource, rig_feat: StereoRig, cfg: FrontendConfig, prior: grp.RoutePriorConfig | None = None
    ) -> "Pipeline":
        ii, jj, st = window_edges(cfg.buffer_size, cfg.edge_radius, cfg.stereo_edges)
        prior = grp.RoutePriorConfig() if prior is None else prior
        return Pipeline(source, rig_feat, jnp.asarray(ii), jnp.asarray(jj), jnp.asarray(st), cfg, prior)


def _se3_where(flag, a: jaxlie.SE3, b: jaxlie.SE3) -> jaxlie.SE3:
    return jaxlie.SE3(jnp.where(flag, a.wxyz_xyz, b.wxyz_xyz))


def _unit(T: jaxlie.SE3) -> jaxlie.SE3:
    """Re-normalise the quaternion: float32 compositions drift off the unit sphere, and
    jaxlie's inverse (a conjugate) is then wrong by |q|² — millimetres at 20 m."""
    q = T.wxyz_xyz[..., :4]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return jaxlie.SE3(jnp.concatenate([q, T.wxyz_xyz[..., 4:]], axis=-1))


def _finite_se3(T: jaxlie.SE3) -> Bool[Array, ""]:
    return jnp.all(jnp.isfinite(T.wxyz_xyz))


def _ba_ok(res: ba.BAResult) -> Bool[Array, ""]:
    good = (res.result == optx.RESULTS.successful) | (res.result == optx.RESULTS.nonlinear_max_steps_reached)
    return good & _finite_se3(res.poses) & jnp.all(jnp.isfinite(res.invdepth)) & jnp.isfinite(res.cost)


def _result_code(res: ba.BAResult) -> Int[Array, ""]:
    return jnp.asarray(res.result._value, jnp.int32)


def _take1(tree: PyTree[Array], k) -> PyTree[Array]:
    return jax.tree.map(lambda x: x[k], tree)


def _edge_coords(pipe: Pipeline, T_world_cam: jaxlie.SE3, invdepth, ii, jj, is_stereo):
    """Pixels of each edge's source keyframe reprojected into its target (1/8 px)."""
    cam = pipe.rig.cam
    h, w = invdepth.shape[1:]
    T_i = _take1(T_world_cam, ii)
    T_j = _take1(T_world_cam, jj)
    T_j_i = T_j.inverse() @ T_i
    T_st = jaxlie.SE3(jnp.broadcast_to(pipe.rig.T_right_left().wxyz_xyz, T_j_i.wxyz_xyz.shape))
    T = _se3_where(is_stereo[:, None], T_st, T_j_i)
    grid = pixel_grid(h, w, invdepth.dtype)
    uv, _ = jax.vmap(lambda Tk, d: reproject(cam, cam, Tk, grid, d))(T, invdepth[ii])
    return uv


def _flow_unit(cfg: FrontendConfig, w8: int) -> float:
    """Factor from 1/8-resolution pixels to the thresholds' unit (`flow_ref_width`)."""
    return cfg.flow_ref_width / (8.0 * w8) if cfg.flow_ref_width > 0 else 1.0


def _robust_weight(cfg: FrontendConfig, target, coords) -> Float[Array, "..."] | float:
    """Cauchy IRLS weight ``1 / (1 + (r / robust_px)²)`` of each target's distance r
    (1/8 px) from the coordinates the current poses induce; 1 when `robust_px` is 0.

    A source whose confidence does not flag its outliers (the classical one: a DIS match
    on the road can be consistent both ways and 14 px off) drags a least-squares pose
    by them: on a KITTI step of 1.2 m, 5 % such cells pulled the motion-only solution to
    0.72 m, where RANSAC-PnP on the same cells finds 1.14 m.
    """
    if cfg.robust_px <= 0:
        return 1.0
    r2 = jnp.sum((target - coords) ** 2, axis=-1)
    return 1.0 / (1.0 + r2 / cfg.robust_px**2)


def _frame_distance(pipe: Pipeline, buf: KeyframeBuffer, a, b) -> Float[Array, ""]:
    """DROID's keyframe distance: mean induced flow magnitude a↔b (1/8 px), both ways."""
    ii = jnp.stack([a, b])
    jj = jnp.stack([b, a])
    uv = _edge_coords(pipe, buf.T_world_cam, buf.invdepth, ii, jj, jnp.zeros(2, bool))
    h, w = buf.invdepth.shape[1:]
    grid = pixel_grid(h, w, uv.dtype)
    return jnp.linalg.norm(uv - grid[None], axis=-1).mean() * _flow_unit(pipe.cfg, w)


def _route_prior(pipe: Pipeline, params: MethodParams, route: grp.Route, align: grp.RouteAlignment, T: jaxlie.SE3, free, confidence, anchor=None):
    """The route prior on poses `T` (K,) (world ← camera) for a BA, and which are held by it.

    Each free pose is matched on the re-aligned `route` (:func:`jaxloc.grp.route_fix`,
    within the heading gate); its cross-track target is the foot point moved by the lane
    offset, its heading target the route tangent's. IRLS weights of the robust loss are
    taken at `T` (the chart centre of the solve); the information grows as
    `confidence` falls (:func:`jaxloc.grp.confidence_scale`). No prior where the gate
    says the car is off the route, where no route point matches or past its end.
    With `anchor` (a pose), pose 0 is the window's soft gauge: held to it, loosely
    across the track and in yaw where the route holds it, else tightly in all six.
    """
    rp = params.route_prior
    fix = jax.vmap(lambda p, h: grp.route_fix(rp, route, p, h))(ground_xy(T), ground_heading(T))
    right = ground_right(fix.heading)
    e_lat = (fix.lateral - align.offset) / rp.sigma_lateral_m
    info = grp.confidence_scale(rp, confidence, params.heuristics.confidence_low, params.heuristics.confidence_high)
    on = fix.found & ~fix.at_end & align.on_route & jnp.asarray(free) & (route.count >= 2)
    on = on & ~grp.off_route_heading(rp, fix)  # this pose is off the road now

    # the heading residual's robust weight reads only the error beyond what the bend
    # behind explains (the VO's turn drift is what the prior is there to take out)
    w_head = ba.robust_weight(grp.heading_excess(rp, fix), rp.robust_scale, pipe.prior.robust)
    # a pose whose heading disagrees with the route's is not on this road (yet): its
    # cross-track residual would pull it along its own track, so it is weighted by the
    # robust weight of the whole heading error too (a route shifted across a bend reads
    # as a heading error there, and would otherwise drag the window sideways)
    agree = ba.robust_weight(fix.heading_error / fix.heading_sigma, rp.robust_scale, pipe.prior.robust)

    def weight(w_irls, sigma):
        return jnp.where(on, jnp.sqrt(info * w_irls) / sigma, 0.0)

    tangent = ground_forward(fix.heading)
    held = jnp.array([1 / _HELD_M, 1 / _HELD_M, 1 / _HELD_M, 1 / _HELD_RAD, 1 / _HELD_RAD, 1 / _HELD_RAD], T.wxyz_xyz.dtype)
    w_anchor = None
    if anchor is not None:
        loose = held.at[0].set(1 / rp.anchor_sigma_lateral_m).at[4].set(1 / rp.anchor_sigma_yaw_rad)
        w_anchor = jnp.zeros((T.wxyz_xyz.shape[0], 6), held.dtype).at[0].set(jnp.where(on[0], loose, held))
        anchor = jaxlie.SE3(jnp.broadcast_to(anchor.wxyz_xyz, T.wxyz_xyz.shape))
    w_lat = agree * ba.robust_weight(e_lat, rp.robust_scale, pipe.prior.robust)
    prior = ba.make_route_prior(
        fix.foot + align.offset[..., None] * right, tangent, weight(w_lat, rp.sigma_lateral_m), weight(w_head, fix.heading_sigma),
        anchor, w_anchor,
    )  # fmt: skip
    return prior, on


def init_state(pipe: Pipeline, example: FrameData) -> State:
    """The state before the first frame (empty buffer, identity pose)."""
    h, w = example.gt_invdepth.shape
    feats = jax.eval_shape(pipe.source.features, example)
    feats = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), feats)
    buf = buffer_init(pipe.cfg.buffer_size, feats, h, w)
    I = jaxlie.SE3.identity()
    return State(
        buf=buf,
        edges=edge_store_init(pipe.ii.shape[0], h, w),
        T_world_cam=I,
        T_prev=I,
        t_frame=jnp.asarray(0.0, jnp.float32),
        t_fresh=jnp.asarray(0.0, jnp.float32),
        history=grp.history_init(I, jnp.asarray(0.0), size=HISTORY_SIZE),
        heur=heuristics.heuristics_init(jnp.asarray(0.0)),
        route_align=grp.alignment_init(pipe.prior.align_points, pipe.prior.align_spacing_m),
        n_frames=jnp.asarray(0, jnp.int32),
        n_keyframes=jnp.asarray(0, jnp.int32),
        held=jnp.asarray(False),
    )


def _edge_from_identity(pipe: Pipeline, buf: KeyframeBuffer, feats_i, feats_j, stereo: bool, n_iters: int | None = None):
    """One edge i → j (or i → right camera of i), ``n_iters`` (default `track_iters`)
    source updates from identity flow. Returns ``(grid (1, h, w, 2), first revision,
    last revision)``."""
    add = lambda x: x[None]  # noqa: E731
    with jax.named_scope("correlation"):
        edges = pipe.source.init_edges(
            jax.tree.map(add, feats_i), jax.tree.map(add, feats_j), jnp.full(1, stereo), jnp.zeros(1, jnp.int32)
        )
    h, w = buf.invdepth.shape[1:]
    grid = pixel_grid(h, w, buf.invdepth.dtype)[None]
    with jax.named_scope("update"):
        edges, first = pipe.source.update(edges, grid, grid)
        rev = first
        for _ in range((pipe.cfg.track_iters if n_iters is None else n_iters) - 1):
            edges, rev = pipe.source.update(edges, rev.target, rev.target)
    return grid, first, rev


def _mean_flow(rev, grid) -> Float[Array, ""]:
    # mean flow over the pixels the source has a correspondence for (all of them for the
    # learned operator, as DROID's motion filter; the oracle has none on sky/out of view)
    has = (rev.confidence > 0).astype(grid.dtype)
    return (jnp.linalg.norm(rev.target - grid, axis=-1) * has).sum() / jnp.maximum(has.sum(), 1.0)


def _track(pipe: Pipeline, params: MethodParams, route: grp.Route, state: State, feats, T_pred: jaxlie.SE3):
    """Motion filter + tracking of the frame against the newest keyframe.

    Tracking starts from the flow the constant-velocity prediction induces through the
    keyframe's depth, so the operator only revises the residual motion; `track_rounds`
    rounds of (`track_iters` updates, motion-only BA), each round restarting the updates
    from the flow induced by the last BA pose, as the keyframe window alternates (with
    `robust_px`, rounds after the first reweight by the residual). The motion filter's
    mean flow is, by `frontend.motion_filter`, DROID's first update at identity
    ("identity": one extra update), the tracked flow ("tracked") or the flow the tracked
    pose induces ("induced"). With the route prior `in_tracking`, the motion-only BA
    holds the frame to the re-aligned route too (its confidence: the first revision's).
    """
    cfg = pipe.cfg
    buf = state.buf
    k = last_slot(buf)
    one = jnp.zeros(1, jnp.int32)
    T_kf = _take1(buf.T_world_cam, k)
    h, w = buf.invdepth.shape[1:]
    grid0 = pixel_grid(h, w, buf.invdepth.dtype)

    def induced(T):
        uv, _ = reproject(pipe.rig.cam, pipe.rig.cam, T.inverse() @ T_kf, grid0, buf.invdepth[k])
        return jnp.where(jnp.isfinite(uv), uv, grid0)[None]

    add = lambda x: x[None]  # noqa: E731
    with jax.named_scope("correlation"):
        edges = pipe.source.init_edges(jax.tree.map(add, _take1(buf.feats, k)), jax.tree.map(add, feats), jnp.zeros(1, bool), one)
    inv = jnp.stack([buf.invdepth[k], buf.invdepth[k]])
    T_cur, first, ok_all = T_pred, None, jnp.asarray(True)
    coords = target = induced(T_pred)
    use_prior = pipe.prior.enabled and pipe.prior.in_tracking
    route_c = grp.aligned_route(route, state.route_align) if use_prior else None
    prior_on = jnp.asarray(False)
    for r in range(cfg.track_rounds):
        c1, tgt = coords, target
        for _ in range(cfg.track_iters):
            with jax.named_scope("update"):
                edges, rev = pipe.source.update(edges, c1, tgt)
            first = rev if first is None else first
            c1, tgt = rev.target, rev.target
        conf = rev.confidence
        if r > 0:  # IRLS: the last round's pose is the estimate the residuals are taken at
            conf = conf * _robust_weight(cfg, rev.target, coords)
        weight = jnp.repeat(conf[..., None], 2, axis=-1)
        poses = jaxlie.SE3(jnp.stack([T_kf.wxyz_xyz, T_cur.wxyz_xyz]))
        prior = None
        if use_prior:
            prior, on = _route_prior(pipe, params, route_c, state.route_align, poses, jnp.array([False, True]), first.confidence.mean())
            prior_on = on[1]
        with jax.named_scope("ba"):
            problem = ba.make_problem(
                poses, inv, pipe.rig.cam, pipe.rig.baseline, one, one + 1, jnp.zeros(1, bool), rev.target, weight,
                n_fixed=0, free=jnp.array([False, True]), min_invdepth=0.0, prior=prior,
            )  # fmt: skip
            res = ba.solve(problem, motion_only=True, max_steps=cfg.track_ba_steps + 1, rtol=_TOL, atol=_TOL)
        ok_r = _ba_ok(res)
        T_cur = _se3_where(ok_r, _unit(_take1(res.poses, 1)), T_cur)
        ok_all = ok_all & ok_r
        coords, target = induced(T_cur), rev.target
    grid = grid0[None]
    if cfg.motion_filter == "identity":
        _, mf, _ = _edge_from_identity(pipe, buf, _take1(buf.feats, k), feats, stereo=False, n_iters=1)
        flow_mag, confidence = _mean_flow(mf, grid), mf.confidence.mean()
    elif cfg.motion_filter == "induced":
        flow_mag = jnp.linalg.norm(coords - grid, axis=-1).mean()  # coords = induced(T_cur)
        confidence = first.confidence.mean()
    else:
        flow_mag, confidence = _mean_flow(rev, grid), first.confidence.mean()
    flow_mag = flow_mag * _flow_unit(cfg, w)
    jump = jnp.linalg.norm(T_cur.translation() - T_pred.translation())
    support = rev.confidence.mean()
    ok = ok_all & (buf.count > 0) & (jump < params.frontend.max_track_jump_m)
    ok = ok & (support >= params.frontend.min_track_support)
    T_track = _se3_where(ok, T_cur, T_pred)
    return T_track, flow_mag, confidence, ok, _result_code(res), prior_on & ok


def _stereo_invdepth(pipe: Pipeline, params: MethodParams, buf: KeyframeBuffer, feats) -> Float[Array, "h w"]:
    """Initial inverse depth of a new keyframe from its own stereo edge.

    For a rectified pair the right-camera target is ``u_r = u - fx·b·ρ`` exactly, so the
    source's stereo revision gives ρ in closed form; pixels with low confidence (or a
    disparity that is not positive) take the mean over the confident ones, or the
    previous keyframe's mean (the first keyframe: `initial_invdepth`).
    """
    grid, _, rev = _edge_from_identity(pipe, buf, feats, feats, stereo=True)
    cam = pipe.rig.cam
    disp = grid[0, ..., 0] - rev.target[0, ..., 0]
    rho = disp / (cam.fx * pipe.rig.baseline)
    good = (rev.confidence[0] > 0.5 * rev.confidence[0].max()) & (rho > 0) & (rho < 1.0 / 0.2)
    prev_inv = buf.invdepth[last_slot(buf)]
    fallback = jnp.where(buf.count > 0, prev_inv.mean(), params.frontend.initial_invdepth)
    n_good = good.sum()
    mean_good = jnp.where(n_good > 0, jnp.where(good, rho, 0.0).sum() / jnp.maximum(n_good, 1), fallback)
    return jnp.where(good, rho, mean_good)


def _keyframe(pipe: Pipeline, params: MethodParams, route: grp.Route, state: State, frame: FrameData, feats, T_track, index, culling, confidence):
    """Insert the frame as a keyframe and run the windowed update ⇄ BA iterations (with
    the route prior on the free keyframes when it is enabled; the route re-aligned
    online, anticipation read on it too)."""
    cfg = pipe.cfg
    buf = state.buf
    route_loaded = route
    if pipe.prior.enabled:
        route = grp.aligned_route(route, state.route_align)
    pred = grp.anticipate(params.grp, route, state.history, frame.t)
    use_pred = params.grp.enabled & (state.n_keyframes >= 1)
    if cfg.prediction_init == "turns":  # elsewhere the tracked pose (a measurement) starts BA
        use_pred = use_pred & pred.used_grp
    inv0 = _stereo_invdepth(pipe, params, buf, feats)
    if cfg.keyframe_init == "previous_keyframe":
        # DROID-SLAM's rule, the baseline the paper's GRP replaced: a new keyframe starts
        # at the last keyframe's pose with that keyframe's mean inverse depth (zero
        # motion); the stereo edge and BA then move it. The first keyframe has none.
        last = jnp.maximum(buf.count - 1, 0)
        have = buf.count >= 1
        T_track = _se3_where(have, _take1(buf.T_world_cam, last), T_track)
        inv0 = jnp.where(have, jnp.full_like(inv0, buf.invdepth[last].mean()), inv0)
    T_init = _unit(_se3_where(use_pred, pred.T_world_cam, T_track))
    buf, slot = buffer_insert(buf, T_init, inv0, feats, frame.t, index)

    ii, jj, st = pipe.ii, pipe.jj, pipe.is_stereo
    E, K = ii.shape[0], buf.size
    edge_on = buf.valid[ii] & buf.valid[jj]
    frame_i, frame_j = buf.frame[ii], buf.frame[jj]
    n_act = active_edge_count(K, cfg.edge_radius, cfg.stereo_edges, cfg.active_keyframes)
    if n_act < E:  # the other edges keep their stored revision
        kept, have = edge_store_lookup(state.edges, frame_i, frame_j)
        have = have & edge_on
        newest = jnp.maximum(ii, jj)
        recent = newest > slot - cfg.active_keyframes
        # edges without a revision first, then those touching the newest keyframes
        score = jnp.where(~have, 3 * K, jnp.where(recent, 2 * K, 0)) + newest
        _, act = jax.lax.top_k(jnp.where(edge_on, score, -1), n_act)
        is_act = jnp.zeros(E, bool).at[act].set(True)
        pick = lambda x: x[act]  # noqa: E731
    else:  # every edge: no gather, so the full update is bitwise the step it always was
        kept, have, is_act = None, jnp.zeros(E, bool), jnp.ones(E, bool)
        pick = lambda x: x  # noqa: E731
    ii_a, jj_a, st_a = pick(ii), pick(jj), pick(st)
    with jax.named_scope("correlation"):
        edges = pipe.source.init_edges(_take1(buf.feats, ii_a), _take1(buf.feats, jj_a), st_a, ii_a)
    free = buf.valid & (jnp.arange(K) > 0)  # gauge: the oldest keyframe in the window is held
    if pipe.prior.enabled:  # ... or anchored (the soft gauge, see _route_prior)
        free, anchor = buf.valid, _take1(buf.T_world_cam, 0)

    def revise(rev: EdgeRevision) -> EdgeRevision:
        """The active edges' revision among all E (the kept ones elsewhere)."""
        if kept is None:
            return rev
        conf = jnp.where(have[:, None, None], kept.confidence, 0.0)
        return EdgeRevision(kept.target.at[act].set(rev.target), conf.at[act].set(rev.confidence), kept.eta.at[act].set(rev.eta))

    def body(carry, _):
        T, inv, edges, target, _rev, _ok, _code, _cost, _on = carry
        coords1 = _edge_coords(pipe, T, inv, ii, jj, st)
        with jax.named_scope("update"):
            edges, rev_a = pipe.source.update(edges, pick(coords1), target)
        rev = revise(rev_a)
        w = rev.confidence * edge_on[:, None, None] * _robust_weight(cfg, rev.target, coords1)
        weight = jnp.repeat(w[..., None], 2, axis=-1)
        # per-keyframe damping: mean of the edges leaving each keyframe (DROID's GraphAgg)
        onehot = (ii[:, None] == jnp.arange(K)[None]).astype(w.dtype) * edge_on[:, None]
        eta_k = jnp.einsum("ek,ehw->khw", onehot, rev.eta) / jnp.maximum(onehot.sum(0), 1.0)[:, None, None]
        eta_k = jnp.where(buf.valid[:, None, None], eta_k, 1.0)
        prior, on = None, jnp.zeros(K, bool)
        if pipe.prior.enabled:
            prior, on = _route_prior(pipe, params, route, state.route_align, T, free, confidence, anchor)
        with jax.named_scope("ba"):
            problem = ba.make_problem(
                T, inv, pipe.rig.cam, pipe.rig.baseline, ii, jj, st, rev.target, weight, eta_k, n_fixed=0, pose_mask=buf.valid,
                free=free, prior=prior,
            )  # fmt: skip
            res = ba.solve(problem, max_steps=cfg.ba_steps + 1, rtol=_TOL, atol=_TOL)
        ok = _ba_ok(res)
        T = _se3_where(ok, _unit(res.poses), T)
        inv = jnp.where(ok, res.invdepth, inv)
        return (T, inv, edges, rev_a.target, rev, ok, _result_code(res), jnp.where(ok, res.cost, jnp.inf), on[slot]), None

    coords1 = _edge_coords(pipe, buf.T_world_cam, buf.invdepth, ii_a, jj_a, st_a)
    h, w = buf.invdepth.shape[1:]
    dt = buf.invdepth.dtype
    rev0 = EdgeRevision(jnp.zeros((E, h, w, 2), dt), jnp.zeros((E, h, w), dt), jnp.ones((E, h, w), dt))
    carry = (buf.T_world_cam, buf.invdepth, edges, coords1, rev0, jnp.asarray(True), jnp.asarray(0, jnp.int32), jnp.asarray(0.0), jnp.asarray(False))
    # unrolled, not a lax.scan: XLA:CPU runs convolutions inside a while loop 10-35x
    # slower than outside one (eval/bench_pipeline.py), and update_iters is small
    for _ in range(cfg.update_iters):
        carry, _ = body(carry, None)
    T, inv, _, _, rev, ok, code, cost, prior_on = carry
    stored = edge_on & (have | is_act)
    store = EdgeStore(rev.target, rev.confidence, rev.eta, jnp.where(stored, frame_i, -1), jnp.where(stored, frame_j, -1))
    buf = eqx.tree_at(lambda b: (b.T_world_cam, b.invdepth), buf, (T, inv))

    # (a) infeasible turn: replace by the prediction, cull the previous keyframe.
    T_kf = _take1(buf.T_world_cam, slot)
    T_prev_kf = _take1(buf.T_world_cam, jnp.maximum(slot - 1, 0))
    turn = heuristics.check_turn(params.heuristics, T_kf, T_prev_kf, pred.T_world_cam)
    replaced = turn.replaced & (buf.count >= 2) & (state.n_keyframes >= 2)
    T_kf = _unit(_se3_where(replaced, turn.T_world_cam, T_kf))
    buf = eqx.tree_at(lambda b: b.T_world_cam, buf, jaxlie.SE3(buf.T_world_cam.wxyz_xyz.at[slot].set(T_kf.wxyz_xyz)))
    # DROID's rule: the previous keyframe is redundant if it is close to its predecessor.
    d = _frame_distance(pipe, buf, jnp.maximum(slot - 2, 0), jnp.maximum(slot - 1, 0))
    redundant = (buf.count >= 3) & (d < params.frontend.cull_threshold) & culling
    cull = replaced | redundant
    buf = buffer_remove(buf, slot - 1, cull)
    history = grp.history_push(state.history, T_kf, frame.t, replace_last=replaced)
    align = state.route_align
    if pipe.prior.enabled:  # `route` here is the re-aligned one; the fit moves the loaded route
        align = grp.alignment_update(params.route_prior, route_loaded, state.route_align, T_kf)
    return Branch(buf, store, history, align, T_kf, pred.T_world_cam, pred.used_grp, replaced, cull, ok, code, cost, prior_on)


class Decision(eqx.Module):
    """The first half of a step: features, tracking and the keyframe decision."""

    feats: PyTree[Array]
    index: Int[Array, ""]
    T_pred: jaxlie.SE3
    bad: Bool[Array, ""]
    stalled: Bool[Array, ""]
    held: Bool[Array, ""]
    T_track: jaxlie.SE3
    flow_mag: Float[Array, ""]
    confidence: Float[Array, ""]
    track_ok: Bool[Array, ""]
    track_code: Int[Array, ""]
    track_prior_on: Bool[Array, ""]
    heur_new: heuristics.HeuristicsState
    dec: heuristics.KeyframeDecision
    is_kf: Bool[Array, ""]


def decide(pipe: Pipeline, params: MethodParams, route: grp.Route, state: State, frame: FrameData) -> Decision:
    """Encode, track against the newest keyframe and decide whether this is a keyframe."""
    with jax.named_scope("encoder"):
        feats = pipe.source.features(frame)
    # constant velocity between frames, its step bounded by the car's top speed: one bad
    # frame must not turn into a prediction running away at its speed
    dt = jnp.maximum(jnp.asarray(frame.t, state.t_frame.dtype) - state.t_frame, 0.0)
    max_step = params.grp.max_speed * dt
    vel = state.T_prev.inverse() @ state.T_world_cam
    v_t = vel.translation()
    v_n = jnp.linalg.norm(v_t)
    v_t = v_t * jnp.minimum(1.0, max_step / jnp.maximum(v_n, 1e-9))
    vel = jaxlie.SE3.from_rotation_and_translation(vel.rotation(), v_t)
    T_pred = _unit(state.T_world_cam @ vel)
    bad = (frame.left.std() < params.frontend.min_image_std) | (frame.right.std() < params.frontend.min_image_std)
    bad = bad | ~jnp.all(jnp.isfinite(frame.left)) | ~jnp.all(jnp.isfinite(frame.right))
    stalled = jnp.asarray(False)
    if frame.diff_prev is not None:  # a repeated frame while the motion model moves: a stall
        fp = params.frontend
        moving = jnp.minimum(v_n, max_step) > fp.stall_min_speed * dt
        recent = jnp.asarray(frame.t, state.t_fresh.dtype) - state.t_fresh <= fp.stall_max_s
        stalled = (frame.diff_prev < fp.stall_max_diff) & moving & recent & (state.n_frames > 0)
    bad = bad | stalled

    with jax.named_scope("tracking"):
        T_track, flow_mag, confidence, track_ok, track_code, track_prior_on = _track(pipe, params, route, state, feats, T_pred)
    step_len = jnp.linalg.norm(T_track.translation() - state.T_world_cam.translation())
    too_fast = (step_len > max_step) & (state.n_frames > 0)
    T_track = _se3_where(too_fast, T_pred, T_track)
    track_ok = track_ok & ~too_fast
    # At rest means: the tracked frame-to-frame speed and the keyframes' constant-
    # acceleration speed (extrapolated at most `max_gap_s` past the last keyframe — over
    # a long gap a deceleration would extrapolate to a standstill) are both low.
    speed_track = jnp.minimum(step_len, max_step) / jnp.maximum(dt, 1e-6)
    t_ca = jnp.minimum(frame.t, state.heur.t_last_keyframe + params.heuristics.max_gap_s)
    speed = jnp.maximum(grp.constant_acceleration_speed(params.grp, state.history, t_ca), jnp.where(dt > 0, speed_track, 0.0))
    # the rest hold (heuristic f): the images say the scene stands still; the frame
    # keeps the last pose, so the next prediction is zero motion and a creep cannot feed
    # itself. The tracked speed gates only the start of a hold (at speed a saturated
    # image change can read still); once held, the images alone release it, at a looser
    # ratio: a vehicle driving off beside a waiting car moved the tracker 0.14 m in one
    # frame on the rendered clear drive, against images that had not changed
    held = jnp.asarray(False)
    if frame.growth is not None:
        hp = params.heuristics
        start = (frame.growth <= hp.rest_max_growth) & (speed_track < hp.rest_hold_max_speed)
        held = hp.enabled & hp.use_rest_hold & (start | (state.held & (frame.growth <= hp.rest_release_growth)))
        held = held & (state.n_keyframes > 0) & ~bad & frame.present
    T_track = _se3_where(held, state.T_world_cam, T_track)
    speed = jnp.where(held, 0.0, speed)
    heur_new, dec = heuristics.keyframe_step(params.heuristics, state.heur, confidence, flow_mag, frame.t, speed)
    # a held frame adds no keyframe, so the max-gap clock does not restart there
    heur_new = heuristics.HeuristicsState(heur_new.mode, jnp.where(held, state.heur.t_last_keyframe, heur_new.t_last_keyframe))
    first = state.n_keyframes == 0
    is_kf = (dec.is_keyframe | first) & ~bad & ~held & frame.present
    return Decision(
        feats, state.n_frames, T_pred, bad, stalled, held, T_track, flow_mag, confidence, track_ok, track_code,
        track_prior_on & ~too_fast & ~held, heur_new, dec, is_kf,
    )  # fmt: skip


class Branch(eqx.Module):
    """The second half of a step, keyframe or not: the window's new contents and the
    frame's pose and flags (see :class:`FrameOutput` for the flags)."""

    buf: KeyframeBuffer
    edges: EdgeStore
    history: grp.KeyframeHistory
    route_align: grp.RouteAlignment
    T_world_cam: jaxlie.SE3
    T_predicted: jaxlie.SE3
    used_grp: Bool[Array, ""]
    replaced: Bool[Array, ""]
    culled: Bool[Array, ""]
    ok: Bool[Array, ""]
    code: Int[Array, ""]
    cost: Float[Array, ""]
    prior_on: Bool[Array, ""]


def keyframe_branch(pipe: Pipeline, params: MethodParams, route: grp.Route, state: State, frame: FrameData, d: Decision) -> Branch:
    """The keyframe half: the frame's features completed (``keyframe_features``), then
    insert, update ⇄ BA over the window, turn check, culling."""
    with jax.named_scope("encoder"):  # the names label the parts in eval/bench_pipeline.py --profile
        feats = pipe.source.keyframe_features(frame, d.feats)
    with jax.named_scope("keyframe"):
        return _keyframe(pipe, params, route, state, frame, feats, d.T_track, d.index, d.dec.culling_enabled, d.confidence)


def tracking_branch(pipe: Pipeline, params: MethodParams, route: grp.Route, state: State, frame: FrameData, d: Decision) -> Branch:
    """The non-keyframe half: the tracked pose, the buffer unchanged."""
    f = jnp.asarray(False)
    return Branch(state.buf, state.edges, state.history, state.route_align, d.T_track, d.T_pred, f, f, f, d.track_ok, d.track_code,
                  jnp.zeros((), d.flow_mag.dtype), d.track_prior_on)  # fmt: skip


def finish(state: State, frame: FrameData, d: Decision, branch: Branch) -> tuple[State, FrameOutput]:
    """Assemble the new state and the frame's output from either branch's result."""
    b = branch
    buf, history, align, T_new, T_predicted = b.buf, b.history, b.route_align, b.T_world_cam, b.T_predicted
    used_grp, replaced, culled, ok, code, cost, prior_on = b.used_grp, b.replaced, b.culled, b.ok, b.code, b.cost, b.prior_on
    bad, is_kf, dec = d.bad, d.is_kf, d.dec
    T_new = _se3_where(bad | ~_finite_se3(T_new), d.T_pred, T_new)
    T_new = _se3_where(_finite_se3(T_new), T_new, state.T_world_cam)
    heur = heuristics.mark_keyframe(d.heur_new, frame.t, is_kf)
    heur = jax.tree.map(lambda a, b: jnp.where(frame.present & ~bad, a, b), heur, state.heur)

    new_state = State(
        buf=buf,
        edges=b.edges,
        T_world_cam=T_new,
        T_prev=state.T_world_cam,
        t_frame=jnp.asarray(frame.t, state.t_frame.dtype),
        t_fresh=jnp.where(d.stalled, state.t_fresh, jnp.asarray(frame.t, state.t_fresh.dtype)),
        history=history,
        heur=heur,
        route_align=align,
        n_frames=state.n_frames + 1,
        n_keyframes=state.n_keyframes + is_kf.astype(jnp.int32),
        held=jnp.where(bad, state.held, d.held),
    )
    new_state = jax.tree.map(lambda a, b: jnp.where(frame.present, a, b), new_state, state)
    out = FrameOutput(
        T_world_cam=T_new.wxyz_xyz,
        T_predicted=T_predicted.wxyz_xyz,
        is_keyframe=is_kf,
        confidence=d.confidence,
        flow=d.flow_mag,
        threshold=dec.threshold,
        mode=jnp.asarray(dec.mode, jnp.int32),
        used_grp=used_grp & is_kf,
        replaced=replaced & is_kf,
        culled=culled & is_kf,
        forced=dec.forced & is_kf,
        bad_frame=bad,
        stalled=d.stalled,
        held=d.held,
        prior_on=prior_on & ~bad,
        on_route=align.on_route,
        route_lateral=align.residual,
        ba_ok=ok & ~bad,
        ba_result=code,
        ba_cost=cost,
        n_buffer=buf.count,
        present=frame.present,
    )
    return new_state, out


def step(pipe: Pipeline, params: MethodParams, route: grp.Route, state: State, frame: FrameData) -> tuple[State, FrameOutput]:
    """Advance the VO by one frame (pure; see the module docstring).

    ``decide`` → ``lax.cond(is_kf, keyframe_branch, tracking_branch)`` → ``finish``; the
    CPU driver runs the same three pieces with the branch chosen on the host (see
    :func:`jaxloc.slam.resolve_driver`).
    """
    d = decide(pipe, params, route, state, frame)
    branch = jax.lax.cond(
        d.is_kf,
        lambda _: keyframe_branch(pipe, params, route, state, frame, d),
        lambda _: tracking_branch(pipe, params, route, state, frame, d),
        None,
    )
    return finish(state, frame, d, branch)
