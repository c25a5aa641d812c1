"""Stereo calibration YAML files as robotics tools write them (Kalibr, ORB-SLAM3).

Two layouts are read, both describing the raw (unrectified) pair:

- **Kalibr camchain** (``camchain.yaml`` / ``camchain-imucam.yaml``): ``cam0:`` and
  ``cam1:`` mappings with ``camera_model: pinhole``, ``intrinsics: [fu, fv, cu, cv]``,
  ``distortion_model: radtan`` (or ``none``), ``distortion_coeffs: [k1, k2, p1, p2]``,
  ``resolution: [w, h]``, optional ``rostopic``; ``cam1.T_cn_cnm1`` (4×4) maps cam0
  coordinates to cam1 (``p_cam1 = T_cn_cnm1 · p_cam0``); optional ``cam0.T_cam_imu``
  (``p_cam0 = T_cam_imu · p_imu``).
- **ORB-SLAM3 settings** (OpenCV ``%YAML:1.0``): ``Camera.type: "PinHole"`` with
  ``Camera1.fx/fy/cx/cy/k1/k2/p1/p2[/k3]``, the same for ``Camera2``,
  ``Camera.width``/``Camera.height`` and ``Stereo.T_c1_c2`` (``!!opencv-matrix``, the
  pose of camera 2 in camera 1: ``p_c1 = T_c1_c2 · p_c2``); or ``Camera.type:
  "Rectified"`` with ``Camera1.*`` and the baseline ``Stereo.b`` (m). Optional
  ``IMU.T_b_c1`` (pose of camera 1 in the body frame).
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
import yaml

from jaxloc.data._common import read_text
from jaxloc.data._poses import se3_inverse
from jaxloc.errors import JaxlocError

__all__ = ["StereoCalibration", "read_stereo_calibration"]


@dataclasses.dataclass(frozen=True, eq=False)
class StereoCalibration:
    """A raw stereo pair's calibration (float64).

    **Fields:** `K0`, `K1` (3, 3) pinhole matrices (px); `D0`, `D1` radial-tangential
    coefficients ``[k1, k2, p1, p2(, k3)]``; `size` (width, height) px; `T_c1_c0` (4, 4)
    maps left-camera coordinates to the right camera's (m); `T_c0_body` (4, 4) maps body
    (IMU) coordinates to the left camera's, or None; `topics` (left, right) image topics
    named by the file, or None; `rectified`: the pair needs no remap (no distortion, same
    intrinsics, no rotation, baseline along x); `path`, `layout` (``"kalibr"``,
    ``"orbslam3"``).
    """

    K0: np.ndarray
    D0: np.ndarray
    K1: np.ndarray
    D1: np.ndarray
    size: tuple[int, int]
    T_c1_c0: np.ndarray
    T_c0_body: np.ndarray | None
    topics: tuple[str, str] | None
    path: pathlib.Path
    layout: str

    @property
    def rectified(self) -> bool:
        R, t = self.T_c1_c0[:3, :3], self.T_c1_c0[:3, 3]
        return bool(
            not np.any(self.D0) and not np.any(self.D1) and np.allclose(self.K0, self.K1, rtol=0, atol=1e-9)
            and np.allclose(R, np.eye(3), rtol=0, atol=1e-12) and abs(t[1]) < 1e-12 and abs(t[2]) < 1e-12 and t[0] < 0
        )  # fmt: skip


class _Loader(yaml.SafeLoader):
    """PyYAML with OpenCV's ``!!opencv-matrix`` tag (ORB-SLAM3 files)."""


def _opencv_matrix(loader: yaml.SafeLoader, node: yaml.Node) -> np.ndarray:
    m = loader.construct_mapping(node, deep=True)
    return np.asarray(m["data"], dtype=np.float64).reshape(int(m["rows"]), int(m["cols"]))


_Loader.add_constructor("tag:yaml.org,2002:opencv-matrix", _opencv_matrix)


def _matrix(path: pathlib.Path, value, what: str) -> np.ndarray:
    try:
        T = np.asarray(value, dtype=np.float64).reshape(4, 4)
    except (TypeError, ValueError):
        raise JaxlocError(path, f"{what} must be a 4x4 matrix") from None
    if not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-5):
        raise JaxlocError(path, f"{what} is not a rigid transform (rotation not orthonormal or last row not 0 0 0 1)")
    return T


def _kalibr(path: pathlib.Path, y: dict) -> StereoCalibration:
    cams = []
    for name in ("cam0", "cam1"):
        c = y[name]
        if not isinstance(c, dict):
            raise JaxlocError(path, f"{name} must be a mapping")
        if c.get("camera_model", "pinhole") != "pinhole":
            raise JaxlocError(path, f"{name}: camera model {c.get('camera_model')!r} is not supported (only pinhole)")
        model = c.get("distortion_model", "radtan")
        if model not in ("radtan", "radial-tangential", "none"):
            raise JaxlocError(path, f"{name}: distortion model {model!r} is not supported (only radtan)")
        try:
            fu, fv, cu, cv = (float(v) for v in c["intrinsics"])
            D = np.asarray([float(v) for v in c.get("distortion_coeffs", [0, 0, 0, 0])]) if model != "none" else np.zeros(4)
            W, H = (int(v) for v in c["resolution"])
        except (KeyError, TypeError, ValueError) as e:
            raise JaxlocError(path, f"{name} needs intrinsics [fu, fv, cu, cv] and resolution [w, h] ({e})") from None
        cams.append((np.array([[fu, 0, cu], [0, fv, cv], [0, 0, 1.0]]), D, (W, H), c.get("rostopic")))
    if cams[0][2] != cams[1][2]:
        raise JaxlocError(path, f"cam1 resolution {cams[1][2]} differs from cam0's {cams[0][2]}")
    if "T_cn_cnm1" not in y["cam1"]:
        raise JaxlocError(path, "cam1 needs T_cn_cnm1 (the transform from cam0 to cam1)")
    T_c1_c0 = _matrix(path, y["cam1"]["T_cn_cnm1"], "cam1.T_cn_cnm1")
    T_c0_b = _matrix(path, y["cam0"]["T_cam_imu"], "cam0.T_cam_imu") if "T_cam_imu" in y["cam0"] else None
    topics = (str(cams[0][3]), str(cams[1][3])) if cams[0][3] and cams[1][3] else None
    return StereoCalibration(cams[0][0], cams[0][1], cams[1][0], cams[1][1], cams[0][2], T_c1_c0, T_c0_b, topics, path, "kalibr")


def _orbslam3(path: pathlib.Path, y: dict) -> StereoCalibration:
    kind = str(y.get("Camera.type", "PinHole"))

    def cam(i: int, distortion: bool) -> tuple[np.ndarray, np.ndarray]:
        p = f"Camera{i}."
        try:
            fx, fy, cx, cy = (float(y[p + k]) for k in ("fx", "fy", "cx", "cy"))
            D = [float(y.get(p + k, 0.0)) for k in ("k1", "k2", "p1", "p2")] if distortion else [0.0] * 4
        except (KeyError, TypeError, ValueError) as e:
            raise JaxlocError(path, f"needs {p}fx, fy, cx, cy ({e})") from None
        if distortion and (p + "k3") in y:
            D.append(float(y[p + "k3"]))
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), np.asarray(D)

    try:
        size = (int(y["Camera.width"]), int(y["Camera.height"]))
    except (KeyError, TypeError, ValueError):
        raise JaxlocError(path, "needs Camera.width and Camera.height") from None
    if kind == "PinHole":
        K0, D0 = cam(1, True)
        K1, D1 = cam(2, True)
        if "Stereo.T_c1_c2" not in y:
            raise JaxlocError(path, "needs Stereo.T_c1_c2 (pose of camera 2 in camera 1)")
        T_c1_c0 = se3_inverse(_matrix(path, y["Stereo.T_c1_c2"], "Stereo.T_c1_c2"))  # ORB-SLAM3's c1 is our c0
    elif kind == "Rectified":
        K0, D0 = cam(1, False)
        K1, D1 = K0.copy(), D0.copy()
        try:
            b = float(y["Stereo.b"])
        except (KeyError, TypeError, ValueError):
            raise JaxlocError(path, "a Rectified camera needs the baseline Stereo.b (m)") from None
        T_c1_c0 = np.eye(4)
        T_c1_c0[0, 3] = -b
    else:
        raise JaxlocError(path, f"Camera.type {kind!r} is not supported (PinHole or Rectified)")
    T_c0_b = se3_inverse(_matrix(path, y["IMU.T_b_c1"], "IMU.T_b_c1")) if "IMU.T_b_c1" in y else None
    return StereoCalibration(K0, D0, K1, D1, size, T_c1_c0, T_c0_b, None, path, "orbslam3")


def read_stereo_calibration(path: str | pathlib.Path) -> StereoCalibration:
    """Read a Kalibr camchain or an ORB-SLAM3 stereo settings file (module docstring).

    Raises :class:`JaxlocError` naming the file for a missing file, invalid YAML, a
    layout that is neither, or a missing / malformed field.
    """
    path = pathlib.Path(path)
    text = read_text(path, "stereo calibration file")
    # OpenCV's "%YAML:1.0" directive is not one PyYAML accepts.
    text = "\n".join(line for line in text.splitlines() if not line.startswith("%YAML"))
    try:
        y = yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    except (yaml.YAMLError, KeyError, ValueError) as e:
        raise JaxlocError(path, f"not valid YAML: {str(e).splitlines()[0]}") from None
    if not isinstance(y, dict):
        raise JaxlocError(path, "expected a YAML mapping (Kalibr cam0/cam1 or ORB-SLAM3 Camera1.*)")
    if "cam0" in y and "cam1" in y:
        calib = _kalibr(path, y)
    elif "Camera1.fx" in y:
        calib = _orbslam3(path, y)
    else:
        raise JaxlocError(path, "not a stereo calibration: expected Kalibr 'cam0:'/'cam1:' or ORB-SLAM3 'Camera1.fx'")
    if calib.T_c1_c0[0, 3] >= 0 or abs(calib.T_c1_c0[1, 3]) > abs(calib.T_c1_c0[0, 3]):
        raise JaxlocError(path, "the right camera must sit to the right of the left one (x of T_c1_c0 negative)")
    return calib
