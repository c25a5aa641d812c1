"""Configuration of the keyframe heuristics (the ``heuristics:`` YAML section)."""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from jaxloc.config import build_params, param_field, static_field

__all__ = ["HeuristicsConfig", "HeuristicsParams"]


class HeuristicsParams(eqx.Module):
    """Array-valued heuristics parameters (scalars; stack them to vmap over configs).

    Switches (bool arrays): `enabled` (master; False = MDS: fixed threshold, no modes),
    `use_confidence_threshold` (b), `use_low_confidence_mode` (c), `use_rest` (d),
    `use_max_gap` (e), `use_turn_check` (a), `use_rest_hold` (f). Numbers: see
    :class:`HeuristicsConfig` (angles here in radians).
    """

    enabled: Bool[Array, ""]
    use_confidence_threshold: Bool[Array, ""]
    use_low_confidence_mode: Bool[Array, ""]
    use_rest: Bool[Array, ""]
    use_max_gap: Bool[Array, ""]
    use_turn_check: Bool[Array, ""]
    fixed_threshold: Float[Array, ""]
    turn_angle_rad: Float[Array, ""]
    confidence_low: Float[Array, ""]
    confidence_high: Float[Array, ""]
    threshold_low: Float[Array, ""]
    threshold_high: Float[Array, ""]
    minimised_threshold: Float[Array, ""]
    rest_speed: Float[Array, ""]
    max_gap_s: Float[Array, ""]
    low_confidence_max_gap_s: Float[Array, ""]
    rest_max_gap_s: Float[Array, ""]
    use_rest_hold: Bool[Array, ""]
    rest_max_growth: Float[Array, ""]
    rest_release_growth: Float[Array, ""]
    rest_hold_max_speed: Float[Array, ""]


@dataclasses.dataclass(frozen=True)
class HeuristicsConfig:
    """The ``heuristics:`` config section (every field but `rest_image_gap` is scanned:
    role ``"param"``).

    - (a) `turn_angle_deg`: a new keyframe whose heading differs from the previous
      keyframe's by more than this (deg) is infeasible for a car: it is replaced by the
      prediction and the previous keyframe culled.
    - (b) the keyframe threshold (mean flow, px) is the linear map of the frame's mean
      confidence from [`confidence_low`, `confidence_high`] to [`threshold_low`,
      `threshold_high`], clipped. `fixed_threshold` is used when (b) is off (MDS).
    - (c) below `confidence_low` the low-confidence mode starts: keyframing minimised
      (`minimised_threshold`, forced keyframes only every `low_confidence_max_gap_s`)
      and culling disabled, until the confidence rises above `confidence_high`.
    - (d) at rest (speed below `rest_speed`, m/s) keyframing is minimised the same way
      (forced gap `rest_max_gap_s`; ``.inf`` disables it).
    - (e) a keyframe is forced when `max_gap_s` (s) have passed since the last.
    - (f) `use_rest_hold` (off in the paper's methods): where the images say the car
      stands still, the frame keeps the previous frame's pose and adds no keyframe, so
      the constant-velocity prediction cannot feed a creeping estimate back into
      tracking. The test reads the images, not the VO (whose creep is the problem):
      the change from the frame `rest_image_gap` frames back against the change from
      the previous one (the lower quartile of the absolute differences over the
      strongest-gradient fifth of the pixels; a static field: the host computes it,
      :func:`jaxloc.slam.image_growth`). A static scene under per-frame noise, rain
      streaks or flicker changes as much over one frame as over many (ratio ~1); a
      moving camera's change grows with the gap (for sub-pixel motion in proportion to
      it). A hold starts when the ratio is at most `rest_max_growth` on both cameras
      and the tracked speed is below `rest_hold_max_speed` (m/s), and lasts while the
      ratio stays at most `rest_release_growth` (below `rest_max_growth`: only while
      the start's conditions hold). Measured at 96×320, 8 frames back:
      over the rendered drives' stops the ratio is at most 1.3 on 64–93 % of the
      frames (64 % where a vehicle beside the waiting car drives off, and at most 1.6
      on 91 %: `eval/diagnose_rest.py`); moving
      at 1 m/s or more it is above 1.3 on every frame of the five drives; on real
      KITTI video at 4–10 m/s a saturated change reads at most 1.6 on 10 % of the
      frames — hence the speed gate on the start.
    """

    enabled: bool = param_field(True)
    use_confidence_threshold: bool = param_field(True)
    use_low_confidence_mode: bool = param_field(True)
    use_rest: bool = param_field(True)
    use_max_gap: bool = param_field(True)
    use_turn_check: bool = param_field(True)
    fixed_threshold: float = param_field(2.4)
    turn_angle_deg: float = param_field(40.0, name="turn_angle_rad", convert=math.radians)
    confidence_low: float = param_field(0.04)
    confidence_high: float = param_field(0.1)
    threshold_low: float = param_field(1.8)
    threshold_high: float = param_field(2.4)
    minimised_threshold: float = param_field(8.0)
    rest_speed: float = param_field(0.3)
    max_gap_s: float = param_field(0.25)
    low_confidence_max_gap_s: float = param_field(1.0)
    rest_max_gap_s: float = param_field(1.0)
    use_rest_hold: bool = param_field(False)
    rest_max_growth: float = param_field(1.3)
    rest_release_growth: float = param_field(1.6)
    rest_hold_max_speed: float = param_field(2.0)
    rest_image_gap: int = static_field(8)

    def __post_init__(self):
        if not self.confidence_low < self.confidence_high:
            raise ValueError(f"need confidence_low < confidence_high, got {self.confidence_low}, {self.confidence_high}")
        if not 0.0 < self.turn_angle_deg <= 180.0:
            raise ValueError(f"turn_angle_deg must be in (0, 180], got {self.turn_angle_deg}")
        for name in ("max_gap_s", "low_confidence_max_gap_s", "rest_max_gap_s", "fixed_threshold", "minimised_threshold"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("rest_speed", "rest_max_growth", "rest_release_growth", "rest_hold_max_speed"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.rest_image_gap >= 2:
            raise ValueError(f"rest_image_gap must be >= 2 frames, got {self.rest_image_gap}")

    def to_params(self, dtype=jnp.float32) -> HeuristicsParams:
        """Every field as an array (the turn angle in radians)."""
        return build_params(self, HeuristicsParams, dtype)
