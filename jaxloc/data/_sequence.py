"""`StereoSequence`: a lazily read, rectified stereo sequence at a working resolution.

Loaders (``_kitti``, ``_robotcar``, ``_euroc``, ``_rosbag``) turn a dataset folder (or bag) into a
:class:`SequenceSource` (native-resolution reader, timestamps, rig, GT); a
:class:`StereoSequence` selects frames from it (start, stride, max frames), resizes to
the working resolution and streams fixed-size chunks for ``lax.scan``. Nothing but the
current chunk is held in memory.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import pathlib
from collections.abc import Callable, Iterator
from typing import NamedTuple

import cv2
import numpy as np
from jaxtyping import Float32

from jaxloc.data._common import warn
from jaxloc.data._poses import path_length, rebase
from jaxloc.errors import JaxlocError
from jaxloc.geometry import StereoRig

__all__ = ["SequenceSource", "StereoSequence", "FrameChunk"]


@dataclasses.dataclass(frozen=True, eq=False)
class SequenceSource:
    """What a loader found in a dataset folder, at native (rectified) resolution.

    **Fields:**

    - `format`: ``"kitti"``, ``"robotcar"``, ``"euroc"`` or ``"rosbag"``.
    - `path`: the folder that was opened.
    - `times`: (M,) float64 seconds, strictly increasing.
    - `rig`: the rectified rig at native resolution.
    - `read_pair`: raw index -> (left, right) rectified grayscale float32 (H, W) in [0, 1].
    - `files`: raw index -> (left file, right file), for messages and tools.
    - `poses`: (M, 4, 4) float64 poses of the (rectified) left camera in some world
      frame, NaN rows where GT does not cover the frame; or None.
    - `gt_path`: the file the GT came from, or None.
    - `meta`: ``meta.json`` contents ({} when absent); `route_path`: a route file or None.
    - `notes`: loader remarks for ``jaxloc info`` (distortion handling, GT source...).
    """

    format: str
    path: pathlib.Path
    times: np.ndarray
    rig: StereoRig
    read_pair: Callable[[int], tuple[np.ndarray, np.ndarray]]
    files: list[tuple[pathlib.Path, pathlib.Path]]
    poses: np.ndarray | None = None
    gt_path: pathlib.Path | None = None
    meta: dict = dataclasses.field(default_factory=dict)
    route_path: pathlib.Path | None = None
    notes: tuple[str, ...] = ()


class FrameChunk(NamedTuple):
    """``n`` consecutive frames stacked for a ``lax.scan``.

    **Fields:** `left`, `right`: (n, H, W) float32 in [0, 1]; `times`: (n,) float64 s;
    `index`: (n,) int64 frame indices into the sequence; `valid`: (n,) bool, False on the
    padding that fills the last chunk (a repeat of the last frame).
    """

    left: np.ndarray
    right: np.ndarray
    times: np.ndarray
    index: np.ndarray
    valid: np.ndarray


def _target_size(
    h: int, w: int, size: tuple[int, int] | Callable[[int, int], tuple[int, int]] | None, scale: float | None, path: pathlib.Path
) -> tuple[int, int]:
    if size is not None and scale is not None:
        raise JaxlocError(path, "give either a working size or a scale, not both")
    if callable(size):
        size = size(h, w)
    if size is not None:
        hh, ww = (int(v) for v in size)
    elif scale is not None:
        if not scale > 0:
            raise JaxlocError(path, f"scale must be positive, got {scale}")
        hh, ww = int(round(h * scale)), int(round(w * scale))
    else:
        hh, ww = h, w
    if hh < 1 or ww < 1:
        raise JaxlocError(path, f"working size {hh}x{ww} (height x width) is empty")
    return hh, ww


class StereoSequence:
    """A rectified stereo sequence: frames read on demand, resized to a working size.

    Frame ``i`` of the sequence is raw frame ``start + i · stride`` of the dataset.

    **Attributes:**

    - `format`, `path`: the loader's name and the folder.
    - `rig`: :class:`jaxloc.geometry.StereoRig` at the working resolution (intrinsics
      scaled with the pixel-centre convention, then cropped at the bottom/right to a
      multiple of `multiple_of`, which leaves them unchanged). `native_rig`: before.
    - `times`: (N,) float64 seconds (the dataset's clock: KITTI relative, RobotCar and
      EuRoC UNIX time).
    - `poses`: (N, 4, 4) float64 GT ``T_world_cam0`` of the left camera, world = the
      left camera of frame 0 (so ``poses[0]`` is the identity); None without GT, or when
      the GT does not cover every selected frame (with a warning naming the frames
      that have it).
    - `indices`: (N,) raw frame indices. `meta`: dict from ``meta.json``. `route_path`:
      ``route.geojson`` / ``route.gpx`` / ``route.json`` or None.

    **Arguments:** `source` from a loader; `start` (first raw frame), `stride`,
    `max_frames`; `size` = (height, width), or a function of the native (height, width)
    giving it (:meth:`jaxloc.slam.MethodConfig.working_size`), or `scale` for the working
    resolution (cv2.INTER_AREA when shrinking, bilinear when enlarging); `multiple_of` crops the
    working image so both sides divide by it (8 for stride-8 feature maps);
    `noise_sigma` > 0 adds Gaussian sensor noise of that standard deviation (intensity in
    [0, 1]) to both native images before resizing, drawn from `noise_seed` and the raw
    frame index (the same frame gets the same noise however it is read), then clipped
    to [0, 1]. Evaluation uses it for seeded repeats (``jaxloc eval --repeats``).
    """

    def __init__(
        self,
        source: SequenceSource,
        *,
        start: int = 0,
        stride: int = 1,
        max_frames: int | None = None,
        size: tuple[int, int] | Callable[[int, int], tuple[int, int]] | None = None,
        scale: float | None = None,
        multiple_of: int = 1,
        noise_sigma: float = 0.0,
        noise_seed: int = 0,
    ):
        path = source.path
        if not (np.isfinite(noise_sigma) and noise_sigma >= 0):
            raise JaxlocError(path, f"noise_sigma must be >= 0, got {noise_sigma}")
        self._noise = (float(noise_sigma), int(noise_seed))
        m = len(source.times)
        if int(stride) < 1:
            raise JaxlocError(path, f"stride must be >= 1, got {stride}")
        if not 0 <= int(start) < m:
            raise JaxlocError(path, f"start frame {start} is outside the sequence's {m} frames (0..{m - 1})")
        if max_frames is not None and int(max_frames) < 1:
            raise JaxlocError(path, f"max_frames must be >= 1, got {max_frames}")
        if int(multiple_of) < 1:
            raise JaxlocError(path, f"multiple_of must be >= 1, got {multiple_of}")
        idx = np.arange(int(start), m, int(stride), dtype=np.int64)
        if max_frames is not None:
            idx = idx[: int(max_frames)]
        self._source = source
        self.format: str = source.format
        self.path: pathlib.Path = source.path
        self.meta: dict = source.meta
        self.route_path: pathlib.Path | None = source.route_path
        self.gt_path: pathlib.Path | None = source.gt_path
        self.notes: tuple[str, ...] = source.notes
        self.indices: np.ndarray = idx
        self.times: np.ndarray = np.asarray(source.times, dtype=np.float64)[idx]
        self.native_rig: StereoRig = source.rig

        h0, w0 = source.rig.height, source.rig.width
        hr, wr = _target_size(h0, w0, size, scale, path)
        mo = int(multiple_of)
        hc, wc = hr - hr % mo, wr - wr % mo
        if hc < 1 or wc < 1:
            raise JaxlocError(path, f"working size {hr}x{wr} has no multiple of {mo}")
        self._resize = (hr, wr) if (hr, wr) != (h0, w0) else None
        self._crop = (hc, wc)
        resized = source.rig.resized(hr, wr) if self._resize else source.rig
        self.rig: StereoRig = StereoRig(resized.cam, resized.baseline, hc, wc)

        self.poses: np.ndarray | None = None
        if source.poses is not None:
            sel = source.poses[idx]
            ok = np.isfinite(sel).all(axis=(1, 2))
            if ok.all():
                self.poses = rebase(sel)
            else:
                have = np.flatnonzero(ok)
                span = f"frames {have[0]}..{have[-1]}" if have.size else "no frame"
                warn(
                    source.gt_path or path,
                    f"ground truth covers {span} of the {len(idx)} selected; GT dropped "
                    "(choose start / max_frames inside the GT's time span)",
                )

    # -- size and metadata ---------------------------------------------------------
    def __len__(self) -> int:
        return int(self.indices.shape[0])

    @property
    def height(self) -> int:
        return self.rig.height

    @property
    def width(self) -> int:
        return self.rig.width

    @property
    def duration(self) -> float:
        """Seconds from the first to the last selected frame."""
        return float(self.times[-1] - self.times[0]) if len(self) else 0.0

    @property
    def has_gt(self) -> bool:
        return self.poses is not None

    def gt_path_length(self) -> float | None:
        """Length (m) of the GT path of the left camera over the selected frames, or None."""
        return None if self.poses is None else path_length(self.poses)

    def files(self, i: int) -> tuple[pathlib.Path, pathlib.Path]:
        """The (left, right) image files of frame ``i``."""
        return self._source.files[int(self.indices[self._check(i)])]

    def __repr__(self) -> str:
        return (
            f"StereoSequence(format={self.format!r}, path='{self.path}', frames={len(self)}, "
            f"size={self.height}x{self.width}, gt={self.has_gt})"
        )

    # -- frames ----------------------------------------------------------------------
    def _check(self, i: int) -> int:
        n = len(self)
        i = int(i)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"frame {i} out of range for a sequence of {n} frames")
        return i

    def _prepare(self, img: np.ndarray) -> np.ndarray:
        if self._resize is not None:
            hr, wr = self._resize
            shrink = hr <= img.shape[0] and wr <= img.shape[1]
            img = cv2.resize(img, (wr, hr), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        hc, wc = self._crop
        return np.ascontiguousarray(img[:hc, :wc], dtype=np.float32)

    def frame(self, i: int) -> tuple[Float32[np.ndarray, "H W"], Float32[np.ndarray, "H W"]]:
        """Frame ``i`` as (left (H, W), right (H, W)) float32 grayscale in [0, 1], rectified."""
        raw = int(self.indices[self._check(i)])
        left, right = self._source.read_pair(raw)
        sigma, seed = self._noise
        if sigma > 0:
            rng = np.random.default_rng((seed, raw))
            left, right = (np.clip(im + rng.normal(0.0, sigma, im.shape), 0.0, 1.0).astype(np.float32) for im in (left, right))
        return self._prepare(left), self._prepare(right)

    def __getitem__(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        return self.frame(i)

    def __iter__(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        for i in range(len(self)):
            yield self.frame(i)

    def read_chunk(self, first: int, n: int, pad: bool = True) -> FrameChunk:
        """Frames ``first .. first+n-1`` stacked; past the end, padded (``valid`` False) if ``pad``."""
        stop = min(first + n, len(self))
        if not 0 <= first < len(self):
            raise IndexError(f"chunk start {first} out of range for a sequence of {len(self)} frames")
        k = stop - first
        m = n if pad else k
        left = np.empty((m, self.height, self.width), np.float32)
        right = np.empty_like(left)
        for j in range(k):
            left[j], right[j] = self.frame(first + j)
        left[k:], right[k:] = left[k - 1], right[k - 1]
        index = np.minimum(np.arange(first, first + m, dtype=np.int64), stop - 1)
        return FrameChunk(left, right, self.times[index], index, np.arange(m) < k)

    def chunks(self, n: int, *, pad: bool = True, prefetch: bool = True) -> Iterator[FrameChunk]:
        """Stream the sequence as :class:`FrameChunk` s of ``n`` frames.

        With ``pad`` every chunk has exactly ``n`` frames (one compiled scan shape); the
        last is filled by repeating its final frame, marked ``valid = False``. With
        ``prefetch`` the next chunk is decoded on a worker thread while the caller
        works on the current one (OpenCV releases the GIL while decoding).
        """
        if int(n) < 1:
            raise ValueError(f"chunk size must be >= 1, got {n}")
        n = int(n)
        starts = range(0, len(self), n)
        if not prefetch:
            for s in starts:
                yield self.read_chunk(s, n, pad)
            return
        with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
            pending = None
            for s in starts:
                current = pending.result() if pending is not None else self.read_chunk(s, n, pad)
                nxt = s + n
                pending = pool.submit(self.read_chunk, nxt, n, pad) if nxt < len(self) else None
                yield current
