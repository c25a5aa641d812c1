"""Keyframe heuristics of the paper: confidence-scaled threshold, low-confidence mode
with hysteresis, rest, max keyframe gap, infeasible-turn replacement.

How the scanned step calls them (pure, jittable; `hparams = HeuristicsConfig().to_params()`,
the state carries `heur: HeuristicsState`, `heuristics_init(t0)` at frame 0)::

    speed = jaxloc.grp.constant_acceleration_speed(gparams, state.history, frame.t)
    heur, dec = keyframe_step(hparams, state.heur, mean_confidence, mean_flow_px, frame.t, speed)
    # dec.is_keyframe: add a keyframe (dec.forced: by the 0.25 s rule)
    # dec.culling_enabled: False in low-confidence mode -> skip redundant-keyframe culling
    # if the pipeline adds a keyframe for another reason: heur = mark_keyframe(heur, frame.t, flag)
    # after BA of a new keyframe:
    turn = check_turn(hparams, T_kf_ba, T_prev_kf, pred.T_world_cam)
    # turn.T_world_cam: the pose to keep (the prediction when turn.replaced);
    # turn.cull_previous: drop the previous keyframe from the buffer (and
    # history_push(..., replace_last=turn.cull_previous)).
    # FrameOutput: mode = dec.mode (0 NORMAL, 1 LOW_CONFIDENCE), threshold = dec.threshold,
    # replaced = turn.replaced (False on non-keyframes).

`mean_confidence` is the frame's mean confidence weight (0..1) and `mean_flow_px` the
motion filter's mean flow magnitude (px) against the last keyframe.
"""

from jaxloc.heuristics._config import HeuristicsConfig as HeuristicsConfig, HeuristicsParams as HeuristicsParams
from jaxloc.heuristics._keyframe import (
    LOW_CONFIDENCE as LOW_CONFIDENCE,
    NORMAL as NORMAL,
    HeuristicsState as HeuristicsState,
    KeyframeDecision as KeyframeDecision,
    confidence_threshold as confidence_threshold,
    heuristics_init as heuristics_init,
    keyframe_step as keyframe_step,
    mark_keyframe as mark_keyframe,
    update_mode as update_mode,
)
from jaxloc.heuristics._turn import TurnCheck as TurnCheck, check_turn as check_turn, turn_angle as turn_angle
