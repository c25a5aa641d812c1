"""Aligning an estimated trajectory to ground truth before measuring its error."""

from __future__ import annotations

from typing import Literal

import numpy as np

from jaxloc.data import Trajectory, associate_trajectories
from jaxloc.errors import JaxlocError
from jaxloc.metrics._umeyama import Alignment, DegenerateAlignmentError, umeyama

__all__ = ["AlignKind", "ALIGN_KINDS", "MIN_POSES_FOR_ALIGNMENT", "align_trajectory", "paired"]

AlignKind = Literal["sim3", "se3", "none"]
ALIGN_KINDS = ("sim3", "se3", "none")
# Three non-collinear points fix a rotation; fewer is always degenerate.
MIN_POSES_FOR_ALIGNMENT = 3


def _label(traj: Trajectory, default: str) -> str:
    return traj.name or default


def paired(
    gt: Trajectory,
    est: Trajectory,
    associate: bool = True,
    max_diff: float = 0.01,
    offset: float = 0.0,
) -> tuple[Trajectory, Trajectory]:
    """GT and estimate reduced to pose pairs: by timestamp, or index by index.

    ``associate=True`` pairs by nearest time within ``max_diff`` s (``offset`` s added to
    the estimate's times first), see :func:`jaxloc.data.associate`; ``False`` requires
    equal lengths and pairs pose ``i`` with pose ``i``. Errors name the estimate.
    """
    if associate:
        return associate_trajectories(gt, est, max_diff=max_diff, offset_b=offset)
    if len(gt) != len(est):
        raise JaxlocError(
            _label(est, "estimate"),
            f"has {len(est)} poses but {_label(gt, 'the reference')} has {len(gt)} (pairing by index needs equal lengths)",
        )
    return gt, est


def align_trajectory(
    gt: Trajectory,
    est: Trajectory,
    align: AlignKind = "sim3",
    n_align: int | None = None,
) -> Alignment:
    """The alignment mapping the paired ``est`` onto ``gt`` (``p_gt ≈ s R p_est + t``).

    ``align``: ``"sim3"`` (7 DoF, Umeyama with scale, the paper's ATE), ``"se3"`` (6 DoF)
    or ``"none"`` (identity). ``n_align``: use only the first n pairs (all by default),
    as evo's ``--n_to_align``. ``gt`` and ``est`` must already be paired (equal length).
    Raises :class:`JaxlocError` naming the estimate for too few or degenerate poses.
    """
    if align not in ALIGN_KINDS:
        raise ValueError(f"align must be one of {ALIGN_KINDS}, got {align!r}")
    if len(gt) != len(est):
        raise ValueError(f"align_trajectory: unpaired trajectories ({len(gt)} vs {len(est)} poses)")
    if align == "none":
        return Alignment.identity()
    n = len(est) if n_align is None or n_align < 0 else min(int(n_align), len(est))
    if n < MIN_POSES_FOR_ALIGNMENT:
        raise JaxlocError(
            _label(est, "estimate"),
            f"only {n} pose pair(s) with the reference; {align} alignment needs at least {MIN_POSES_FOR_ALIGNMENT}",
        )
    try:
        s, R, t = umeyama(est.positions[:n], gt.positions[:n], with_scale=align == "sim3")
    except DegenerateAlignmentError as e:
        raise JaxlocError(_label(est, "estimate"), f"cannot {align}-align to the reference: {e}") from None
    if not np.isfinite(s) or s <= 0:
        raise JaxlocError(_label(est, "estimate"), f"cannot {align}-align: the estimate does not move (scale {s})")
    return Alignment(s, R, t, align)
