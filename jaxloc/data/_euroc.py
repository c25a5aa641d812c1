"""EuRoC MAV (ASL format): unrectified stereo, rectified here with OpenCV.

``mav0/cam{0,1}/data.csv`` (``#timestamp [ns],filename``), ``data/<ns>.png``,
``sensor.yaml`` (pinhole ``intrinsics: [fu, fv, cu, cv]``, radial-tangential
distortion, ``T_BS`` = pose of the camera in the body/IMU frame). The pair is
rectified with ``cv2.stereoRectify`` from ``T_c1_c0 = T_BS1⁻¹ · T_BS0``; the rig is the
rectified ``P1``/``P2``. GT (body frame) from ``mav0/state_groundtruth_estimate0/data.csv``
or a TUM ``groundtruth_tum.txt`` beside ``mav0``, moved to the rectified left camera:
``T_world_rect0 = T_world_body · T_BS0 · R1ᵀ``.
"""

from __future__ import annotations

import pathlib

import cv2
import numpy as np
import yaml

from jaxloc.data._common import check_times, find_route, read_gray, read_meta, read_text, warn
from jaxloc.data._poses import interpolate_poses, se3_inverse
from jaxloc.data._sequence import SequenceSource
from jaxloc.data._trajectory import read_euroc_gt, read_tum
from jaxloc.errors import JaxlocError
from jaxloc.geometry import Pinhole, StereoRig

__all__ = ["open_euroc", "read_euroc_camera", "stereo_rectification"]


def _is_euroc_mav(d: pathlib.Path) -> bool:
    return (d / "cam0").is_dir() and (d / "cam1").is_dir()


def euroc_mav_dir(root: pathlib.Path) -> pathlib.Path | None:
    """The ``mav0`` folder of an EuRoC sequence given it or its parent, else None."""
    if (root / "mav0").is_dir():
        return root / "mav0"
    if _is_euroc_mav(root) and ((root / "cam0" / "data.csv").exists() or root.name == "mav0"):
        return root
    return None


def read_euroc_camera(path: pathlib.Path) -> dict:
    """``sensor.yaml`` -> {K (3, 3), D (4,), size (W, H), T_BS (4, 4)} (float64)."""
    text = read_text(path, "camera sensor.yaml")
    # OpenCV-style "%YAML:1.0" is not a directive PyYAML accepts.
    text = "\n".join(line for line in text.splitlines() if not line.startswith("%YAML"))
    try:
        y = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise JaxlocError(path, f"not valid YAML: {str(e).splitlines()[0]}") from None
    try:
        fu, fv, cu, cv = (float(v) for v in y["intrinsics"])
        D = np.asarray([float(v) for v in y.get("distortion_coefficients", [0, 0, 0, 0])])
        W, H = (int(v) for v in y["resolution"])
        T_BS = np.asarray(y["T_BS"]["data"], dtype=np.float64).reshape(4, 4)
    except (KeyError, TypeError, ValueError) as e:
        raise JaxlocError(path, f"needs intrinsics [fu, fv, cu, cv], resolution [w, h] and T_BS data: {e}") from None
    model = y.get("distortion_model", "radial-tangential")
    if model not in ("radial-tangential", "radtan", "none"):
        raise JaxlocError(path, f"distortion model {model!r} is not supported (only radial-tangential)")
    if y.get("camera_model", "pinhole") != "pinhole":
        raise JaxlocError(path, f"camera model {y.get('camera_model')!r} is not supported (only pinhole)")
    K = np.array([[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]])
    return {"K": K, "D": D, "size": (W, H), "T_BS": T_BS}


def stereo_rectification(cam0: dict, cam1: dict, alpha: float = 0.0) -> dict:
    """Rectification of an EuRoC pair: {R1, R2 (3, 3), P1, P2 (3, 4), T_c1_c0 (4, 4)}.

    ``R1`` rotates unrectified cam0 coordinates into the rectified left frame
    (``p_rect0 = R1 · p_cam0``), ``P1``/``P2`` project rectified-left coordinates.
    `alpha` is OpenCV's free scaling (0: only valid pixels, 1: all source pixels).
    """
    T_c1_c0 = se3_inverse(cam1["T_BS"]) @ cam0["T_BS"]
    R1, R2, P1, P2, _, _, _ = cv2.stereoRectify(
        cam0["K"], cam0["D"], cam1["K"], cam1["D"], cam0["size"], T_c1_c0[:3, :3].copy(), T_c1_c0[:3, 3].reshape(3, 1).copy(),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=float(alpha),
    )  # fmt: skip
    return {"R1": R1, "R2": R2, "P1": P1, "P2": P2, "T_c1_c0": T_c1_c0}


def _read_data_csv(cam_dir: pathlib.Path) -> tuple[np.ndarray, list[pathlib.Path]]:
    csv_path = cam_dir / "data.csv"
    rows = []
    for k, line in enumerate(read_text(csv_path, "image list data.csv").splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = [p.strip() for p in s.split(",")]
        try:
            rows.append((k, int(parts[0]), parts[1]))
        except (ValueError, IndexError):
            raise JaxlocError(csv_path, f"line {k}: expected '<timestamp_ns>,<file>', got {s[:60]!r}") from None
    if not rows:
        raise JaxlocError(csv_path, "no images listed")
    check_times(np.asarray([r[1] for r in rows], dtype=np.int64), csv_path, rows[0][0])
    ts, files, missing = [], [], []
    for _, t, name in rows:
        f = cam_dir / "data" / name
        if f.is_file():
            ts.append(t)
            files.append(f)
        else:
            missing.append(name)
    if missing:
        warn(csv_path, f"{len(missing)} listed image(s) missing, skipped: {', '.join(missing[:3])}")
    return np.asarray(ts, dtype=np.int64), files


def _read_gt(mav: pathlib.Path, which: str) -> tuple[pathlib.Path, np.ndarray, np.ndarray] | None:
    """(path, times (s, float64), T_world_body (M, 4, 4)) or None when there is no GT."""
    csv_path = mav / "state_groundtruth_estimate0" / "data.csv"
    tum_path = mav.parent / "groundtruth_tum.txt"
    if which in ("auto", "csv") and csv_path.is_file():
        traj = read_euroc_gt(csv_path)
    elif which in ("auto", "tum") and tum_path.is_file():
        traj = read_tum(tum_path)
    elif which == "auto":
        return None
    else:
        raise JaxlocError(csv_path if which == "csv" else tum_path, "missing GT file")
    return pathlib.Path(traj.name), traj.timestamps, traj.as_matrices()


def open_euroc(
    path: str | pathlib.Path,
    *,
    rectify_alpha: float = 0.0,
    gt: str | None = "auto",
    gt_tolerance_s: float = 0.01,
) -> SequenceSource:
    """Open an EuRoC sequence (the folder holding ``mav0``, or ``mav0`` itself).

    `rectify_alpha`: OpenCV's free scaling of the rectified images (0 = crop to valid
    pixels). `gt`: ``"auto"`` (ASL csv, else TUM), ``"csv"``, ``"tum"`` or None.
    `gt_tolerance_s`: frames this close outside the GT span take its end sample.
    """
    root = pathlib.Path(path)
    mav = euroc_mav_dir(root)
    if mav is None:
        raise JaxlocError(root, "no mav0/ folder with cam0/ and cam1/")
    c0, c1 = read_euroc_camera(mav / "cam0" / "sensor.yaml"), read_euroc_camera(mav / "cam1" / "sensor.yaml")
    if c0["size"] != c1["size"]:
        raise JaxlocError(mav / "cam1" / "sensor.yaml", f"resolution {c1['size']} differs from cam0's {c0['size']}")
    t0, f0 = _read_data_csv(mav / "cam0")
    t1, f1 = _read_data_csv(mav / "cam1")
    common, i0, i1 = np.intersect1d(t0, t1, assume_unique=True, return_indices=True)
    unpaired = len(t0) + len(t1) - 2 * len(common)
    if unpaired:
        warn(mav, f"{unpaired} image(s) without a partner of the same timestamp in the other camera: skipped")
    if len(common) == 0:
        raise JaxlocError(mav, "no stereo pairs: cam0 and cam1 share no timestamp with an existing image")
    files = [(f0[a], f1[b]) for a, b in zip(i0, i1)]

    rect = stereo_rectification(c0, c1, rectify_alpha)
    P1, P2 = rect["P1"], rect["P2"]
    if abs(P2[1, 3]) > abs(P2[0, 3]):
        raise JaxlocError(mav, "cameras are stacked vertically; only left/right stereo is supported")
    baseline = -P2[0, 3] / P2[0, 0]
    W, H = c0["size"]
    rig = StereoRig(Pinhole(P1[0, 0], P1[1, 1], P1[0, 2], P1[1, 2]), baseline, H, W)
    maps = [
        cv2.initUndistortRectifyMap(c["K"], c["D"], R, P, (W, H), cv2.CV_32FC1)
        for c, R, P in ((c0, rect["R1"], P1), (c1, rect["R2"], P2))
    ]

    def read_pair(i: int) -> tuple[np.ndarray, np.ndarray]:
        out = []
        for f, (mx, my) in zip(files[i], maps):
            img = read_gray(f)
            if img.shape != (H, W):
                raise JaxlocError(f, f"image is {img.shape[1]}x{img.shape[0]} but sensor.yaml says {W}x{H}")
            out.append(cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT))
        return out[0], out[1]

    # Split the ns so float64 seconds keep sub-µs resolution (as read_euroc_gt does).
    times_s = (common // 1_000_000_000).astype(np.float64) + (common % 1_000_000_000).astype(np.float64) * 1e-9
    poses, gt_path = None, None
    found = _read_gt(mav, gt) if gt is not None else None
    if found is not None:
        gt_path, t_gt, T_w_b = found
        T_w_b_img, _ = interpolate_poses(t_gt, T_w_b, times_s, tolerance=gt_tolerance_s)
        T_c0_rect0 = np.eye(4)
        T_c0_rect0[:3, :3] = rect["R1"].T
        poses = T_w_b_img @ c0["T_BS"] @ T_c0_rect0

    return SequenceSource(
        format="euroc",
        path=root,
        times=times_s,
        rig=rig,
        read_pair=read_pair,
        files=files,
        poses=poses,
        gt_path=gt_path,
        meta=read_meta(mav.parent),
        route_path=find_route(mav.parent),
        notes=(f"rectified with cv2.stereoRectify (alpha={rectify_alpha:g})",),
    )
