"""Builders of tiny dataset folders for the data tests (KITTI layout, RobotCar, EuRoC).

Everything is synthetic and written into a pytest ``tmp_path``; sizes are tiny so the
tests stay fast. Pure NumPy / OpenCV: the references must not reuse loader code.
"""

from __future__ import annotations

import pathlib

import cv2
import numpy as np

# The RobotCar INS file header exactly as the SDK's gps/ins.csv has it (docs/formats.md).
INS_HEADER = (
    "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,"
    "velocity_north,velocity_east,velocity_down,roll,pitch,yaw"
)


def smooth_colour_image(h: int, w: int, seed: int) -> np.ndarray:
    """(H, W, 3) uint8 BGR with smooth random content (low frequencies only)."""
    rng = np.random.default_rng(seed)
    small = rng.uniform(30, 225, size=(max(h // 8, 2), max(w // 8, 2), 3)).astype(np.float32)
    img = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def mosaic_gbrg(bgr: np.ndarray) -> np.ndarray:
    """(H, W) raw Bayer in GBRG layout: row 0 = G B G B ..., row 1 = R G R G ..."""
    raw = np.empty(bgr.shape[:2], bgr.dtype)
    raw[0::2, 0::2] = bgr[0::2, 0::2, 1]  # G
    raw[0::2, 1::2] = bgr[0::2, 1::2, 0]  # B
    raw[1::2, 0::2] = bgr[1::2, 0::2, 2]  # R
    raw[1::2, 1::2] = bgr[1::2, 1::2, 1]  # G
    return raw


def write_kitti_dir(
    root: pathlib.Path,
    n: int = 4,
    h: int = 24,
    w: int = 32,
    fx: float = 40.0,
    baseline: float = 0.5,
    seed: int = 0,
    poses: bool = True,
) -> pathlib.Path:
    """A hand-written KITTI-layout folder (not through SequenceWriter), n frames."""
    rng = np.random.default_rng(seed)
    for d in ("image_0", "image_1"):
        (root / d).mkdir(parents=True, exist_ok=True)
        for k in range(n):
            cv2.imwrite(str(root / d / f"{k:06d}.png"), rng.integers(0, 256, (h, w), dtype=np.uint8))
    P0 = f"{fx} 0 {w / 2 - 0.5} 0 0 {fx} {h / 2 - 0.5} 0 0 0 1 0"
    P1 = f"{fx} 0 {w / 2 - 0.5} {-fx * baseline} 0 {fx} {h / 2 - 0.5} 0 0 0 1 0"
    (root / "calib.txt").write_text(f"P0: {P0}\nP1: {P1}\n")
    (root / "times.txt").write_text("".join(f"{0.1 * k:.6e}\n" for k in range(n)))
    if poses:
        rows = []
        for k in range(n):
            T = np.eye(4)[:3]
            T[2, 3] = 0.5 * k
            rows.append(" ".join(f"{v:.6e}" for v in T.ravel()))
        (root / "poses.txt").write_text("\n".join(rows) + "\n")
    return root


def write_robotcar_dir(
    root: pathlib.Path,
    times_us: np.ndarray,
    ins_times_us: np.ndarray,
    ins_xyzrpy: np.ndarray,
    h: int = 32,
    w: int = 48,
    seed: int = 0,
) -> dict[int, np.ndarray]:
    """A RobotCar traversal: Bayer GBRG PNGs, stereo.timestamps, gps/ins.csv.

    Returns {timestamp: BGR colour image} of the left camera (the mosaic source).
    ``ins_xyzrpy`` rows are (northing, easting, down, roll, pitch, yaw).
    """
    colours = {}
    for side in ("left", "right"):
        (root / "stereo" / side).mkdir(parents=True, exist_ok=True)
    for k, t in enumerate(times_us):
        for j, side in enumerate(("left", "right")):
            bgr = smooth_colour_image(h, w, seed + 2 * k + j)
            cv2.imwrite(str(root / "stereo" / side / f"{int(t)}.png"), mosaic_gbrg(bgr))
            if side == "left":
                colours[int(t)] = bgr
    (root / "stereo.timestamps").write_text("".join(f"{int(t)} 1\n" for t in times_us))
    (root / "gps").mkdir(exist_ok=True)
    lines = [INS_HEADER]
    for t, (n_, e, d, r, p, y) in zip(ins_times_us, ins_xyzrpy):
        lines.append(
            f"{int(t)},INS_SOLUTION_GOOD,51.76,-1.26,110.0,{n_:.6f},{e:.6f},{d:.6f},30U,"
            f"1.0,0.0,0.0,{r:.12f},{p:.12f},{y:.12f}"
        )
    (root / "gps" / "ins.csv").write_text("\n".join(lines) + "\n")
    return colours
