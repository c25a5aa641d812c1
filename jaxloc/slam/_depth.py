"""Ground-truth depth of synthetic sequences, for the oracle correspondence source.

Synthetic sequences store the left camera's depth as ``depth_0/NNNNNN.png``: 16-bit
PNG, metres × 256 (KITTI's depth convention), 0 = no surface (sky).
"""

from __future__ import annotations

import pathlib

import cv2
import numpy as np

from jaxloc.errors import JaxlocError

__all__ = ["DEPTH_DIR", "DEPTH_SCALE", "read_depth", "write_depth", "invdepth_at"]

DEPTH_DIR = "depth_0"
DEPTH_SCALE = 256.0


def write_depth(path: str | pathlib.Path, depth_m: np.ndarray) -> None:
    """Write a depth map (m; non-finite or <= 0 = invalid) as 16-bit PNG."""
    d = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0.0)
    q = np.clip(np.round(d * DEPTH_SCALE), 0, 65535).astype(np.uint16)
    if not cv2.imwrite(str(path), q):
        raise JaxlocError(path, "cannot write depth PNG")


def read_depth(path: str | pathlib.Path) -> np.ndarray:
    """Depth (m) from a 16-bit PNG; 0 where invalid."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise JaxlocError(path, "missing or unreadable depth PNG (the oracle source needs depth_0/)")
    if img.dtype != np.uint16 or img.ndim != 2:
        raise JaxlocError(path, f"depth PNG must be 16-bit single-channel, got {img.dtype} with shape {img.shape}")
    return img.astype(np.float32) / DEPTH_SCALE


def invdepth_at(depth_m: np.ndarray, height: int, width: int) -> np.ndarray:
    """Inverse depth (1/m) area-averaged to (height, width); 0 where a cell is not fully valid.

    Averaging inverse depth (not depth) over a cell matches how the pixels of the cell
    move with a translating camera to first order.
    """
    valid = (depth_m > 0).astype(np.float32)
    inv = np.where(depth_m > 0, 1.0 / np.maximum(depth_m, 1e-6), 0.0).astype(np.float32)
    num = cv2.resize(inv, (width, height), interpolation=cv2.INTER_AREA)
    den = cv2.resize(valid, (width, height), interpolation=cv2.INTER_AREA)
    out = np.where(den > 0.999, num / np.maximum(den, 1e-6), 0.0)
    return out.astype(np.float32)


def sequence_invdepth(seq_path: pathlib.Path, raw_index: int, height: int, width: int) -> np.ndarray:
    """The oracle's inverse depth of raw frame `raw_index` of a synthetic sequence."""
    return invdepth_at(read_depth(pathlib.Path(seq_path) / DEPTH_DIR / f"{raw_index:06d}.png"), height, width)
