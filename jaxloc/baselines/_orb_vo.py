"""ORB-VO: sparse stereo visual odometry with OpenCV ORB features, stereo matching and
PnP-RANSAC — the sparse-feature counterpart of the paper's ORB-SLAM3 row.

Per frame: ORB keypoints in both rectified images; stereo matches along the same row
(|Δv| ≤ `stereo_row_tol_px`, positive disparity) triangulate 3-D points in the left
camera (z = fx·b/d); the reference frame's points are matched to the new left image
(Hamming k-NN, Lowe ratio test) and ``cv2.solvePnPRansac`` gives ``T_cur_ref``, refined
by Levenberg-Marquardt on the inliers. The reference is the last frame tracked.

Tracking failure is reported as ORB-SLAM3's is: a frame with fewer than
`min_inliers` PnP inliers is lost; after `max_lost_frames` consecutive lost frames the
run stops (``tracking_failed``), the trajectory holds one row per tracked frame, and
the length tracked (GT path up to the last tracked frame, m) is reported.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable

import cv2
import numpy as np

from jaxloc.errors import JaxlocError

__all__ = ["OrbVoConfig", "OrbVoResult", "open_for_orb", "stereo_points", "run_orb_vo"]


@dataclasses.dataclass(frozen=True)
class OrbVoConfig:
    """ORB-VO settings.

    - `height`, `width`: working resolution (0, 0 = native).
    - `n_features`, `scale_factor`, `n_levels`, `fast_threshold`, `patch_size` (0 =
      31 px, or 15 px below 300 px image height): ``cv2.ORB_create``.
    - `stereo_row_tol_px`: rectified stereo matches must lie within this many rows.
    - `min_disparity_px`, `max_depth_m`: points farther than either are dropped.
    - `max_hamming`: stereo/temporal descriptor distance bound (bits); `ratio`: Lowe test.
    - `ransac_px`, `ransac_iters`, `min_inliers`: PnP-RANSAC.
    - `max_lost_frames`: consecutive lost frames after which tracking has failed.
    """

    name: str = "ORB-VO"
    height: int = 0
    width: int = 0
    n_features: int = 2000
    scale_factor: float = 1.2
    n_levels: int = 8
    fast_threshold: int = 12
    patch_size: int = 0
    stereo_row_tol_px: float = 1.5
    min_disparity_px: float = 0.5
    max_depth_m: float = 80.0
    max_hamming: int = 64
    ratio: float = 0.8
    ransac_px: float = 2.0
    ransac_iters: int = 200
    min_inliers: int = 15
    max_lost_frames: int = 3

    def __post_init__(self):
        if (self.height == 0) != (self.width == 0) or self.height < 0 or self.width < 0:
            raise ValueError(f"height and width must both be 0 (native) or both positive, got {self.height}x{self.width}")
        if self.n_features < 10 or self.min_inliers < 6 or self.max_lost_frames < 0:
            raise ValueError("need n_features >= 10, min_inliers >= 6, max_lost_frames >= 0")
        if not 0.0 < self.ratio <= 1.0:
            raise ValueError(f"ratio must be in (0, 1], got {self.ratio}")


@dataclasses.dataclass
class OrbVoResult:
    """Outcome of a run.

    - `times`: (M,) s and `poses`: (M, 4, 4) T_world_cam (world = first left camera) of
      the M tracked frames; `frame_index`: (M,) their positions in the sequence.
    - `n_frames`: frames in the sequence; `tracking_failed`; `failure_frame`: the first
      lost frame of the run of lost frames that ended it (or None).
    - `lost_frames`: frames that were lost (tracking may recover after a few).
    - `inliers`: (M,) PnP inliers per tracked frame (the first frame: its stereo points).
    - `run_s`: wall time of the tracking (s).
    """

    times: np.ndarray
    poses: np.ndarray
    frame_index: np.ndarray
    n_frames: int
    tracking_failed: bool
    failure_frame: int | None
    lost_frames: int
    inliers: np.ndarray
    run_s: float

    @property
    def ms_per_frame(self) -> float:
        return 1000.0 * self.run_s / max(self.n_frames, 1)


def open_for_orb(path, cfg: OrbVoConfig, **options):
    """Open a sequence at ORB-VO's working resolution (native by default)."""
    from jaxloc.data import open_sequence

    size = (cfg.height, cfg.width) if cfg.height else None
    return open_sequence(path, size=size, **options)


def _detector(cfg: OrbVoConfig, height: int):
    patch = cfg.patch_size or (31 if height >= 300 else 15)
    return cv2.ORB_create(
        nfeatures=cfg.n_features, scaleFactor=cfg.scale_factor, nlevels=cfg.n_levels, edgeThreshold=patch,
        patchSize=patch, fastThreshold=cfg.fast_threshold,
    )  # fmt: skip


def _u8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.nan_to_num(img) * 255.0 + 0.5, 0, 255).astype(np.uint8)


def stereo_points(kp_l, des_l, kp_r, des_r, fx: float, cx: float, cy: float, baseline_m: float, cfg: OrbVoConfig):
    """Rectified stereo matching of ORB features.

    Returns (points (P, 3) in the left camera frame, m; their descriptors (P, 32) uint8;
    left pixels (P, 2)). A match must be mutual-best (cross-checked Hamming), on the
    same row within `stereo_row_tol_px`, with disparity in range.
    """
    empty = (np.zeros((0, 3)), np.zeros((0, 32), np.uint8), np.zeros((0, 2)))
    if des_l is None or des_r is None or len(kp_l) == 0 or len(kp_r) == 0:
        return empty
    ul = np.array([k.pt for k in kp_l])
    ur = np.array([k.pt for k in kp_r])
    # Row-constrained cross-checked matching: distances masked outside the epipolar band.
    dist = _hamming(des_l, des_r)
    dv = np.abs(ul[:, None, 1] - ur[None, :, 1])
    disp = ul[:, None, 0] - ur[None, :, 0]
    d_min = max(cfg.min_disparity_px, fx * baseline_m / cfg.max_depth_m)
    dist = np.where((dv <= cfg.stereo_row_tol_px) & (disp >= d_min), dist, 10_000)
    j = np.argmin(dist, axis=1)
    i_back = np.argmin(dist, axis=0)
    i = np.arange(len(ul))
    ok = (dist[i, j] <= cfg.max_hamming) & (i_back[j] == i)
    i, j = i[ok], j[ok]
    d = ul[i, 0] - ur[j, 0]
    z = fx * baseline_m / d
    x = (ul[i, 0] - cx) * z / fx
    y = (ul[i, 1] - cy) * z / fx
    return np.stack([x, y, z], -1), des_l[i], ul[i]


def _hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(A, B) Hamming distances (bits) between rows of two uint8 descriptor sets.

    |a xor b| = |a| + |b| - 2 a·b on the unpacked bits: one BLAS product instead of an
    (A, B, 32) byte table.
    """
    ba = np.unpackbits(a, axis=1).astype(np.float32)
    bb = np.unpackbits(b, axis=1).astype(np.float32)
    d = ba.sum(1)[:, None] + bb.sum(1)[None, :] - 2.0 * (ba @ bb.T)
    return np.rint(d).astype(np.int32)


def _temporal_matches(des_ref: np.ndarray, des_cur, cfg: OrbVoConfig) -> tuple[np.ndarray, np.ndarray]:
    if des_cur is None or len(des_ref) < 2 or len(des_cur) < 2:
        return np.zeros(0, int), np.zeros(0, int)
    knn = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(des_ref, des_cur, k=2)
    ii, jj = [], []
    for m in knn:
        if len(m) == 2 and m[0].distance <= cfg.max_hamming and m[0].distance < cfg.ratio * m[1].distance:
            ii.append(m[0].queryIdx)
            jj.append(m[0].trainIdx)
    return np.asarray(ii, int), np.asarray(jj, int)


def _pnp(p_ref: np.ndarray, uv_cur: np.ndarray, K: np.ndarray, cfg: OrbVoConfig):
    """T_cur_ref (4×4) from 3-D points in the reference camera and their pixels, or None."""
    if len(p_ref) < cfg.min_inliers:
        return None, 0
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        p_ref.astype(np.float64), uv_cur.astype(np.float64), K, None, iterationsCount=cfg.ransac_iters,
        reprojectionError=cfg.ransac_px, confidence=0.999, flags=cv2.SOLVEPNP_EPNP,
    )  # fmt: skip
    if not ok or inl is None or len(inl) < cfg.min_inliers:
        return None, 0 if inl is None else len(inl)
    inl = inl[:, 0]
    rvec, tvec = cv2.solvePnPRefineLM(p_ref[inl].astype(np.float64), uv_cur[inl].astype(np.float64), K, None, rvec, tvec)
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec[:, 0]
    return T, len(inl)


def run_orb_vo(seq, cfg: OrbVoConfig = OrbVoConfig(), *, progress: Callable[[int], None] | None = None) -> OrbVoResult:
    """Track a :class:`jaxloc.data.StereoSequence` (opened with :func:`open_for_orb`)."""
    n = len(seq)
    if n == 0:
        raise JaxlocError(seq.path, "no frames selected")
    cam = seq.rig.cam
    fx, cx, cy = float(cam.fx), float(cam.cx), float(cam.cy)
    b = float(seq.rig.baseline)
    K = np.array([[fx, 0, cx], [0, float(cam.fy), cy], [0, 0, 1]], np.float64)
    orb = _detector(cfg, seq.height)
    t0 = time.perf_counter()
    T_world_cur = np.eye(4)
    times, poses, index, inliers = [], [], [], []
    ref = None  # (points in the reference camera, descriptors, T_world_ref)
    lost_run, lost_total, failed, failure_frame = 0, 0, False, None
    first_lost = None
    for k in range(n):
        left, right = seq.frame(k)
        kp_l, des_l = orb.detectAndCompute(_u8(left), None)
        kp_r, des_r = orb.detectAndCompute(_u8(right), None)
        p_cur, d_cur, _ = stereo_points(kp_l, des_l, kp_r, des_r, fx, cx, cy, b, cfg)
        if ref is None:
            tracked, n_in = len(p_cur) >= cfg.min_inliers, len(p_cur)
        else:
            ii, jj = _temporal_matches(ref[1], des_l, cfg)
            uv = np.array([kp_l[j].pt for j in jj]) if len(jj) else np.zeros((0, 2))
            T_cur_ref, n_in = _pnp(ref[0][ii], uv, K, cfg) if len(ii) else (None, 0)
            tracked = T_cur_ref is not None
            if tracked:
                T_world_cur = ref[2] @ np.linalg.inv(T_cur_ref)
        if tracked:
            times.append(float(seq.times[k]))
            poses.append(T_world_cur.copy())
            index.append(k)
            inliers.append(n_in)
            lost_run, first_lost = 0, None
            if len(p_cur) >= cfg.min_inliers:  # the next frame tracks against this one
                ref = (p_cur, d_cur, T_world_cur.copy())
        else:
            lost_total += 1
            lost_run += 1
            first_lost = k if first_lost is None else first_lost
            if ref is not None and lost_run > cfg.max_lost_frames:
                failed, failure_frame = True, first_lost
                break
        if progress is not None:
            progress(k + 1)
    run_s = time.perf_counter() - t0
    poses_a = np.stack(poses) if poses else np.zeros((0, 4, 4))
    return OrbVoResult(
        np.asarray(times), poses_a, np.asarray(index, int), n, failed, failure_frame, lost_total, np.asarray(inliers, int), run_s
    )


def tracked_length_m(seq, result: OrbVoResult) -> float:
    """Length tracked (m): GT path from the first to the last tracked frame, else the
    estimate's own path length."""
    if len(result.frame_index) < 2:
        return 0.0
    if seq.poses is not None:
        p = seq.poses[result.frame_index[0] : result.frame_index[-1] + 1, :3, 3]
        p = p[np.all(np.isfinite(p), axis=1)]
    else:
        p = result.poses[:, :3, 3]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def write_orb_outputs(seq, cfg: OrbVoConfig, out_dir: str | os.PathLike, result: OrbVoResult, loaded_route=None) -> dict:
    """trajectory.tum (one row per tracked frame), metrics.json (with the tracked
    length), trajectory.geojson where geo-referenced; returns the metrics."""
    import json
    import pathlib

    from jaxloc.config import config_to_dict
    from jaxloc.data import Trajectory, write_tum
    from jaxloc.outputs import trajectory_metrics, write_geojson
    from jaxloc.io import atomic_write_text

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metrics = {
        "method": cfg.name,
        "sequence": str(seq.path),
        "frames": result.n_frames,
        "tracked_frames": int(len(result.times)),
        "tracking_failed": bool(result.tracking_failed),
        "failure_frame": result.failure_frame,
        "lost_frames": int(result.lost_frames),
        "failures": int(result.lost_frames),
        "keyframes": None,
        "tracked_length_m": tracked_length_m(seq, result),
        "ms_per_frame": result.ms_per_frame,
        "compile_s": 0.0,
        "mean_inliers": float(np.mean(result.inliers)) if len(result.inliers) else 0.0,
        "resolved_config": config_to_dict(cfg),
    }
    if len(result.times):
        est = Trajectory.from_matrices(result.times, result.poses)
        write_tum(out / "trajectory.tum", est)
        metrics.update(trajectory_metrics(seq, est))  # on the tracked part only
        write_geojson(out / "trajectory.geojson", loaded_route, result.poses[:, :3, 3], f"{cfg.name} estimate")
    else:
        atomic_write_text(out / "trajectory.tum", "")
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    return metrics
