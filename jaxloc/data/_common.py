"""Helpers shared by the loaders: timestamps, text parsing, images, side files.

Everything here is host-side NumPy / OpenCV (float64 where it matters: UNIX times in
seconds and UTM coordinates lose metres in float32).
"""

from __future__ import annotations

import json
import os
import pathlib
import struct
import warnings
import zlib

import cv2
import numpy as np

from jaxloc.errors import JaxlocError

__all__ = [
    "SequenceWarning",
    "warn",
    "check_times",
    "read_gray",
    "to_gray_float",
    "image_size",
    "read_meta",
    "find_route",
    "ROUTE_NAMES",
]

# Route files a sequence directory may carry, in order of preference (docs/formats.md, "Routes").
ROUTE_NAMES = ("route.geojson", "route.gpx", "route.json")


class SequenceWarning(UserWarning):
    """Something in a sequence was skipped or assumed (missing file, no LUT, GT gap)."""


def warn(path: str | os.PathLike, message: str) -> None:
    warnings.warn(f"{os.fspath(path)}: {message}", SequenceWarning, stacklevel=3)


def check_times(times: np.ndarray, path: str | os.PathLike, first_line: int = 1) -> None:
    """Raise :class:`JaxlocError` unless ``times`` (N,) is finite and strictly increasing.

    ``first_line`` is the line number of ``times[0]`` in ``path`` so the message points
    at the offending line.
    """
    times = np.asarray(times)
    if times.size == 0:
        raise JaxlocError(path, "no timestamps")
    bad = np.flatnonzero(~np.isfinite(times))
    if bad.size:
        raise JaxlocError(path, f"timestamp on line {bad[0] + first_line} is not a finite number")
    d = np.diff(times)
    for k in np.flatnonzero(d <= 0)[:1]:
        kind = "duplicate" if d[k] == 0 else "non-monotonic"
        raise JaxlocError(
            path,
            f"{kind} timestamps: line {k + 1 + first_line} ({float(times[k + 1])!r}) "
            f"does not come after line {k + first_line} ({float(times[k])!r}); timestamps must strictly increase",
        )


def to_gray_float(img: np.ndarray, path: str | os.PathLike) -> np.ndarray:
    """Grayscale float32 in [0, 1] from an OpenCV image (gray, BGR or BGRA; 8 or 16 bit)."""
    if img.ndim == 3:
        code = {3: cv2.COLOR_BGR2GRAY, 4: cv2.COLOR_BGRA2GRAY}.get(img.shape[2])
        if code is None:
            if img.shape[2] != 1:
                raise JaxlocError(path, f"unsupported image with {img.shape[2]} channels")
            img = img[..., 0]
        else:
            img = cv2.cvtColor(img, code)
    if img.dtype == np.uint8:
        return img.astype(np.float32) / np.float32(255.0)
    if img.dtype == np.uint16:
        return img.astype(np.float32) / np.float32(65535.0)
    if img.dtype in (np.float32, np.float64):
        return np.clip(img, 0.0, 1.0).astype(np.float32)
    raise JaxlocError(path, f"unsupported image dtype {img.dtype}")


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_problem(data: bytes) -> str | None:
    """What is structurally wrong with PNG bytes (truncation, bad chunk CRC), or None.

    Checked before decoding because libpng reports such errors by printing to stderr,
    which would break the one-line error contract of the command line.
    """
    if data[:8] != _PNG_SIGNATURE:
        return "not a PNG file (bad signature)"
    pos, n = 8, len(data)
    while pos + 12 <= n:
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        end = pos + 12 + length
        if end > n:
            return f"truncated PNG ({n} bytes, chunk {kind.decode('latin-1')!r} needs {end})"
        (crc,) = struct.unpack(">I", data[end - 4 : end])
        if zlib.crc32(data[pos + 4 : end - 4]) != crc:
            return f"corrupt PNG (checksum mismatch in chunk {kind.decode('latin-1')!r})"
        if kind == b"IEND":
            return None
        pos = end
    return f"truncated PNG ({n} bytes, no IEND chunk)"


def imread_raw(path: str | os.PathLike) -> np.ndarray:
    """Decode an image file unchanged (bit depth and channels kept); errors name the file."""
    path = os.fspath(path)
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise JaxlocError(path, "image file is missing") from None
    except OSError as e:
        raise JaxlocError(path, f"cannot read image: {e.strerror or e}") from None
    if path.lower().endswith(".png"):
        problem = png_problem(data.tobytes()) if data.size else "empty file"
        if problem:
            raise JaxlocError(path, f"cannot decode image: {problem}")
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise JaxlocError(path, "cannot decode image (corrupt or not an image file)")
    return img


def read_gray(path: str | os.PathLike) -> np.ndarray:
    """(H, W) float32 grayscale in [0, 1] from an image file."""
    return to_gray_float(imread_raw(path), path)


def image_size(path: str | os.PathLike) -> tuple[int, int]:
    """(height, width) of an image; PNG sizes come from the header without decoding."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            head = f.read(24)
    except OSError as e:
        raise JaxlocError(path, f"cannot read image: {e.strerror or e}") from None
    if len(head) == 24 and head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        w, h = struct.unpack(">II", head[16:24])
        if w > 0 and h > 0:
            return int(h), int(w)
    img = imread_raw(path)
    return int(img.shape[0]), int(img.shape[1])


def read_meta(root: pathlib.Path) -> dict:
    """``meta.json`` of a sequence directory as a dict ({} when absent)."""
    p = root / "meta.json"
    if not p.is_file():
        return {}
    try:
        meta = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise JaxlocError(p, f"not valid JSON: {e}") from None
    if not isinstance(meta, dict):
        raise JaxlocError(p, "must hold a JSON object")
    return meta


def find_route(*roots: pathlib.Path) -> pathlib.Path | None:
    """The first route file (``route.geojson``, ``route.gpx``, ``route.json``) in ``roots``."""
    for root in roots:
        for name in ROUTE_NAMES:
            if (root / name).is_file():
                return root / name
    return None


def read_floats(path: pathlib.Path, line: str, lineno: int, n: int | None = None) -> np.ndarray:
    """Parse one whitespace/comma separated line of floats, with an error naming the line."""
    try:
        vals = np.array([float(x) for x in line.replace(",", " ").split()], dtype=np.float64)
    except ValueError:
        raise JaxlocError(path, f"line {lineno}: expected numbers, got {line.strip()[:60]!r}") from None
    if n is not None and vals.size != n:
        raise JaxlocError(path, f"line {lineno}: expected {n} numbers, got {vals.size}")
    return vals


def read_text(path: pathlib.Path, what: str) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise JaxlocError(path, f"missing {what}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise JaxlocError(path, f"cannot read {what}: {e}") from None
