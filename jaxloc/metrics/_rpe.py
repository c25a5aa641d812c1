"""Relative pose error (RPE): drift over a fixed number of frames or metres.

For a pose pair ``(i, j)`` the error pose is ``E = (Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j)`` with ``Q``
ground truth and ``P`` the estimate (Sturm et al., "A benchmark for the evaluation of
RGB-D SLAM systems", IROS 2012, eq. 3, the definition evo uses). The translation error
is ``‖trans(E)‖``, the rotation error the angle of ``rot(E)``.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np
from jaxtyping import ArrayLike, Float
from scipy.spatial.transform import Rotation

from jaxloc.data import Trajectory
from jaxloc.errors import JaxlocError
from jaxloc.metrics._align import AlignKind, align_trajectory, paired
from jaxloc.metrics._stats import ErrorStats, error_stats
from jaxloc.metrics._umeyama import Alignment

__all__ = ["RpeResult", "rpe", "pose_pairs"]

DeltaUnit = Literal["f", "m"]
Relation = Literal["trans", "angle_deg", "angle_rad"]


@dataclasses.dataclass(frozen=True, eq=False)
class RpeResult(ErrorStats):
    """RPE of an estimate against ground truth.

    **Fields:**

    - `errors`: (P,) per pair: metres for ``relation="trans"``, else degrees / radians.
    - `pairs`: (P, 2) int indices ``(i, j)`` into the paired trajectories.
    - `timestamps`: (P,) seconds, the GT time of each pair's second pose.
    - `relation`, `delta`, `delta_unit`: what was measured.
    - `alignment`: what was applied to the estimate first (``"none"`` by default).
    - statistics `rmse, mean, median, std, min, max, sse`.
    """

    errors: np.ndarray
    pairs: np.ndarray
    timestamps: np.ndarray
    relation: str
    delta: float
    delta_unit: str
    alignment: Alignment
    def as_dict(self) -> dict:
        return dict(
            self.stats(),
            n=self.n,
            relation=self.relation,
            delta=self.delta,
            delta_unit=self.delta_unit,
            align=self.alignment.kind,
        )


def pose_pairs(
    positions: Float[ArrayLike, "N 3"],
    delta: int | float,
    delta_unit: DeltaUnit = "f",
    all_pairs: bool = False,
    rel_tol: float = 0.1,
) -> np.ndarray:
    """(P, 2) index pairs ``(i, j)``, ``i < j``, that are ``delta`` apart (as evo's filters).

    - ``"f"`` (frames): consecutive pairs ``(0, δ), (δ, 2δ), …``; with ``all_pairs``
      every ``(i, i + δ)``.
    - ``"m"`` (metres of path through ``positions`` (N, 3)): consecutive: walk the path
      and close a pair each time the distance since the last pair start reaches δ;
      all pairs: for each ``i`` the ``j > i`` whose path distance is nearest δ, kept if
      within ``rel_tol · δ``.
    """
    positions = np.asarray(positions, np.float64)
    n = positions.shape[0]
    if delta_unit == "f":
        k = int(delta)
        if all_pairs:
            i = np.arange(max(n - k, 0))
        else:
            starts = np.arange(0, n, k)
            i = starts[:-1]
        return np.stack([i, i + k], axis=1).astype(np.int64)
    if delta_unit != "m":
        raise ValueError(f"delta_unit must be 'f' (frames) or 'm' (metres), got {delta_unit!r}")
    step = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    if all_pairs:
        dist = np.concatenate([[0.0], np.cumsum(step)])
        out = []
        for i in range(n - 1):
            ahead = dist[i + 1 :] - dist[i]
            c = int(np.argmin(np.abs(ahead - delta)))
            if abs(ahead[c] - delta) <= rel_tol * delta:
                out.append((i, i + 1 + c))
        return np.asarray(out, np.int64).reshape(-1, 2)
    ids, run = [0], 0.0
    for k, d in enumerate(step, start=1):
        run += float(d)  # sequential sum, so the thresholds fall exactly where evo's do
        if run >= delta:
            ids.append(k)
            run = 0.0
    ids = np.asarray(ids, np.int64)
    return np.stack([ids[:-1], ids[1:]], axis=1)


def rpe(
    gt: Trajectory,
    est: Trajectory,
    delta: int | float = 1,
    delta_unit: DeltaUnit = "f",
    relation: Relation = "trans",
    *,
    all_pairs: bool = False,
    pairs_from_reference: bool = False,
    rel_delta_tol: float = 0.1,
    align: AlignKind = "none",
    associate: bool = True,
    max_diff: float = 0.01,
    offset: float = 0.0,
) -> RpeResult:
    """Relative pose error of ``est`` against ``gt`` (equal to evo's RPE).

    - `delta`, `delta_unit`: pair spacing, in frames (``"f"``, an integer ≥ 1) or metres
      of travelled path (``"m"``), as ``evo_rpe --delta --delta_unit``.
    - `relation`: ``"trans"`` (metres), ``"angle_deg"`` or ``"angle_rad"``.
    - `all_pairs`: every pair ``delta`` apart instead of consecutive ones.
    - `pairs_from_reference`: find metre-spaced pairs on the GT path instead of the
      estimate's (evo's default is the estimate's).
    - `align`: applied to the estimate first (translation RPE is invariant to ``"se3"``,
      ``"sim3"`` rescales it); `associate`, `max_diff`, `offset` as in :func:`ate`.
    """
    if relation not in ("trans", "angle_deg", "angle_rad"):
        raise ValueError(f"relation must be 'trans', 'angle_deg' or 'angle_rad', got {relation!r}")
    if delta_unit == "f" and (delta < 1 or float(delta) != int(delta)):
        raise ValueError(f"delta in frames must be an integer >= 1, got {delta!r}")
    if delta_unit == "m" and not delta > 0:
        raise ValueError(f"delta in metres must be > 0, got {delta!r}")
    g, e = paired(gt, est, associate, max_diff, offset)
    A = align_trajectory(g, e, align)
    e = e.transformed(A.rotation, A.translation, A.scale)
    pairs = pose_pairs((g if pairs_from_reference else e).positions, delta, delta_unit, all_pairs, rel_delta_tol)
    if pairs.shape[0] == 0:
        raise JaxlocError(
            est.name or "estimate",
            f"no pose pairs {delta} {'frames' if delta_unit == 'f' else 'm'} apart among {len(e)} paired poses",
        )
    i, j = pairs[:, 0], pairs[:, 1]
    Rg, Re = g.rotation_matrices(), e.rotation_matrices()
    # Relative motions Q_i⁻¹ Q_j and P_i⁻¹ P_j, batched.
    Rq = np.einsum("nki,nkj->nij", Rg[i], Rg[j])
    tq = np.einsum("nki,nk->ni", Rg[i], g.positions[j] - g.positions[i])
    Rp = np.einsum("nki,nkj->nij", Re[i], Re[j])
    tp = np.einsum("nki,nk->ni", Re[i], e.positions[j] - e.positions[i])
    if relation == "trans":
        # trans(E) = R_q⁻¹ (t_p − t_q), and a rotation keeps the norm.
        err = np.linalg.norm(tp - tq, axis=1)
    else:
        err = Rotation.from_matrix(np.einsum("nki,nkj->nij", Rq, Rp)).magnitude()
        if relation == "angle_deg":
            err = np.rad2deg(err)
    return RpeResult(
        err, pairs, g.timestamps[j], relation, float(delta), delta_unit, A, **error_stats(err)
    )
