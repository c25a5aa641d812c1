"""Whether the camera stands still, read from the images alone (host side).

A VO that starts each frame from a constant-velocity prediction can creep at rest: where
the scene constrains the motion along the optical axis weakly (rain, night, a distant
view), the tracker stays near the prediction, the prediction carries the last frame's
motion on, and the estimate drifts at a speed it feeds itself. On the rendered drives the
learned VO creeps 0.01 → 0.2 m/frame over a 45-frame stop. The VO's own speed cannot
say the car stopped, so the test compares the images over two time gaps instead (see
:func:`image_growth`); the rest heuristic (``heuristics.use_rest_hold``) reads it.
"""

from __future__ import annotations

import collections

import cv2
import numpy as np

__all__ = ["ImageHistory", "image_growth"]

# Gaussian blur (px) before differencing: sensor noise and 8-bit steps are smoothed
# out, edges of a few pixels stay; the strongest-gradient fifth of the pixels are those
# where a motion shows in the intensity (flat road and sky change little either way).
_BLUR_SIGMA = 1.0
_EDGE_SHARE = 0.2
# the change is the lower quartile over those pixels, not the median: a vehicle that
# drives off beside a car waiting at a junction covered the larger part of the edges on
# a rendered rain drive (the median read 1.3-1.5 there, the quartile 1.0-1.3); anything
# that moves covers fewer than three quarters of them, and a moving camera moves all
_QUANTILE = 0.25
# the quartiles' ratio needs a denominator: an exact repeat (a stalled camera) gives
# 0/0 or x/0, read as no rest unless nothing changed over the long gap either
_TINY = 1e-6


def _smooth(img: np.ndarray) -> np.ndarray:
    return cv2.GaussianBlur(np.asarray(img, np.float32), (0, 0), _BLUR_SIGMA)


def _edges(img: np.ndarray) -> np.ndarray:
    g = np.hypot(cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)).ravel()
    k = int((1.0 - _EDGE_SHARE) * g.size)
    return g >= np.partition(g, k)[k]


def _ratio(now: np.ndarray, prev: np.ndarray, back: np.ndarray) -> float:
    sel = _edges(now)
    now = now.ravel()[sel]
    d1 = float(np.quantile(np.abs(now - prev.ravel()[sel]), _QUANTILE))
    dk = float(np.quantile(np.abs(now - back.ravel()[sel]), _QUANTILE))
    if dk <= _TINY:
        return 0.0
    return dk / max(d1, _TINY)


class ImageHistory:
    """The last `gap` present stereo frames, smoothed (what :func:`image_growth` compares
    the next frames with); carry it from one chunk of a sequence to the next."""

    def __init__(self, gap: int):
        if gap < 2:
            raise ValueError(f"gap must be >= 2 frames, got {gap}")
        self.gap = gap
        self.frames: collections.deque[tuple[np.ndarray, np.ndarray]] = collections.deque(maxlen=gap)


def image_growth(left: np.ndarray, right: np.ndarray, present: np.ndarray, history: ImageHistory) -> np.ndarray:
    """(n,) float32: per frame of the stacked (n, H, W) `left`/`right` in [0, 1], how much
    more the image changed since the frame ``history.gap`` present frames back than since
    the previous one — the ratio of the lower quartiles of the absolute differences over
    the frame's strongest-gradient fifth of pixels, after a 1 px Gaussian blur; the
    larger over the two cameras.

    A static scene under independent per-frame noise changes as much over one frame as
    over many (ratio 1), as long as what moves in it covers less than three quarters of
    those pixels; a camera moving by a sub-pixel image motion per frame changes in
    proportion to the gap (ratio ``gap``), saturating towards 1 as the motion grows past
    the blurred edges' width. ``inf`` where fewer than ``gap`` present frames precede (the
    start of a sequence) and on absent frames (`present` False: chunk padding, a missing
    frame), which do not enter the history. `history` is updated in place.
    """
    n = left.shape[0]
    out = np.full(n, np.inf, np.float32)
    for k in range(n):
        if not present[k]:
            continue
        now = (_smooth(left[k]), _smooth(right[k]))
        h = history.frames
        if len(h) == history.gap:
            out[k] = max(_ratio(now[c], h[-1][c], h[0][c]) for c in range(2))
        h.append(now)
    return out
