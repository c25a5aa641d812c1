"""Heuristic (a): infeasible turns between consecutive keyframes.

A car cannot turn by more than ~40° between two keyframes (≤ 0.25 s apart with the
max-gap rule); such a keyframe pose is a tracking failure (rain streaks, wipers). It is
replaced by the anticipated pose and the previous keyframe is culled.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, Bool, Float

from jaxloc.geometry import ground_heading, wrap_angle
from jaxloc.heuristics._config import HeuristicsParams

__all__ = ["TurnCheck", "check_turn", "turn_angle"]


class TurnCheck(eqx.Module):
    """**Fields:** `T_world_cam` (the keyframe pose to keep), `turn_angle` () heading change
    (rad, wrapped, positive = right), `replaced` (), `cull_previous` ()."""

    T_world_cam: jaxlie.SE3
    turn_angle: Float[Array, ""]
    replaced: Bool[Array, ""]
    cull_previous: Bool[Array, ""]


def turn_angle(T_world_cam_prev: jaxlie.SE3, T_world_cam_new: jaxlie.SE3) -> Float[Array, "*batch"]:
    """Ground-heading change (rad, wrapped to [-π, π)) from the previous to the new keyframe."""
    return wrap_angle(ground_heading(T_world_cam_new) - ground_heading(T_world_cam_prev))


def check_turn(
    params: HeuristicsParams,
    T_world_cam_new: jaxlie.SE3,
    T_world_cam_prev: jaxlie.SE3,
    T_world_cam_pred: jaxlie.SE3,
) -> TurnCheck:
    """Replace `T_world_cam_new` by the prediction when its turn exceeds `turn_angle_rad`."""
    a = turn_angle(T_world_cam_prev, T_world_cam_new)
    bad = params.enabled & params.use_turn_check & (jnp.abs(a) > params.turn_angle_rad)
    T = jax.tree.map(lambda p, n: jnp.where(bad, p, n), T_world_cam_pred, T_world_cam_new)
    return TurnCheck(T_world_cam=T, turn_angle=a, replaced=bad, cull_previous=bad)
