"""Global reference path (GRP): route I/O, projection, alignment, matching, anticipation.

Host side, once per run (NumPy/pyproj, raises :class:`jaxloc.errors.JaxlocError`)::

    cfg = GrpConfig()                                     # the `grp:` config section
    loaded = load_route_for_sequence(route_path, start, cfg, fallback=args.route_fallback)
    # start: meta.json's start_latlon as (lat, lon), else the start pose T_world_cam0
    # (SE3; world = first left camera => identity), else None. None returned = MDS
    # (only with fallback=True, for a route starting > max_start_distance_m away).
    # Without start_latlon the route's first point is taken as the vehicle start (the
    # alignment translates it onto the start pose) and no distance check is possible.
    route = loaded.route if loaded is not None else empty_route()   # a scan constant
    geo = loaded.geo          # host-side: geo.world_to_latlon(xz) for trajectory.geojson
    params = cfg.to_params()  # arrays; stack several to vmap over configs

In the scanned step (pure, jittable; no jit inside)::

    # state carries `history: KeyframeHistory` (history_init(T_world_cam0, t0) at frame 0)
    # 1. when a new keyframe is created at time t_frame, initialise its BA pose with
    pred = anticipate(params, route, state.history, t_frame)
    T_init = pred.T_world_cam            # GRP or constant-velocity (CGRP applied)
    # ... BA ... -> T_kf; then heuristics.check_turn(hparams, T_kf, T_prev_kf, pred.T_world_cam)
    # 2. after the keyframe's pose is final (replaced or not):
    history = history_push(state.history, T_kf_final, t_frame, replace_last=turn.cull_previous)
    # FrameOutput: predicted pose = pred.T_world_cam, GRP vs motion model = pred.used_grp,
    # also useful: pred.match.widened, pred.curvature, pred.speed.
    # Vehicle speed for the rest heuristic: constant_acceleration_speed(params, history, t_frame).

``anticipate_frames`` reads several future times at once (the next frames' poses).
All ground quantities are world ``(x, z)`` (m) and headings from +z toward +x (rad).
"""

from jaxloc.grp._align import (
    GroundAlignment as GroundAlignment,
    align_route as align_route,
    initial_heading as initial_heading,
    rotate_ground as rotate_ground,
)
from jaxloc.grp._anticipate import (
    Prediction as Prediction,
    anticipate as anticipate,
    anticipate_frames as anticipate_frames,
    pose_on_ground as pose_on_ground,
    select_pose as select_pose,
)
from jaxloc.grp._config import GrpConfig as GrpConfig, GrpParams as GrpParams
from jaxloc.grp._history import (
    KeyframeHistory as KeyframeHistory,
    history_init as history_init,
    history_last as history_last,
    history_push as history_push,
)
from jaxloc.grp._load import (
    LoadedRoute as LoadedRoute,
    RouteGeo as RouteGeo,
    check_route_start as check_route_start,
    empty_route as empty_route,
    load_route as load_route,
    load_route_for_sequence as load_route_for_sequence,
)
from jaxloc.grp._match import RouteMatch as RouteMatch, match_route as match_route
from jaxloc.grp._motion import (
    constant_acceleration_speed as constant_acceleration_speed,
    constant_velocity as constant_velocity,
    history_curvature as history_curvature,
    path_distance as path_distance,
)
from jaxloc.grp._online import (
    RouteAlignment as RouteAlignment,
    RouteFix as RouteFix,
    RoutePriorConfig as RoutePriorConfig,
    RoutePriorParams as RoutePriorParams,
    aligned_route as aligned_route,
    alignment_init as alignment_init,
    alignment_update as alignment_update,
    confidence_scale as confidence_scale,
    heading_excess as heading_excess,
    off_route_heading as off_route_heading,
    route_fix as route_fix,
)
from jaxloc.grp._projection import LocalProjection as LocalProjection, geodesic_distance_m as geodesic_distance_m
from jaxloc.grp._readers import decode_polyline as decode_polyline, read_route_latlon as read_route_latlon
from jaxloc.grp._route import (
    Route as Route,
    densify as densify,
    drop_zigzags as drop_zigzags,
    prepare_route as prepare_route,
    route_at as route_at,
    route_headings as route_headings,
    smooth as smooth,
)
