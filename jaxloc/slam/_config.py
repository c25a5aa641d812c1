"""Method configuration: the four methods of the paper are four YAML files of this shape.

``configs/mds.yaml`` (MDS), ``mds_grp.yaml`` (+GRP), ``mds_grp_h.yaml`` (+GRP+H) and
``mds_cgrp_h.yaml`` (+CGRP+H) differ only in the ``grp:`` and ``heuristics:`` switches;
the scanned step reads them as array flags, so there is one code path.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Literal

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from jaxloc.classical import ClassicalConfig
from jaxloc.config import build_params, label_field, load_config, param_field, static_field
from jaxloc.grp import GrpConfig, GrpParams, RoutePriorConfig, RoutePriorParams
from jaxloc.heuristics import HeuristicsConfig, HeuristicsParams

__all__ = ["FrontendConfig", "FrontendParams", "MethodConfig", "MethodParams", "load_method_config"]


class FrontendParams(eqx.Module):
    """Array-valued frontend numbers (vmappable): the ``"param"`` fields of
    :class:`FrontendConfig`, documented there."""

    cull_threshold: Float[Array, ""]
    initial_invdepth: Float[Array, ""]
    min_image_std: Float[Array, ""]
    max_track_jump_m: Float[Array, ""]
    min_track_support: Float[Array, ""]
    stall_max_diff: Float[Array, ""]
    stall_min_speed: Float[Array, ""]
    stall_max_s: Float[Array, ""]


@dataclasses.dataclass(frozen=True)
class FrontendConfig:
    """The DROID-style frontend (the ``frontend:`` section). The defaults are the
    shipped methods' (``configs/mds.yaml``).

    Shape-setting or host-side (role ``"static"``: a different value is a different
    program): `buffer_size` K keyframes kept (the oldest leaves when full:
    bounded memory, no global BA), `edge_radius` r (edges between buffer neighbours with
    ``1 <= |i - j| <= r``, both directions, plus one stereo edge per keyframe),
    `update_iters` (update-operator iterations per new keyframe, each followed by
    `ba_steps` LM updates), `track_iters` (update iterations for a non-keyframe against
    the last keyframe, starting from the constant-velocity prediction), `track_ba_steps`,
    `track_rounds` (rounds of those updates + a motion-only BA, each restarted from the
    flow the last BA pose induces),
    `active_keyframes` n: which of the window's edges a new keyframe runs the update
    operator on — 0: all of them (DROID-SLAM's frontend), n ≥ 1: the edges that touch
    the newest n keyframes, plus any edge without a revision yet (a new pair after a
    cull); every other edge keeps the target, confidence and damping it was last given
    (kept in the state under its frames' indices, so insertions, the oldest leaving and
    culls move nothing) and still enters every BA. A keyframe then costs the update of
    2r + 3 edges (n = 1) instead of the window's 2Kr − r(r + 1) + K (34 at K = 8, r = 2),
    ``update_iters`` times: the update is ~85 % of a keyframe's time at 34 edges.
    `motion_filter`: the keyframe decision's mean flow — "identity" (DROID: one update
    iteration at identity flow; it underestimates flows beyond the operator's reach in
    one step), "tracked" (the source's tracked flow from the keyframe to the frame, over
    the cells it has a correspondence for) or "induced" (the flow the tracked pose
    induces through the keyframe's depth, over every cell: a source whose matches fail
    on large flows, as DIS does, would otherwise see the mean of the small ones only).
    `flow_ref_width`: the unit of the keyframe and cull thresholds. 0: 1/8-resolution
    pixels of the working image (DROID's unit, which makes a threshold mean less motion
    the wider the image); W > 0: 1/8-resolution pixels of a W-pixel-wide image, flows
    scaled by ``W / width`` — the methods use 640, so 2.4 means the same motion at
    96×320 as at 192×640.
    `prediction_init` (with the GRP on): which new keyframes start BA from the
    anticipated pose — "always" (the paper: GRP at turns, the keyframes' constant-
    velocity model elsewhere; in DROID-SLAM the alternative is the previous keyframe's
    pose) or "turns" (only GRP predictions; elsewhere the frame's tracked pose, which in
    jaxloc is already a motion-only BA measurement started from constant velocity).

    `keyframe_init`: where a new keyframe's BA starts when no route prediction is used —
    "tracked" (the frame's tracked pose, a motion-only BA measurement, and its stereo
    depth) or "previous_keyframe" (DROID-SLAM's rule: the last keyframe's pose and its
    mean inverse depth, i.e. zero motion; the baseline the paper's GRP was designed
    against, ``configs/paper/``).

    `robust_px`: Cauchy scale (1/8 px) of an iteratively reweighted BA: each target's
    confidence is multiplied by ``1 / (1 + (r / robust_px)²)``, r its distance from the
    coordinates the current poses induce (tracking: from the second round on; the
    window: at every iteration); 0 = off. 0.1 was chosen on the training video
    (``kitti_raw_0926_0001`` against ORB-VO's trajectory at 192×640: 0 → 0.283 m, 0.1 →
    0.201 m; docs/results.md, "The learned VO at 192×640 with residual reweighting").
    `fixed_eta`: depth damping of the sources without a learned damping head (oracle,
    classical), a constant of the source.

    Numbers (role ``"param"``, arrays in :class:`FrontendParams`): `cull_threshold` —
    DROID's rule: after a new keyframe, the one before it is removed when its mean
    induced flow (1/8 px) to its predecessor is below this;
    `initial_invdepth` (1/m) of the very first keyframe (the stereo edge fixes it);
    `min_image_std` — a frame whose intensity std is below this (all black / all white /
    frozen) is not tracked: it keeps the prediction and is flagged; `max_track_jump_m` —
    a tracked pose further than this (m) from the constant-velocity prediction is
    rejected as degenerate (prediction kept, flagged); `min_track_support` — tracking
    needs at least this mean confidence over the keyframe's pixels (else degenerate).
    `stall_max_diff`, `stall_min_speed`, `stall_max_s` — a stalled camera (it repeats
    its last frame): a frame whose mean absolute intensity difference to the previous
    one (in [0, 1], the smaller over the two cameras, at the working resolution) is
    below `stall_max_diff` while the motion model moves faster than `stall_min_speed`
    (m/s) is a repeat, not a view: it is flagged (``stalled``, ``bad_frame``) and keeps
    the prediction, as a blank frame does — tracked, it would hold the pose still and
    the next real frame would jump. 0.002 is half an 8-bit grey level: repeats are
    exactly 0, consecutive frames of kitti_clip at 96×320 (~12 m/s) differ by
    0.069–0.115 (a repeat re-encoded as JPEG at quality 95 differs by 0.005 and is not
    caught). A car at rest sees near-repeats too, but then the motion model is slow. A
    repeat more than `stall_max_s` after the last fresh frame is taken as a view again
    (the scene really is static), so the prediction cannot run on for ever.
    """

    buffer_size: int = static_field(8)
    edge_radius: int = static_field(2)
    active_keyframes: int = static_field(1)
    stereo_edges: bool = static_field(True)
    update_iters: int = static_field(3)
    ba_steps: int = static_field(2)
    track_iters: int = static_field(3)
    track_ba_steps: int = static_field(3)
    track_rounds: int = static_field(2)
    motion_filter: str = static_field("tracked")
    flow_ref_width: float = static_field(640.0)
    prediction_init: str = static_field("turns")
    keyframe_init: str = static_field("tracked")
    robust_px: float = static_field(0.1)
    fixed_eta: float = static_field(1e-3)
    cull_threshold: float = param_field(2.4)
    initial_invdepth: float = param_field(0.1)
    min_image_std: float = param_field(0.01)
    max_track_jump_m: float = param_field(2.0)
    min_track_support: float = param_field(0.002)
    stall_max_diff: float = param_field(0.002)
    stall_min_speed: float = param_field(1.0)
    stall_max_s: float = param_field(2.0)

    def __post_init__(self):
        if self.prediction_init not in ("always", "turns"):
            raise ValueError(f"prediction_init must be always or turns, got {self.prediction_init!r}")
        if self.keyframe_init not in ("tracked", "previous_keyframe"):
            raise ValueError(f"keyframe_init must be tracked or previous_keyframe, got {self.keyframe_init!r}")
        if self.motion_filter not in ("identity", "tracked", "induced"):
            raise ValueError(f"motion_filter must be identity, tracked or induced, got {self.motion_filter!r}")
        if self.buffer_size < 3:
            raise ValueError(f"buffer_size must be >= 3, got {self.buffer_size}")
        if not 1 <= self.edge_radius < self.buffer_size:
            raise ValueError(f"edge_radius must be in [1, buffer_size), got {self.edge_radius}")
        if not 0 <= self.active_keyframes <= self.buffer_size:
            raise ValueError(f"active_keyframes must be in [0, buffer_size], got {self.active_keyframes}")
        for name in ("update_iters", "ba_steps", "track_iters", "track_ba_steps", "track_rounds"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.robust_px < 0:
            raise ValueError(f"robust_px must be >= 0, got {self.robust_px}")
        if not self.initial_invdepth > 0:
            raise ValueError("initial_invdepth must be > 0")

    def to_params(self, dtype=jnp.float32) -> FrontendParams:
        """The ``"param"`` fields as arrays."""
        return build_params(self, FrontendParams, dtype)


class MethodParams(eqx.Module):
    """Every tunable number of a method, as arrays (stack to vmap over configs)."""

    frontend: FrontendParams
    grp: GrpParams
    heuristics: HeuristicsParams
    route_prior: RoutePriorParams


@dataclasses.dataclass(frozen=True)
class MethodConfig:
    """A localization method (one YAML file in ``configs/``). The defaults are the
    shipped MDS (``configs/mds.yaml``); the method YAMLs set what differs.

    Every field declares its role (:mod:`jaxloc.config`): `name` is a label, the
    top-level fields and the whole `classical:` section are static, `frontend:`, `grp:`,
    `heuristics:` and `route_prior:` (:class:`jaxloc.grp.RoutePriorConfig`) are
    sections whose fields declare their own.

    - `name`: the label in tables ("MDS", "MDS+GRP", "MDS+GRP+H", "MDS+CGRP+H").
    - `source`: "learned" (the shipped correspondence network, or `weights`) or
      "classical" (OpenCV SGBM stereo + DIS flow, consistency-checked; the `classical:`
      section) or "oracle" (ground-truth flow from a synthetic sequence's depth_0/ and
      poses.txt).
    - `height`, `width`: working resolution (multiples of 8; frames are resized).
      192×640: on real images the learned VO's error falls with the working size up to
      there (docs/results.md, "The working size on real images").
    - `enlarge`: frames smaller than the working size are enlarged to it (true), or
      each side that is smaller runs at the frames' own size, in a multiple of 8 (false:
      enlarging adds pixels, not detail, and costs their time; a rendered 96×320 drive
      runs at 96×320). :meth:`working_size`.
    - `chunk`: frames read and run per call (streaming; memory O(chunk)).
    - `driver`: "scan" (one ``lax.scan`` per chunk), "loop" (the jitted step called per
      frame: XLA:CPU runs convolutions inside while loops far slower) or "auto" (loop on
      CPU, scan on an accelerator). Same pure step, same fixed-size state.
    """

    name: str = label_field("MDS")
    source: Literal["learned", "classical", "oracle"] = static_field("learned")
    weights: str = static_field("")
    height: int = static_field(192)
    width: int = static_field(640)
    enlarge: bool = static_field(False)
    chunk: int = static_field(32)
    driver: Literal["auto", "scan", "loop"] = static_field("auto")
    frontend: FrontendConfig = dataclasses.field(default_factory=FrontendConfig)
    classical: ClassicalConfig = static_field(default_factory=ClassicalConfig)
    grp: GrpConfig = dataclasses.field(default_factory=lambda: GrpConfig(enabled=False))
    heuristics: HeuristicsConfig = dataclasses.field(default_factory=lambda: HeuristicsConfig(enabled=False))
    route_prior: RoutePriorConfig = dataclasses.field(default_factory=RoutePriorConfig)

    def __post_init__(self):
        if self.height % 8 or self.width % 8 or self.height < 16 or self.width < 16:
            raise ValueError(f"height and width must be multiples of 8 and >= 16, got {self.height}x{self.width}")
        if self.chunk < 1:
            raise ValueError(f"chunk must be >= 1, got {self.chunk}")

    def working_size(self, height: int, width: int) -> tuple[int, int]:
        """The working (height, width) for frames of `height` × `width` pixels: the
        config's, except that with `enlarge` false no side exceeds the frames' own,
        rounded down to a multiple of 8 (at least 16). 96×320 frames under a 192×640
        config run at 96×320, not resized; 376×1241 KITTI frames at 192×640.
        """
        if self.enlarge:
            return self.height, self.width
        return tuple(v if v <= n else max(16, n // 8 * 8) for v, n in ((self.height, height), (self.width, width)))

    def fitted(self, height: int, width: int) -> "MethodConfig":
        """This config at the working size it gives frames of `height` × `width`
        (:meth:`working_size`): what a run on them runs and records."""
        h, w = self.working_size(height, width)
        return self if (h, w) == (self.height, self.width) else dataclasses.replace(self, height=h, width=w)

    def to_params(self, dtype=jnp.float32) -> MethodParams:
        return MethodParams(
            self.frontend.to_params(dtype), self.grp.to_params(dtype), self.heuristics.to_params(dtype), self.route_prior.to_params(dtype)
        )

    @property
    def uses_route(self) -> bool:
        """The method reads a route: GRP anticipation or the route prior."""
        return self.grp.enabled or self.route_prior.enabled


def load_method_config(path: str | os.PathLike, overrides=()) -> MethodConfig:
    """Load a method YAML (unknown keys are errors naming the file)."""
    return load_config(MethodConfig, path, overrides)
