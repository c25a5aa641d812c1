"""Procedural image pairs with exact dense flow, for training and testing the network.

A pair is a stack of layers (a textured background and a few textured objects), each
moved by its own projective map from frame 1 to frame 2 and composited back to front,
so the flow, occlusions and out-of-view pixels are known exactly. Two kinds:

- ``"stereo"``: rectified left→right pairs; every layer is a plane with an affine
  disparity field d(x, y) > 0, the flow is ``(-d, 0)``, objects are nearer (larger d).
- ``"motion"``: consecutive frames; the background moves by a homography (camera
  rotation / translation over a plane, including forward expansion), objects by their
  own similarity transforms (moving cars, pedestrians).

Weather (``preset``) corrupts each image independently, as rain does to a real stereo
rig: haze, rain streaks, refracting lens drops (some static on the lens, hence flow 0
there while the scene flows), lens flare from lights, sensor noise and blur. The
ground-truth flow stays the scene's, so the network must look through the rain and
its confidence must drop where it cannot.

Everything is NumPy/OpenCV on the host (data generation runs beside the jitted step).
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

__all__ = ["FlowPair", "PRESETS", "KINDS", "sample_pair", "corrupt"]

PRESETS = ("clear", "light_rain", "heavy_rain", "night_rain")
KINDS = ("stereo", "motion")


@dataclasses.dataclass(frozen=True)
class FlowPair:
    """Two grayscale images in [0, 1] ``(H, W)`` float32, the flow from 1 to 2 ``(H, W, 2)``
    (px, ``(dx, dy)``) and where it is defined ``(H, W)`` bool (visible in both, in view)."""

    image1: np.ndarray
    image2: np.ndarray
    flow: np.ndarray
    valid: np.ndarray


def _texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Multi-scale smooth noise plus edges (shapes, stripes): matchable at all scales."""
    t = np.zeros((h, w), np.float32)
    for s, a in ((4, 1.0), (12, 0.6), (40, 0.4), (120, 0.3)):
        gh, gw = max(2, h // s), max(2, w // s)
        t += a * cv2.resize(rng.standard_normal((gh, gw)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    t = (t - t.min()) / (np.ptp(t) + 1e-6)
    for _ in range(rng.integers(4, 14)):
        c = float(rng.uniform(0, 1))
        kind = rng.integers(3)
        if kind == 0:
            x0, y0 = rng.integers(0, w), rng.integers(0, h)
            cv2.rectangle(t, (int(x0), int(y0)), (int(x0 + rng.integers(4, 60)), int(y0 + rng.integers(4, 40))), c, -1)
        elif kind == 1:
            cv2.circle(t, (int(rng.integers(0, w)), int(rng.integers(0, h))), int(rng.integers(2, 25)), c, -1)
        else:
            cv2.line(t, (int(rng.integers(0, w)), int(rng.integers(0, h))), (int(rng.integers(0, w)), int(rng.integers(0, h))), c, int(rng.integers(1, 4)))
    if rng.uniform() < 0.3:  # high-frequency stripes (façades, road markings)
        yy, xx = np.mgrid[:h, :w].astype(np.float32)
        ang = rng.uniform(0, np.pi)
        period = rng.uniform(4, 20)
        t = 0.7 * t + 0.3 * (0.5 + 0.5 * np.sin(2 * np.pi * (xx * np.cos(ang) + yy * np.sin(ang)) / period))
    lo, hi = sorted(rng.uniform(0.0, 1.0, 2))
    hi = max(hi, lo + 0.3)
    return (lo + (hi - lo) * np.clip(t, 0, 1)).astype(np.float32)


def _object_mask(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    m = np.zeros((h, w), np.uint8)
    cx, cy = rng.uniform(0, w), rng.uniform(0, h)
    sx, sy = rng.uniform(6, w / 4), rng.uniform(6, h / 2.5)
    if rng.uniform() < 0.5:
        cv2.ellipse(m, (int(cx), int(cy)), (int(sx), int(sy)), float(rng.uniform(0, 180)), 0, 360, 1, -1)
    else:
        n = int(rng.integers(3, 7))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        r = rng.uniform(0.5, 1.0, n)
        pts = np.stack([cx + sx * r * np.cos(ang), cy + sy * r * np.sin(ang)], -1).astype(np.int32)
        cv2.fillPoly(m, [pts], 1)
    return m.astype(bool)


def _similarity(rng: np.random.Generator, cx: float, cy: float, t: float, rot: float, scale: float) -> np.ndarray:
    a = rng.uniform(-rot, rot)
    s = np.exp(rng.uniform(-scale, scale))
    c, si = s * np.cos(a), s * np.sin(a)
    tx, ty = rng.uniform(-t, t, 2)
    # rotate/scale about (cx, cy), then translate
    return np.array([[c, -si, cx - c * cx + si * cy + tx], [si, c, cy - si * cx - c * cy + ty], [0, 0, 1]])


def _layer_maps(rng: np.random.Generator, kind: str, h: int, w: int, n_obj: int, max_disp: float, max_motion: float):
    """3×3 maps (frame-1 px → frame-2 px) of the background and each object."""
    maps = []
    if kind == "stereo":
        # Background plane: disparity grows towards the bottom (the road) or is tilted.
        d0 = rng.uniform(0.5, 0.5 * max_disp)
        dy = rng.uniform(-0.2, 1.0) * (max_disp - d0) / h
        dx = rng.uniform(-0.3, 0.3) * d0 / w
        d0 = max(d0, -min(0.0, dy * h) - min(0.0, dx * w) + 0.5)  # d > 0 everywhere
        maps.append(np.array([[1 - dx, -dy, -d0], [0, 1, 0], [0, 0, 1]]))
        for _ in range(n_obj):
            d = rng.uniform(d0 + 1.0, d0 + max_disp * 0.6)
            sx = rng.uniform(-0.05, 0.05) * d / w
            maps.append(np.array([[1 - sx, 0, -d], [0, 1, 0], [0, 0, 1]]))
    else:
        cx, cy = rng.uniform(0.3 * w, 0.7 * w), rng.uniform(0.3 * h, 0.7 * h)
        H = _similarity(rng, cx, cy, max_motion * rng.uniform(0.1, 1.0), 0.05, 0.12)
        H[2, :2] = rng.normal(0, 2e-4, 2)  # mild perspective (camera rotation about its centre)
        maps.append(H)
        for _ in range(n_obj):
            ox, oy = rng.uniform(0, w), rng.uniform(0, h)
            M = _similarity(rng, ox, oy, max_motion * rng.uniform(0.2, 1.2), 0.1, 0.1)
            maps.append(M if rng.uniform() < 0.8 else H @ M)
    return maps


def _apply(M: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = M[2, 0] * x + M[2, 1] * y + M[2, 2]
    return (M[0, 0] * x + M[0, 1] * y + M[0, 2]) / d, (M[1, 0] * x + M[1, 1] * y + M[1, 2]) / d


def sample_pair(
    rng: np.random.Generator,
    height: int,
    width: int,
    kind: str = "motion",
    preset: str = "clear",
    max_disparity: float = 40.0,
    max_motion: float = 24.0,
    max_objects: int = 4,
) -> FlowPair:
    """One random pair of `kind` ("stereo" | "motion") under weather `preset` (see PRESETS).

    `max_disparity` and `max_motion` (full-res px) bound the flows of the stereo and the
    motion kinds.
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    h, w = height, width
    m = int(max(max_disparity, max_motion) * 1.5) + 8  # canvas margin so frame 2 sees texture
    n_obj = int(rng.integers(0, max_objects + 1))
    maps = _layer_maps(rng, kind, h, w, n_obj, max_disparity, max_motion)
    offs = np.array([[1, 0, m], [0, 1, m], [0, 0, 1]], float)  # frame px -> canvas px
    texs = [_texture(rng, h + 2 * m, w + 2 * m) for _ in maps]
    masks = [np.ones((h + 2 * m, w + 2 * m), bool)] + [
        np.pad(_object_mask(rng, h, w), m) for _ in range(n_obj)
    ]
    img1 = np.zeros((h, w), np.float32)
    img2 = np.zeros((h, w), np.float32)
    id1 = np.zeros((h, w), np.int32)
    id2 = np.zeros((h, w), np.int32)
    for k, (M, tex, mask) in enumerate(zip(maps, texs, masks)):
        t1 = tex[m : m + h, m : m + w]
        k1 = mask[m : m + h, m : m + w]
        # frame 2 at x shows the layer's frame-1 point M^-1 x; cv2 with WARP_INVERSE_MAP
        # samples src(A x), A = offs · M^-1 (frame-2 px -> canvas px).
        A = offs @ np.linalg.inv(M)
        t2 = cv2.warpPerspective(tex, A, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REFLECT)
        k2 = cv2.warpPerspective(mask.astype(np.uint8), A, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP) > 0
        img1 = np.where(k1, t1, img1)
        img2 = np.where(k2, t2, img2)
        id1 = np.where(k1, k, id1)
        id2 = np.where(k2, k, id2)
    yy, xx = np.mgrid[:h, :w].astype(np.float64)
    flow = np.zeros((h, w, 2), np.float32)
    valid = np.zeros((h, w), bool)
    for k, M in enumerate(maps):
        sel = id1 == k
        x2, y2 = _apply(M, xx, yy)
        flow[sel, 0] = (x2 - xx)[sel]
        flow[sel, 1] = (y2 - yy)[sel]
        xi, yi = np.rint(x2).astype(int), np.rint(y2).astype(int)
        inb = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
        vis = np.zeros((h, w), bool)
        vis[inb] = id2[yi[inb], xi[inb]] == k
        valid |= sel & vis
    # Photometric change between the frames (exposure, gamma).
    gain = np.exp(rng.normal(0, 0.08))
    gamma = np.exp(rng.normal(0, 0.08))
    img2 = np.clip(gain * img2, 0, 1) ** gamma
    img1 = corrupt(rng, img1, preset)
    img2 = corrupt(rng, img2, preset)
    return FlowPair(img1.astype(np.float32), img2.astype(np.float32), flow, valid)


_PRESET_LEVELS = {  # haze, streaks, drops, flare prob, noise, blur
    "clear": (0.0, 0, 0, 0.0, 0.005, 0.0),
    "light_rain": (0.1, 40, 4, 0.2, 0.01, 0.4),
    "heavy_rain": (0.3, 200, 14, 0.5, 0.02, 1.0),
    "night_rain": (0.2, 120, 10, 0.9, 0.04, 0.8),
}


def corrupt(rng: np.random.Generator, img: np.ndarray, preset: str) -> np.ndarray:
    """Weather corruption of one grayscale image in [0, 1] (independent per image)."""
    if preset not in _PRESET_LEVELS:
        raise ValueError(f"preset must be one of {PRESETS}, got {preset!r}")
    haze, n_streak, n_drop, p_flare, noise, blur = _PRESET_LEVELS[preset]
    h, w = img.shape
    out = img.astype(np.float32)
    if preset == "night_rain":
        out = 0.35 * out**1.5
    if blur > 0:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.2, 1.0) * blur + 0.3)
    if haze > 0:
        a = rng.uniform(0.5, 0.9)
        hz = rng.uniform(0.3, 1.0) * haze
        out = out * (1 - hz) + hz * a
    if n_streak:
        layer = np.zeros((h, w), np.float32)
        ang = rng.uniform(-0.4, 0.4)
        for _ in range(int(rng.integers(n_streak // 2, n_streak + 1))):
            x, y = rng.uniform(0, w), rng.uniform(0, h)
            L = rng.uniform(3, 15)
            cv2.line(layer, (int(x), int(y)), (int(x + L * np.sin(ang)), int(y + L * np.cos(ang))), float(rng.uniform(0.1, 0.35)), 1)
        out = out + cv2.GaussianBlur(layer, (0, 0), 0.6)
    if n_drop:
        # Lens drops act as small inverted, blurred lenses of their surroundings.
        for _ in range(int(rng.integers(n_drop // 2, n_drop + 1))):
            r = int(rng.uniform(2, 0.12 * min(h, w) + 3))
            cx, cy = int(rng.uniform(0, w)), int(rng.uniform(0, h))
            x0, x1, y0, y1 = max(0, cx - r), min(w, cx + r + 1), max(0, cy - r), min(h, cy + r + 1)
            if x1 - x0 < 2 or y1 - y0 < 2:
                continue
            patch = cv2.GaussianBlur(out[y0:y1, x0:x1][::-1, ::-1].copy(), (0, 0), max(1.0, r / 3))
            yy, xx = np.mgrid[y0:y1, x0:x1]
            disk = ((xx - cx) ** 2 + (yy - cy) ** 2) <= r * r
            out[y0:y1, x0:x1] = np.where(disk, 0.8 * patch + 0.2 * rng.uniform(0.3, 1.0), out[y0:y1, x0:x1])
    if p_flare and rng.uniform() < p_flare:
        yy, xx = np.mgrid[:h, :w].astype(np.float32)
        cx, cy = rng.uniform(0, w), rng.uniform(0, 0.7 * h)
        s = rng.uniform(0.05, 0.3) * w
        out = out + rng.uniform(0.3, 1.0) * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * s * s))
    out = out + rng.normal(0, noise, out.shape).astype(np.float32)
    return np.clip(out, 0, 1).astype(np.float32)
