"""Confidence-scaled keyframe threshold, low-confidence mode (hysteresis), rest, max gap.

Paper §III (heuristics): the keyframe filter threshold follows the frame's mean
confidence; very low confidence (heavy rain, glare) switches to a mode that adds as few
keyframes as possible and keeps the ones there (no culling) until the confidence has
clearly recovered; a vehicle at rest adds none; a keyframe is forced after 0.25 s.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from jaxloc.heuristics._config import HeuristicsParams

__all__ = [
    "NORMAL",
    "LOW_CONFIDENCE",
    "HeuristicsState",
    "KeyframeDecision",
    "heuristics_init",
    "confidence_threshold",
    "update_mode",
    "keyframe_step",
    "mark_keyframe",
]

NORMAL = 0
LOW_CONFIDENCE = 1


class HeuristicsState(eqx.Module):
    """**Fields:** `mode` () NORMAL (0) or LOW_CONFIDENCE (1); `t_last_keyframe` () (s)."""

    mode: Int[Array, ""]
    t_last_keyframe: Float[Array, ""]


class KeyframeDecision(eqx.Module):
    """One frame's keyframe decision (all scalars).

    **Fields:** `is_keyframe`; `forced` (by the max-gap rule); `threshold` (px, the mean
    flow a keyframe needs); `mode` (after this frame's confidence); `at_rest`;
    `minimised` (keyframing minimised: low confidence or at rest); `culling_enabled`.
    """

    is_keyframe: Bool[Array, ""]
    forced: Bool[Array, ""]
    threshold: Float[Array, ""]
    mode: Int[Array, ""]
    at_rest: Bool[Array, ""]
    minimised: Bool[Array, ""]
    culling_enabled: Bool[Array, ""]


def heuristics_init(t0: Float[ArrayLike, ""]) -> HeuristicsState:
    """State after the first frame (a keyframe at `t0`, s), normal mode."""
    t0 = jnp.asarray(t0)
    return HeuristicsState(jnp.asarray(NORMAL, jnp.int32), t0.astype(jnp.result_type(t0, jnp.float32)))


def confidence_threshold(params: HeuristicsParams, confidence: Float[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
    """Heuristic (b): mean confidence linearly mapped from [c_low, c_high] to [thr_low, thr_high] (px), clipped."""
    c = jnp.asarray(confidence)
    u = jnp.clip((c - params.confidence_low) / (params.confidence_high - params.confidence_low), 0.0, 1.0)
    return params.threshold_low + u * (params.threshold_high - params.threshold_low)


def update_mode(params: HeuristicsParams, mode: Int[ArrayLike, ""], confidence: Float[ArrayLike, ""]) -> Int[Array, ""]:
    """Heuristic (c) with hysteresis: enter LOW_CONFIDENCE below c_low, leave above c_high."""
    c = jnp.asarray(confidence)
    on = params.enabled & params.use_low_confidence_mode
    new = jnp.where(c < params.confidence_low, LOW_CONFIDENCE, jnp.where(c > params.confidence_high, NORMAL, mode))
    return jnp.where(on, new, NORMAL).astype(jnp.int32)


def keyframe_step(
    params: HeuristicsParams,
    state: HeuristicsState,
    confidence: Float[ArrayLike, ""],
    mean_flow: Float[ArrayLike, ""],
    t: Float[ArrayLike, ""],
    speed: Float[ArrayLike, ""],
) -> tuple[HeuristicsState, KeyframeDecision]:
    """Decide whether the frame at time `t` (s) becomes a keyframe.

    - `confidence`: the frame's mean confidence (the update operator's weights, 0..1).
    - `mean_flow`: the motion filter's mean flow magnitude to the last keyframe (px).
    - `speed`: vehicle speed (m/s), e.g. :func:`jaxloc.grp.constant_acceleration_speed`.

    A keyframe is taken when ``mean_flow > threshold`` or the max-gap rule forces one.
    The returned state records `t` as the last keyframe time when one is taken; call
    :func:`mark_keyframe` if the pipeline adds a keyframe for another reason.
    """
    dtype = state.t_last_keyframe.dtype
    t = jnp.asarray(t, dtype)
    mode = update_mode(params, state.mode, confidence)
    low = mode == LOW_CONFIDENCE
    at_rest = params.enabled & params.use_rest & (jnp.asarray(speed) < params.rest_speed)
    minimised = low | at_rest
    scaled = params.enabled & params.use_confidence_threshold
    thr = jnp.where(scaled, confidence_threshold(params, confidence), params.fixed_threshold)
    thr = jnp.where(minimised, params.minimised_threshold, thr)
    gap = jnp.where(low, params.low_confidence_max_gap_s, jnp.where(at_rest, params.rest_max_gap_s, params.max_gap_s))
    # 1 µs slack: 0.25 s at 20 Hz must trigger despite rounding of the timestamps
    forced = params.enabled & params.use_max_gap & (t - state.t_last_keyframe >= gap - 1e-6)
    by_flow = jnp.asarray(mean_flow) > thr
    is_kf = by_flow | forced
    decision = KeyframeDecision(
        is_keyframe=is_kf,
        forced=forced & ~by_flow,
        threshold=thr.astype(dtype),
        mode=mode,
        at_rest=at_rest,
        minimised=minimised,
        culling_enabled=~low,
    )
    return HeuristicsState(mode, jnp.where(is_kf, t, state.t_last_keyframe)), decision


def mark_keyframe(state: HeuristicsState, t: Float[ArrayLike, ""], is_keyframe: Bool[ArrayLike, ""] = True) -> HeuristicsState:
    """Record a keyframe at `t` (s) taken outside :func:`keyframe_step`."""
    t = jnp.asarray(t, state.t_last_keyframe.dtype)
    return HeuristicsState(state.mode, jnp.where(is_keyframe, t, state.t_last_keyframe))
