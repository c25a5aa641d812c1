"""Anticipation: the next keyframe's pose read along the route (GRP), or the motion model.

Paper §III: at each keyframe the pose is matched on the route, a constant-acceleration
model gives the speed, distance = speed × dt, and the pose is read along the route from
the match. Where the Menger curvature of the last three keyframe positions exceeds 0.05
(1/m) the GRP prediction initialises the next keyframe's pose in BA, otherwise a
constant-velocity model does. CGRP halves the predicted displacement from the previous
keyframe pose.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, ArrayLike, Bool, Float

from jaxloc.geometry import ground_heading, ground_right, ground_xy, se3_interpolate
from jaxloc.grp._config import GrpParams
from jaxloc.grp._history import KeyframeHistory, history_last
from jaxloc.grp._match import RouteMatch, match_route
from jaxloc.grp._motion import constant_acceleration_speed, constant_velocity, history_curvature, path_distance
from jaxloc.grp._route import Route, route_at

__all__ = ["Prediction", "anticipate", "anticipate_frames", "pose_on_ground", "select_pose"]


class Prediction(eqx.Module):
    """The anticipated pose of the next keyframe (or frame).

    **Fields:**

    - `T_world_cam`: the pose to initialise BA with (GRP or motion model, CGRP applied).
    - `T_world_cam_grp`: the route prediction (after CGRP scaling when enabled).
    - `T_world_cam_motion`: the constant-velocity prediction.
    - `used_grp`: () True when `T_world_cam` is the GRP prediction.
    - `curvature`: () Menger curvature (1/m) of the last three keyframes.
    - `speed`: () constant-acceleration speed (m/s) at the query time.
    - `distance`: () distance (m) travelled from the last keyframe to the query time.
    - `match`: the :class:`RouteMatch` of the last keyframe.
    """

    T_world_cam: jaxlie.SE3
    T_world_cam_grp: jaxlie.SE3
    T_world_cam_motion: jaxlie.SE3
    used_grp: Bool[Array, ""]
    curvature: Float[Array, ""]
    speed: Float[Array, ""]
    distance: Float[Array, ""]
    match: RouteMatch


def select_pose(flag: Bool[ArrayLike, ""], T_a: jaxlie.SE3, T_b: jaxlie.SE3) -> jaxlie.SE3:
    """`T_a` where `flag` else `T_b` (elementwise, jittable)."""
    return jax.tree.map(lambda a, b: jnp.where(flag, a, b), T_a, T_b)


def pose_on_ground(
    T_world_cam: jaxlie.SE3, xy: Float[ArrayLike, "2"], heading: Float[ArrayLike, ""]
) -> jaxlie.SE3:
    """`T_world_cam` moved to ground position `xy` ``(x, z)`` (m) with ground `heading` (rad).

    Height (world y), pitch and roll are kept: the rotation is re-yawed about world y,
    ``R' = R_y(ψ') R_y(−ψ) R``.
    """
    R = T_world_cam.rotation()
    psi = ground_heading(T_world_cam)
    R_new = jaxlie.SO3.from_y_radians(jnp.asarray(heading, psi.dtype)) @ jaxlie.SO3.from_y_radians(-psi) @ R
    t = T_world_cam.translation()
    xy = jnp.asarray(xy, t.dtype)
    return jaxlie.SE3.from_rotation_and_translation(R_new, jnp.stack([xy[0], t[1], xy[1]]))


def anticipate(
    params: GrpParams, route: Route, history: KeyframeHistory, t_query: Float[ArrayLike, ""]
) -> Prediction:
    """Predict the camera pose at time `t_query` (s) from the keyframe history and the route.

    The last keyframe is matched on the route (:func:`match_route`); the distance ``d``
    to travel comes from the constant-acceleration speed; the route is read at arc
    length ``s_match + d`` (with `keep_lateral_offset`: ``s_match + d / (1 − κ·n)``, the
    arc-length ratio of the offset curve at lateral offset n, and the position shifted
    by n along the route normal, so a route a few metres off the lane does not pull the
    prediction sideways). The GRP pose keeps the last keyframe's height, pitch and roll
    and takes position and heading on the ground plane from the route. It is used when
    GRP is enabled, the route is valid and the curvature of the last three keyframes
    exceeds `curvature_threshold`; otherwise the constant-velocity model predicts.
    """
    T_last, _ = history_last(history, 0)
    p_last = ground_xy(T_last)
    psi_last = ground_heading(T_last)
    match = match_route(params, route, p_last, psi_last)

    distance = path_distance(params, history, t_query)
    speed = constant_acceleration_speed(params, history, t_query)

    _, _, kappa_m = route_at(route, match.s)
    n = jnp.where(params.keep_lateral_offset, match.lateral, 0.0)
    ratio = jnp.clip(1.0 - kappa_m * n, 0.5, 2.0)
    s_target = match.s + distance / ratio
    xy_r, psi_r, _ = route_at(route, s_target)
    normal = ground_right(psi_r)
    T_grp = pose_on_ground(T_last, xy_r + n * normal, psi_r)
    T_grp = select_pose(params.conservative, se3_interpolate(T_last, T_grp, params.cgrp_factor), T_grp)

    T_cv = constant_velocity(params, history, t_query)
    curvature = history_curvature(history, params.curvature_baseline_m)
    jump = jnp.sqrt(jnp.sum((ground_xy(T_grp) - p_last) ** 2) + 1e-12)
    reachable = jump <= distance + params.max_route_jump_m
    used = params.enabled & (route.count >= 2) & (curvature > params.curvature_threshold) & reachable
    return Prediction(
        T_world_cam=select_pose(used, T_grp, T_cv),
        T_world_cam_grp=T_grp,
        T_world_cam_motion=T_cv,
        used_grp=used,
        curvature=curvature,
        speed=speed,
        distance=distance,
        match=match,
    )


def anticipate_frames(
    params: GrpParams, route: Route, history: KeyframeHistory, t_query: Float[ArrayLike, " F"]
) -> Prediction:
    """:func:`anticipate` for several future times (F,) (s): the next frames' poses along the route."""
    return jax.vmap(lambda t: anticipate(params, route, history, t))(jnp.asarray(t_query))
