"""Dense classical correspondences with OpenCV, sampled on the 1/8 feature grid.

Two host-side estimators, each with a consistency check that doubles as confidence:

- :func:`stereo_disparity`: semi-global block matching (``cv2.StereoSGBM``, MODE_SGBM_3WAY)
  of a rectified pair, with a left–right check: the right view's disparity (SGBM of the
  horizontally mirrored pair) must agree with the left's at the matched pixel to
  `lr_tol_px`. Holes and failed checks are invalid.
- :func:`dense_flow`: DIS optical flow (``cv2.DISOpticalFlow``, the MEDIUM preset) in both
  directions, with a forward–backward check: ``|f(p) + b(p + f(p))| < fb_tol_px``.

:func:`block_targets` pools a full-resolution correspondence field to the 1/8 grid the
VO works on: per 8×8 cell the mean of the consistent pixels' displacement (cell ``k``
covers pixels ``8k .. 8k+7``, so a displacement at full resolution is one eighth of it
at 1/8) and the fraction of consistent pixels as the confidence.

Everything here is NumPy/OpenCV on the host: the VO calls it through
``jax.pure_callback`` (:class:`jaxloc.slam.ClassicalSource`), training-data builders
call it directly.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

__all__ = ["ClassicalConfig", "stereo_disparity", "dense_flow", "block_targets", "to_uint8"]


@dataclasses.dataclass(frozen=True)
class ClassicalConfig:
    """Parameters of the classical estimators (the ``classical:`` section of a method).

    - `max_disparity_frac`: SGBM's disparity range as a fraction of the image width
      (rounded up to a multiple of 16): 0.2 covers 2.5 m at KITTI's fx·b = 387 px·m
      at 1226 px and any width (disparity scales with width).
    - `block_size`: SGBM's matching block (odd, px).
    - `lr_tol_px`: left–right disparity agreement (px at the working resolution).
    - `fb_tol_px`: forward–backward flow agreement (px at the working resolution).
    - `min_valid_frac`: a 1/8 cell with fewer consistent pixels than this has confidence 0.
    """

    max_disparity_frac: float = 0.2
    block_size: int = 5
    lr_tol_px: float = 1.0
    fb_tol_px: float = 1.0
    min_valid_frac: float = 0.25

    def __post_init__(self):
        if not 0 < self.max_disparity_frac <= 1:
            raise ValueError(f"max_disparity_frac must be in (0, 1], got {self.max_disparity_frac}")
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise ValueError(f"block_size must be odd and >= 1, got {self.block_size}")
        if self.lr_tol_px <= 0 or self.fb_tol_px <= 0:
            raise ValueError("lr_tol_px and fb_tol_px must be > 0")
        if not 0 <= self.min_valid_frac <= 1:
            raise ValueError(f"min_valid_frac must be in [0, 1], got {self.min_valid_frac}")


def to_uint8(img: np.ndarray) -> np.ndarray:
    """A [0, 1] float image as uint8 (what OpenCV's matchers take)."""
    return np.clip(np.rint(np.asarray(img, np.float32) * 255.0), 0, 255).astype(np.uint8)


def _sgbm(width: int, cfg: ClassicalConfig) -> "cv2.StereoSGBM":
    n = int(np.ceil(cfg.max_disparity_frac * width / 16.0)) * 16
    b = cfg.block_size
    return cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=max(n, 16), blockSize=b, P1=8 * b * b, P2=32 * b * b,
        disp12MaxDiff=-1, uniquenessRatio=10, speckleWindowSize=50, speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )  # fmt: skip


def stereo_disparity(left: np.ndarray, right: np.ndarray, cfg: ClassicalConfig = ClassicalConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Left-view disparity (px, ``u_left - u_right`` > 0) and its validity, ``(H, W)`` each.

    `left`, `right`: rectified grayscale images (uint8, or float in [0, 1]).
    """
    L = left if left.dtype == np.uint8 else to_uint8(left)
    R = right if right.dtype == np.uint8 else to_uint8(right)
    H, W = L.shape
    m = _sgbm(W, cfg)
    dl = m.compute(L, R).astype(np.float32) / 16.0  # fixed point, 4 fractional bits
    # the right view's disparity: SGBM of the mirrored pair (right as the reference)
    dr = m.compute(np.ascontiguousarray(R[:, ::-1]), np.ascontiguousarray(L[:, ::-1])).astype(np.float32)[:, ::-1] / 16.0
    valid = dl > 0
    xs = np.arange(W, dtype=np.float32)[None, :]
    xr = np.rint(xs - dl).astype(np.int64)
    inside = valid & (xr >= 0) & (xr < W)
    rows = np.broadcast_to(np.arange(H)[:, None], (H, W))
    d_back = np.where(inside, dr[rows, np.clip(xr, 0, W - 1)], -1.0)
    valid = inside & (d_back > 0) & (np.abs(d_back - dl) <= cfg.lr_tol_px)
    return np.where(valid, dl, 0.0).astype(np.float32), valid


_DIS: dict = {}


def _dis() -> "cv2.DISOpticalFlow":
    # one instance per thread of use is enough: calc() keeps no state between calls
    if "dis" not in _DIS:
        _DIS["dis"] = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    return _DIS["dis"]


def dense_flow(image1: np.ndarray, image2: np.ndarray, cfg: ClassicalConfig = ClassicalConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Flow 1 → 2 (px, ``(H, W, 2)`` as ``(dx, dy)``) and its forward–backward validity ``(H, W)``."""
    a = image1 if image1.dtype == np.uint8 else to_uint8(image1)
    b = image2 if image2.dtype == np.uint8 else to_uint8(image2)
    dis = _dis()
    fw = dis.calc(a, b, None)
    bw = dis.calc(b, a, None)
    H, W = a.shape
    ys, xs = np.mgrid[:H, :W].astype(np.float32)
    mx, my = xs + fw[..., 0], ys + fw[..., 1]
    back = cv2.remap(bw, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    err = np.linalg.norm(fw + back, axis=-1)
    inside = (mx >= 0) & (mx <= W - 1) & (my >= 0) & (my <= H - 1)
    valid = inside & np.isfinite(err) & (err < cfg.fb_tol_px)
    return fw.astype(np.float32), valid


def block_targets(disp: np.ndarray, valid: np.ndarray, min_valid_frac: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """Pool a full-resolution displacement field to the 1/8 grid.

    `disp`: ``(H, W, 2)`` displacement (px) of each pixel, `valid`: ``(H, W)``. Returns
    ``(target (h, w, 2), confidence (h, w))``: the cell's coordinates plus the mean valid
    displacement / 8 (1/8 px), and the fraction of valid pixels (0 below
    `min_valid_frac`, where the target is the cell itself).
    """
    H, W, _ = disp.shape
    s = 8
    h, w = H // s, W // s
    v = valid[: h * s, : w * s].reshape(h, s, w, s).astype(np.float32)
    d = (disp[: h * s, : w * s] * valid[: h * s, : w * s, None]).reshape(h, s, w, s, 2)
    n = v.sum((1, 3))
    frac = n / (s * s)
    mean = d.sum((1, 3)) / np.maximum(n, 1.0)[..., None] / s
    ok = frac >= min_valid_frac
    ys, xs = np.mgrid[:h, :w].astype(np.float32)
    grid = np.stack([xs, ys], -1)
    target = grid + np.where(ok[..., None], mean, 0.0)
    return target.astype(np.float32), np.where(ok, frac, 0.0).astype(np.float32)
