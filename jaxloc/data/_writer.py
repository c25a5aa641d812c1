"""Write a stereo sequence in jaxloc's own (KITTI odometry) layout, frame by frame.

Output is deterministic: the same frames give byte-identical files (fixed PNG
compression, shortest round-trip float text, sorted JSON keys). Images are written as
they arrive (atomically, one file at a time); ``calib.txt``, ``times.txt``,
``poses.txt`` and ``meta.json`` are written on :meth:`SequenceWriter.close`, so an
interrupted write leaves a folder that fails to open instead of a silently short one.
"""

from __future__ import annotations

import json
import os
import pathlib
from collections.abc import Iterable

import cv2
import numpy as np
from jaxtyping import ArrayLike, Float, Real

from jaxloc.data._kitti import IMAGE_SUFFIXES
from jaxloc.errors import JaxlocError
from jaxloc.geometry import StereoRig
from jaxloc.io import atomic_write_bytes, atomic_write_text

__all__ = ["SequenceWriter", "write_sequence_dir"]


def _num(v) -> str:
    return repr(float(v))  # shortest text that reads back to the same float64


def _quantize(img: ArrayLike, bit_depth: int, shape: tuple[int, int], what: str) -> np.ndarray:
    a = np.asarray(img)
    if a.shape != shape:
        raise ValueError(f"{what} image has shape {a.shape}, expected (height, width) = {shape}")
    top = 255 if bit_depth == 8 else 65535
    dtype = np.uint8 if bit_depth == 8 else np.uint16
    if a.dtype == dtype:
        return a
    if np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"{what} image is {a.dtype}; give float in [0, 1] or {np.dtype(dtype).name}")
    a = np.nan_to_num(a.astype(np.float64), nan=0.0)
    return np.clip(np.rint(a * top), 0, top).astype(dtype)


class SequenceWriter:
    """Streaming writer of a jaxloc (KITTI-layout) sequence folder.

    ```python
    with SequenceWriter(out_dir, rig, meta={"preset": "rain"}) as w:
        for left, right, t, T_world_cam0 in frames:
            w.add(left, right, t, T_world_cam0)
    ```

    **Arguments:**

    - `out`: output folder (created). If it already holds images, `overwrite=True`
      removes them first; otherwise that is an error.
    - `rig`: the rectified rig; images must be (rig.height, rig.width).
    - `bit_depth`: 8 or 16 (PNG grayscale).
    - `meta`: JSON-serialisable dict for ``meta.json``, or None.
    - `png_compression`: zlib level 0-9 (affects size and speed, never the pixels).
    """

    def __init__(
        self,
        out: str | os.PathLike,
        rig: StereoRig,
        *,
        bit_depth: int = 8,
        meta: dict | None = None,
        overwrite: bool = False,
        png_compression: int = 3,
    ):
        if bit_depth not in (8, 16):
            raise ValueError(f"bit_depth must be 8 or 16, got {bit_depth}")
        self.out = pathlib.Path(out)
        self.rig = rig
        self.bit_depth = bit_depth
        self.meta = None if meta is None else json.loads(json.dumps(meta))  # copy; fails early if not JSON
        self._png_params = [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)]
        self._times: list[float] = []
        self._poses: list[np.ndarray] = []
        self._closed = False
        old = [
            p
            for d in ("image_0", "image_1")
            if (self.out / d).is_dir()
            for p in (self.out / d).iterdir()
            if p.suffix.lower() in IMAGE_SUFFIXES
        ]
        if old and not overwrite:
            raise JaxlocError(self.out, "already holds a sequence (pass overwrite=True to replace it)")
        for p in old:
            p.unlink()
        for name in ("calib.txt", "times.txt", "poses.txt", "meta.json"):
            if overwrite and (self.out / name).is_file():
                (self.out / name).unlink()
        (self.out / "image_0").mkdir(parents=True, exist_ok=True)
        (self.out / "image_1").mkdir(parents=True, exist_ok=True)

    def __len__(self) -> int:
        return len(self._times)

    def add(
        self,
        left: Real[ArrayLike, "H W"],
        right: Real[ArrayLike, "H W"],
        t: Real[ArrayLike, ""],
        T_world_cam0: Float[ArrayLike, "4 4"] | Float[ArrayLike, "3 4"] | None = None,
    ) -> int:
        """Append one frame; returns its index.

        `left`, `right`: (H, W) float in [0, 1] (rounded to the bit depth) or uint8/uint16.
        `t`: seconds, strictly after the previous frame. `T_world_cam0`: (4, 4) or (3, 4)
        GT pose of the left camera; give it for every frame or for none.
        """
        if self._closed:
            raise ValueError("writer is closed")
        t = float(t)
        if not np.isfinite(t) or (self._times and t <= self._times[-1]):
            raise ValueError(f"timestamp {t!r} must be finite and after the previous one ({self._times[-1:]})")
        k = len(self._times)
        if k > 0 and (T_world_cam0 is not None) != bool(self._poses):
            raise ValueError("give T_world_cam0 for every frame or for none")
        shape = (self.rig.height, self.rig.width)
        imgs = [_quantize(left, self.bit_depth, shape, "left"), _quantize(right, self.bit_depth, shape, "right")]
        if T_world_cam0 is not None:
            T = np.asarray(T_world_cam0, dtype=np.float64)
            if T.shape not in ((4, 4), (3, 4)):
                raise ValueError(f"T_world_cam0 must be (4, 4) or (3, 4), got {T.shape}")
            self._poses.append(T[:3, :4].copy())
        for d, img in zip(("image_0", "image_1"), imgs):
            ok, buf = cv2.imencode(".png", img, self._png_params)
            if not ok:  # pragma: no cover - OpenCV failure
                raise RuntimeError("PNG encoding failed")
            atomic_write_bytes(self.out / d / f"{k:06d}.png", buf.tobytes())
        self._times.append(t)
        return k

    def close(self) -> None:
        """Write calib.txt, times.txt, poses.txt (if poses were given) and meta.json."""
        if self._closed:
            return
        self._closed = True
        cam = self.rig.cam
        fx, fy, cx, cy, b = (float(np.asarray(v)) for v in (cam.fx, cam.fy, cam.cx, cam.cy, self.rig.baseline))
        P0 = np.array([[fx, 0.0, cx, 0.0], [0.0, fy, cy, 0.0], [0.0, 0.0, 1.0, 0.0]])
        P1 = P0.copy()
        P1[0, 3] = -fx * b
        calib = "".join(f"{n}: " + " ".join(_num(v) for v in P.ravel()) + "\n" for n, P in (("P0", P0), ("P1", P1)))
        atomic_write_text(self.out / "calib.txt", calib)
        atomic_write_text(self.out / "times.txt", "".join(_num(t) + "\n" for t in self._times))
        if self._poses:
            rows = "".join(" ".join(_num(v) for v in T.ravel()) + "\n" for T in self._poses)
            atomic_write_text(self.out / "poses.txt", rows)
        if self.meta is not None:
            atomic_write_text(self.out / "meta.json", json.dumps(self.meta, indent=2, sort_keys=True) + "\n")

    def __enter__(self) -> "SequenceWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()


def write_sequence_dir(
    out: str | os.PathLike,
    lefts: Iterable[ArrayLike],
    rights: Iterable[ArrayLike],
    times: Iterable[float],
    rig: StereoRig,
    poses: Iterable[ArrayLike] | None = None,
    meta: dict | None = None,
    **writer_options,
) -> pathlib.Path:
    """Write a whole sequence with :class:`SequenceWriter`; iterables are consumed lazily.

    `lefts`, `rights`: (H, W) images; `times`: seconds; `poses`: (4, 4) T_world_cam0 per
    frame or None. Returns the output folder.
    """
    times = list(times)
    pose_iter = iter(poses) if poses is not None else None
    with SequenceWriter(out, rig, meta=meta, **writer_options) as w:
        for left, right, t in zip(lefts, rights, times, strict=True):
            w.add(left, right, t, None if pose_iter is None else next(pose_iter))
    return w.out
