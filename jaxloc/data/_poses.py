"""Host-side float64 pose helpers for the loaders (GT conversion, interpolation).

Ground truth arrives as UTM metres or UNIX nanoseconds; float32 JAX arrays would lose
metres and milliseconds, so loaders do this arithmetic in NumPy float64 and hand the
result (already relative to the first frame) to the rest of jaxloc.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Bool, Float, Real
from scipy.spatial.transform import Rotation

__all__ = ["se3_xyzrpy", "se3_inverse", "rebase", "interpolate_poses", "path_length"]


def se3_xyzrpy(xyzrpy: Float[np.ndarray, "*batch 6"]) -> Float[np.ndarray, "*batch 4 4"]:
    """(…, 4, 4) from (…, 6) ``x y z roll pitch yaw`` (m, rad): ``[Rz(yaw)·Ry(pitch)·Rx(roll) | t]``.

    This is the RobotCar SDK's ``build_se3_transform`` convention (extrinsics, INS poses).
    """
    v = np.asarray(xyzrpy, dtype=np.float64)
    r, p, y = v[..., 3], v[..., 4], v[..., 5]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    T = np.zeros(v.shape[:-1] + (4, 4))
    T[..., 0, 0] = cy * cp
    T[..., 0, 1] = cy * sp * sr - sy * cr
    T[..., 0, 2] = cy * sp * cr + sy * sr
    T[..., 1, 0] = sy * cp
    T[..., 1, 1] = sy * sp * sr + cy * cr
    T[..., 1, 2] = sy * sp * cr - cy * sr
    T[..., 2, 0] = -sp
    T[..., 2, 1] = cp * sr
    T[..., 2, 2] = cp * cr
    T[..., :3, 3] = v[..., :3]
    T[..., 3, 3] = 1.0
    return T


def se3_inverse(T: Float[np.ndarray, "*batch 4 4"]) -> Float[np.ndarray, "*batch 4 4"]:
    """Inverse of rigid (…, 4, 4) transforms."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def rebase(T_w_c: Float[np.ndarray, "N 4 4"]) -> Float[np.ndarray, "N 4 4"]:
    """Poses (N, 4, 4) re-expressed in the frame of the first: ``T_c0_ck = T_w_c0⁻¹ · T_w_ck``."""
    return se3_inverse(T_w_c[0])[None] @ T_w_c


def path_length(T_w_c: Float[np.ndarray, "N 4 4"]) -> float:
    """Length (m) of the polyline through the positions of poses (N, 4, 4)."""
    p = np.asarray(T_w_c)[:, :3, 3]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def interpolate_poses(
    t_src: Real[np.ndarray, " M"],
    T_src: Float[np.ndarray, "M 4 4"],
    t_query: Real[np.ndarray, " N"],
    tolerance: float | int = 0,
) -> tuple[Float[np.ndarray, "N 4 4"], Bool[np.ndarray, " N"]]:
    """Poses at ``t_query`` from samples ``(t_src (M,), T_src (M, 4, 4))``.

    Translation is interpolated linearly and rotation by slerp, both with the real time
    fraction ``α = (t − t0) / (t1 − t0)`` (the RobotCar SDK's Python code divides
    integers and so snaps to the earlier sample). Times may be int64 (µs, ns: the
    differences are then exact) or float64, but ``t_src`` and ``t_query`` must share a
    unit; ``tolerance`` (same unit) lets queries just outside ``t_src`` take the end
    sample. Returns ``(T (N, 4, 4), covered (N,) bool)``; uncovered rows are NaN.
    """
    t_src = np.asarray(t_src)
    t_query = np.asarray(t_query)
    T_src = np.asarray(T_src, dtype=np.float64)
    n = t_query.shape[0]
    out = np.full((n, 4, 4), np.nan)
    covered = (t_query >= t_src[0] - tolerance) & (t_query <= t_src[-1] + tolerance)
    if len(t_src) == 1:
        out[covered] = T_src[0]
        return out, covered
    i = np.clip(np.searchsorted(t_src, t_query, side="right") - 1, 0, len(t_src) - 2)
    dt = (t_src[i + 1] - t_src[i]).astype(np.float64)
    alpha = np.clip((t_query - t_src[i]).astype(np.float64) / dt, 0.0, 1.0)
    R0 = Rotation.from_matrix(T_src[i, :3, :3])
    R1 = Rotation.from_matrix(T_src[i + 1, :3, :3])
    R = R0 * Rotation.from_rotvec((R0.inv() * R1).as_rotvec() * alpha[:, None])
    p = (1.0 - alpha)[:, None] * T_src[i, :3, 3] + alpha[:, None] * T_src[i + 1, :3, 3]
    T = np.zeros((n, 4, 4))
    T[:, :3, :3] = R.as_matrix()
    T[:, :3, 3] = p
    T[:, 3, 3] = 1.0
    out[covered] = T[covered]
    return out, covered
