"""Exactly labelled motion pairs made from one real stereo frame.

A real frame with a dense depth (left–right-checked SGBM, ``train/make_real_bank.py``)
is a 2.5-D scene. Moving the camera by a sampled rigid motion and re-rendering that
scene gives a second image whose flow from the first is known exactly where the depth
is measured: the recipe of learning optical flow from still images. Unlike the real
bank's temporal pairs, whose labels are only as good as ORB-VO's poses and hold only on
the static scene, these labels are exact by construction, every motion a car makes
(turns, lateral drift, reversing) can be drawn, and the texture is real.

How the second image is made (all at the clip's stored size, before any crop):

1. Depth holes (sky, occlusion shadows, textureless patches) are filled with the
   nearest measured depth so that every pixel can move; only measured pixels get labels.
2. The target depth is a z-buffer: every source point, on a grid supersampled 4× per
   axis (so that forward motion's up to 4× magnification of the near road leaves no
   cracks), is splatted to the pixel nearest its projection; the nearest point wins.
   Splatting to the 4 pixels around each projection instead would grow every
   foreground edge by a pixel over what it hides.
3. Each target pixel with a depth is back-projected, moved into the source camera and
   sampled there bilinearly (``cv2.remap``), so textures stay sharp.
4. Disocclusions and pixels that come from outside the source view are holes, filled
   by OpenCV inpainting (Telea); no label ever points into one.

A source pixel's label is valid where its depth was measured, it lands in the target
view in front of the camera, the target pixel it lands on is not a hole, and it is not
hidden there: the target pixel maps back through the z-buffer to within `back_tol_px`
of it (a forward–backward check; an occluder maps back to itself, a disparity away).
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

__all__ = ["StillPair", "still_pair", "sample_motion"]

# Splatting on a grid 4x finer per axis, to the nearest pixel: points 1/4 px apart
# stay at most 1 px apart while the source is magnified up to 4x, which forward motion
# of 3 m gives at 4 m depth (the near road), so no target pixel between them is missed.
_SUPERSAMPLE = 4
# Points nearer than this (m) in the target camera are behind it or about to be.
_MIN_DEPTH = 0.3


@dataclasses.dataclass(frozen=True)
class StillPair:
    """`image2` (H, W) float32 in [0, 1]: the source image seen from the moved camera;
    `flow` (H, W, 2) px from source to target; `valid` (H, W) bool where `flow` is exact;
    `holes` (H, W) bool: target pixels that no source point reaches (inpainted);
    `depth2` (H, W) float32 m: the target's z-buffer, 0 at holes."""

    image2: np.ndarray
    flow: np.ndarray
    valid: np.ndarray
    holes: np.ndarray
    depth2: np.ndarray


def _filled(invdepth: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Inverse depth with every invalid pixel given its nearest valid pixel's value."""
    if valid.all():
        return invdepth.astype(np.float32)
    if not valid.any():
        raise ValueError("the frame has no valid depth")
    # distanceTransform measures to the nearest zero pixel: the valid ones are the zeros.
    _, labels = cv2.distanceTransformWithLabels((~valid).astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    ys, xs = np.nonzero(valid)
    lut = np.zeros(labels.max() + 1, np.float32)
    lut[labels[ys, xs]] = invdepth[ys, xs]
    return np.where(valid, invdepth, lut[labels]).astype(np.float32)


def _project(K: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    z = X[..., 2]
    zs = np.where(np.abs(z) < 1e-9, 1e-9, z)
    return K[0, 0] * X[..., 0] / zs + K[0, 2], K[1, 1] * X[..., 1] / zs + K[1, 2], z


def _backproject(K: np.ndarray, u: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
    return np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)


def still_pair(
    image: np.ndarray,
    invdepth: np.ndarray,
    valid: np.ndarray,
    intrinsics: np.ndarray,
    T_2_1: np.ndarray,
    back_tol_px: float = 1.0,
) -> StillPair:
    """Render `image` (H, W) in [0, 1] from a camera moved by `T_2_1` (4×4, source-camera
    points to target-camera points, x₂ = R x₁ + t) over the scene of `invdepth` (H, W,
    1/m) measured where `valid`; `intrinsics` fx fy cx cy (px). See the module docstring."""
    H, W = image.shape
    K = np.array([[intrinsics[0], 0, intrinsics[2]], [0, intrinsics[1], intrinsics[3]], [0, 0, 1]], np.float64)
    R, t = np.asarray(T_2_1, np.float64)[:3, :3], np.asarray(T_2_1, np.float64)[:3, 3]
    inv = np.maximum(_filled(np.asarray(invdepth, np.float32), np.asarray(valid, bool)), 1e-4)  # 1e-4: 10 km, "infinity"

    # 2. z-buffer of the target from a supersampled source grid.
    s = _SUPERSAMPLE
    vs, us = np.mgrid[0 : H * s, 0 : W * s].astype(np.float64)
    us, vs = (us + 0.5) / s - 0.5, (vs + 0.5) / s - 0.5  # sub-pixel centres in source px
    inv_s = cv2.resize(inv, (W * s, H * s), interpolation=cv2.INTER_NEAREST).astype(np.float64)
    X2 = _backproject(K, us, vs, 1.0 / inv_s) @ R.T + t
    u2, v2, z2 = _project(K, X2)
    front = z2 > _MIN_DEPTH
    zbuf = np.full(H * W, np.inf)
    iu, iv = np.rint(u2), np.rint(v2)
    ok = front & (iu >= 0) & (iu < W) & (iv >= 0) & (iv < H)
    np.minimum.at(zbuf, (iv[ok] * W + iu[ok]).astype(np.int64), z2[ok])
    zbuf = zbuf.reshape(H, W)

    # 3. Sample the source where each covered target pixel comes from.
    pv, pu = np.mgrid[0:H, 0:W].astype(np.float64)  # pixel centres, of the target here and of the source in 4.
    covered = np.isfinite(zbuf)
    X1 = (_backproject(K, pu, pv, np.where(covered, zbuf, 1.0)) - t) @ R  # R^T (x2 - t), row vectors
    u1, v1, z1 = _project(K, X1)
    holes = ~covered | (z1 <= 0) | (u1 < -0.5) | (u1 > W - 0.5) | (v1 < -0.5) | (v1 > H - 0.5)
    img = np.asarray(image, np.float32)
    image2 = cv2.remap(img, u1.astype(np.float32), v1.astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    if holes.any():  # on 8 bits: OpenCV's Telea on float32 images leaves stripes in large holes
        filled = cv2.inpaint(np.round(np.clip(image2, 0, 1) * 255).astype(np.uint8), holes.astype(np.uint8), 3, cv2.INPAINT_TELEA)
        image2 = np.where(holes, filled.astype(np.float32) / 255.0, image2)

    # 4. Labels on the source pixels.
    Y2 = _backproject(K, pu, pv, 1.0 / inv.astype(np.float64)) @ R.T + t
    x2, y2, d2 = _project(K, Y2)
    flow = np.stack([x2 - pu, y2 - pv], -1).astype(np.float32)
    ru, rv = np.rint(x2), np.rint(y2)
    inside = (d2 > _MIN_DEPTH) & (ru >= 0) & (ru < W) & (rv >= 0) & (rv < H)
    ri = np.where(inside, rv * W + ru, 0).astype(np.int64)
    # Seen, not hidden: the target pixel it lands on maps back (through the z-buffer's
    # depth) to within `back_tol_px` of it. An occluder's depth maps back to the
    # occluder, one disparity away; a depth test would also fail on steep surfaces (the
    # road near the horizon changes depth by ~5 % per pixel at 30 m).
    back = np.hypot(u1.reshape(-1)[ri].reshape(H, W) - pu, v1.reshape(-1)[ri].reshape(H, W) - pv)
    seen = inside & ~holes.reshape(-1)[ri].reshape(H, W) & (back <= back_tol_px)
    ok = np.asarray(valid, bool) & seen
    return StillPair(
        np.clip(image2, 0.0, 1.0).astype(np.float32), flow, ok, holes, np.where(holes, 0.0, zbuf).astype(np.float32)
    )


def sample_motion(rng: np.random.Generator, max_forward_m: float, max_yaw_deg: float) -> np.ndarray:
    """A car's camera motion between two frames as ``T_2_1`` (4×4; camera axes x right,
    y down, z forward): forward travel U(−1, 1)·`max_forward_m` (both directions, as a
    temporal pair is drawn either way), yaw U(−1, 1)·`max_yaw_deg`; lateral drift N(0,
    0.05 + 0.05·|forward|) m, height N(0, 0.03) m, pitch and roll N(0, 0.5°) each
    (suspension and road slope)."""
    fwd = float(rng.uniform(-1.0, 1.0)) * max_forward_m
    yaw = np.deg2rad(float(rng.uniform(-1.0, 1.0)) * max_yaw_deg)
    pitch, roll = np.deg2rad(rng.normal(0.0, 0.5, 2))
    # Camera-1 -> camera-2 pose of a camera that moved by (x, y, z) and turned: x2 = R^T (x1 - c).
    c = np.array([rng.normal(0.0, 0.05 + 0.05 * abs(fwd)), rng.normal(0.0, 0.03), fwd])
    Rz, _ = cv2.Rodrigues(np.array([0.0, 0.0, roll]))
    Ry, _ = cv2.Rodrigues(np.array([0.0, yaw, 0.0]))
    Rx, _ = cv2.Rodrigues(np.array([pitch, 0.0, 0.0]))
    R_1_2 = Ry @ Rx @ Rz  # camera 2's axes in camera 1
    T = np.eye(4)
    T[:3, :3] = R_1_2.T
    T[:3, 3] = -R_1_2.T @ c
    return T
