"""Absolute trajectory error (ATE): RMSE of positions after alignment, 3-D or on the ground.

The paper ("Localization with Anticipation for Autonomous Urban Driving in Rain") reports
ATE after a 7-DoF (Sim3, Umeyama) alignment, projected to 2-D. Our world frame is the
first left camera (x right, y down, z forward), so the ground plane is x-z and the 2-D
error drops the y (down) axis of the aligned positions, like ``evo_ape --project_to_plane xz``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxloc.data import Trajectory
from jaxloc.metrics._align import AlignKind, align_trajectory, paired
from jaxloc.metrics._stats import ErrorStats, error_stats
from jaxloc.metrics._umeyama import Alignment

__all__ = ["AteResult", "ate", "DOWN_AXIS"]

# The camera's down axis (y) = the world's, since the world is the first camera frame.
DOWN_AXIS = 1


@dataclasses.dataclass(frozen=True, eq=False)
class AteResult(ErrorStats):
    """ATE of an estimate against ground truth.

    **Fields:**

    - `errors`: (M,) per-pose position error, metres (the GT's unit), after alignment.
    - `timestamps`: (M,) seconds, the GT times of the paired poses.
    - `alignment`: the :class:`Alignment` applied to the estimate (``p_gt ≈ s R p_est + t``).
    - `gt`: the paired GT poses (M).
    - `est_aligned`: the paired estimate after alignment (M), in the GT world frame.
    - `two_d`: whether the errors are on the ground plane (down axis dropped).
    - statistics `rmse, mean, median, std, min, max, sse` (metres; ``rmse`` is "the ATE").
    """

    errors: np.ndarray
    timestamps: np.ndarray
    alignment: Alignment
    gt: Trajectory
    est_aligned: Trajectory
    two_d: bool
    def as_dict(self) -> dict:
        """JSON-ready summary (no per-pose arrays)."""
        a = self.alignment
        return dict(
            self.stats(),
            n=self.n,
            align=a.kind,
            two_d=self.two_d,
            scale=a.scale,
            rotation=a.rotation.tolist(),
            translation=a.translation.tolist(),
        )


def ate(
    gt: Trajectory,
    est: Trajectory,
    align: AlignKind = "sim3",
    two_d: bool = False,
    *,
    associate: bool = True,
    max_diff: float = 0.01,
    offset: float = 0.0,
    n_align: int | None = None,
    down_axis: int = DOWN_AXIS,
) -> AteResult:
    """Absolute trajectory error of ``est`` against ``gt`` (equal to evo's APE, translation part).

    - `gt`, `est`: trajectories (``T_world_cam``); GT positions in metres.
    - `align`: ``"sim3"`` (7 DoF, default, the paper's), ``"se3"`` or ``"none"``; the
      alignment is always estimated in 3-D on all paired poses (or the first ``n_align``).
    - `two_d`: after aligning, drop ``down_axis`` (default 1 = y, camera down) of both
      position sets, so the error is the distance on the ground plane x-z.
    - `associate`, `max_diff` (s), `offset` (s, added to the estimate's times): pairing,
      see :func:`jaxloc.metrics.paired`.

    Raises :class:`jaxloc.errors.JaxlocError` (naming the estimate) when no poses pair,
    or too few (< 3) / degenerate poses remain for an alignment.
    """
    g, e = paired(gt, est, associate, max_diff, offset)
    A = align_trajectory(g, e, align, n_align)
    e_al = e.transformed(A.rotation, A.translation, A.scale)
    d = e_al.positions - g.positions
    if two_d:
        d = np.delete(d, down_axis, axis=1)
    err = np.linalg.norm(d, axis=1)
    return AteResult(err, g.timestamps, A, g, e_al, bool(two_d), **error_stats(err))
