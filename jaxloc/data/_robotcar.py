"""Oxford RobotCar traversals (Bumblebee XB3 stereo), read as the SDK defines them.

Layout: ``stereo.timestamps`` (``<µs> <chunk>`` lines), ``stereo/{left,centre,right}/<µs>.png``
raw 8-bit Bayer **GBRG**, GT in ``gps/ins.csv`` (or ``gps/rtk.csv``). Camera models
(``stereo_wide_left.txt`` ...: ``fx fy cx cy`` then the 4×4 G_camera_image) and their
distortion LUTs come from a models folder, vehicle extrinsics from an extrinsics folder
(the SDK ships both; they are not part of a traversal download).

Frames: the stereo "camera" frame of the SDK is x forward, y right, z down and equals
the vehicle frame (``extrinsics/stereo.txt`` is all zeros); G_camera_image maps the
image (optical: x right, y down, z forward) frame into it. GT of the left optical
camera is ``T_world_ins(t) · T_ins_stereo · G_stereo_image``, interpolated to image
times by the real time fraction.
"""

from __future__ import annotations

import csv
import os
import pathlib

import cv2
import numpy as np
from jaxtyping import Shaped

from jaxloc.data._common import (
    check_times,
    find_route,
    imread_raw,
    image_size,
    read_floats,
    read_meta,
    read_text,
    to_gray_float,
    warn,
)
from jaxloc.data._poses import interpolate_poses, se3_inverse, se3_xyzrpy
from jaxloc.data._sequence import SequenceSource
from jaxloc.errors import JaxlocError
from jaxloc.geometry import Pinhole, StereoRig

__all__ = ["open_robotcar", "demosaic_gbrg", "read_camera_model", "read_extrinsic", "read_ins_poses", "MODELS_ENV"]

MODELS_ENV = "JAXLOC_ROBOTCAR_MODELS"
EXTRINSICS_ENV = "JAXLOC_ROBOTCAR_EXTRINSICS"

# OpenCV names a Bayer pattern by the 2nd and 3rd pixel of its SECOND row: the XB3's
# GBRG (row 0: G B, row 1: R G) is OpenCV's "BayerGR" (alias COLOR_BayerGBRG2BGR).
# Checked in tests/test_data_robotcar.py on a mosaicked colour image.
BAYER_GBRG_TO_BGR = cv2.COLOR_BayerGR2BGR

_PAIRS = {
    # pair -> (left image folder, right image folder, left model, right model)
    "wide": ("left", "right", "stereo_wide_left", "stereo_wide_right"),
    "narrow": ("centre", "right", "stereo_narrow_left", "stereo_narrow_right"),
}


def demosaic_gbrg(raw: Shaped[np.ndarray, "H W"]) -> Shaped[np.ndarray, "H W 3"]:
    """(H, W, 3) BGR from a (H, W) raw GBRG Bayer image (uint8 or uint16)."""
    return cv2.cvtColor(raw, BAYER_GBRG_TO_BGR)


def read_camera_model(path: pathlib.Path) -> tuple[np.ndarray, np.ndarray]:
    """A model file -> (``[fx, fy, cx, cy]`` (4,), G_camera_image (4, 4)), float64."""
    rows = [(k, s) for k, s in enumerate(read_text(path, "camera model").splitlines(), 1) if s.strip()]
    if len(rows) < 5:
        raise JaxlocError(path, f"expected 5 lines (fx fy cx cy, then a 4x4 G_camera_image), got {len(rows)}")
    intr = read_floats(path, rows[0][1], rows[0][0], 4)
    G = np.stack([read_floats(path, s, k, 4) for k, s in rows[1:5]])
    return intr, G


def read_extrinsic(path: pathlib.Path) -> np.ndarray:
    """An extrinsics file (``x y z roll pitch yaw``) -> (4, 4) sensor pose in the vehicle frame."""
    rows = [(k, s) for k, s in enumerate(read_text(path, "extrinsics file").splitlines(), 1) if s.strip()]
    if not rows:
        raise JaxlocError(path, "empty extrinsics file (expected 'x y z roll pitch yaw')")
    return se3_xyzrpy(read_floats(path, rows[0][1], rows[0][0], 6))


def read_ins_poses(path: pathlib.Path) -> tuple[np.ndarray, np.ndarray]:
    """``gps/ins.csv`` or ``gps/rtk.csv`` -> (timestamps (M,) int64 µs, T_world_ins (M, 4, 4)).

    Columns are found by header name (their number and order differ between files);
    world = UTM north, east, down.
    """
    need = ("timestamp", "northing", "easting", "down", "roll", "pitch", "yaw")
    try:
        f = open(path, newline="", encoding="utf-8")
    except OSError as e:
        raise JaxlocError(path, f"cannot read GT file: {e.strerror or e}") from None
    with f:
        reader = csv.reader(f)
        header = [h.strip() for h in next(reader, [])]
        missing = [c for c in need if c not in header]
        if missing:
            raise JaxlocError(path, f"header lacks column(s) {', '.join(missing)} (got {','.join(header)[:80]})")
        col = [header.index(c) for c in need]
        ts, vals = [], []
        for k, row in enumerate(reader, 2):
            if not row or not "".join(row).strip():
                continue
            try:
                ts.append(int(row[col[0]]))
                vals.append([float(row[c]) for c in col[1:]])
            except (ValueError, IndexError):
                raise JaxlocError(path, f"line {k}: cannot read {', '.join(need)}") from None
    if not ts:
        raise JaxlocError(path, "no GT rows")
    t = np.asarray(ts, dtype=np.int64)
    check_times(t, path, first_line=2)
    return t, se3_xyzrpy(np.asarray(vals))


def _find_dir(explicit, env: str, candidates: list[pathlib.Path], probe: str) -> pathlib.Path | None:
    if explicit is not None:
        return pathlib.Path(explicit)
    if os.environ.get(env):
        return pathlib.Path(os.environ[env])
    for c in candidates:
        if (c / probe).is_file():
            return c
    return None


def _frame_timestamps(root: pathlib.Path, left_dir: pathlib.Path) -> np.ndarray:
    ts_path = root / "stereo.timestamps"
    if ts_path.is_file():
        rows = [(k, s) for k, s in enumerate(read_text(ts_path, "stereo.timestamps").splitlines(), 1) if s.strip()]
        ts = []
        for k, s in rows:
            try:
                ts.append(int(s.split()[0]))
            except ValueError:
                raise JaxlocError(ts_path, f"line {k}: expected '<timestamp_us> <chunk>', got {s.strip()[:60]!r}") from None
        if not ts:
            raise JaxlocError(ts_path, "no timestamps")
        t = np.asarray(ts, dtype=np.int64)
        check_times(t, ts_path, rows[0][0])
        return t
    if not left_dir.is_dir():
        raise JaxlocError(left_dir, "missing image folder (and no stereo.timestamps)")
    try:
        t = np.asarray(sorted(int(p.stem) for p in left_dir.glob("*.png")), dtype=np.int64)
    except ValueError:
        raise JaxlocError(left_dir, "image names must be <timestamp_us>.png") from None
    if t.size == 0:
        raise JaxlocError(left_dir, "no images")
    return t


def open_robotcar(
    path: str | pathlib.Path,
    *,
    models_dir: str | os.PathLike | None = None,
    extrinsics_dir: str | os.PathLike | None = None,
    pair: str = "wide",
    gt: str | None = "auto",
    gt_tolerance_s: float = 0.05,
) -> SequenceSource:
    """Open a RobotCar traversal folder.

    **Arguments:**

    - `models_dir`: folder of the SDK camera models (and ``*_distortion_lut.bin``);
      default ``$JAXLOC_ROBOTCAR_MODELS``, else ``models/`` in or beside the traversal.
    - `extrinsics_dir`: default ``$JAXLOC_ROBOTCAR_EXTRINSICS``, else ``extrinsics/``
      beside the models folder, in or beside the traversal.
    - `pair`: ``"wide"`` (left/right, 24 cm) or ``"narrow"`` (centre/right, 12 cm).
    - `gt`: ``"auto"`` (rtk.csv if present, else ins.csv), ``"ins"``, ``"rtk"`` or None.
    - `gt_tolerance_s`: how far outside the GT's time span a frame may lie and still
      take the end sample.
    """
    root = pathlib.Path(path)
    if pair not in _PAIRS:
        raise JaxlocError(root, f"unknown stereo pair {pair!r}; expected 'wide' or 'narrow'")
    left_name, right_name, left_model, right_model = _PAIRS[pair]
    dl, dr = root / "stereo" / left_name, root / "stereo" / right_name

    mdir = _find_dir(models_dir, MODELS_ENV, [root / "models", root.parent / "models"], f"{left_model}.txt")
    if mdir is None:
        raise JaxlocError(
            root, f"RobotCar camera models not found: pass models_dir= (the SDK's models/) or set ${MODELS_ENV}"
        )
    intr_l, G_l = read_camera_model(mdir / f"{left_model}.txt")
    intr_r, G_r = read_camera_model(mdir / f"{right_model}.txt")
    if not np.allclose(intr_l, intr_r, rtol=1e-6):
        raise JaxlocError(mdir / f"{right_model}.txt", f"intrinsics differ from {left_model}: not a rectified pair")
    T_limg_rimg = se3_inverse(G_l) @ G_r
    baseline = float(T_limg_rimg[0, 3])
    if not baseline > 0 or not np.allclose(T_limg_rimg[:3, :3], np.eye(3), atol=1e-4):
        raise JaxlocError(mdir / f"{right_model}.txt", "right camera is not a pure +x offset of the left camera")

    times_us = _frame_timestamps(root, dl)
    keep, skipped = [], 0
    for t in times_us:
        fl, fr = dl / f"{t}.png", dr / f"{t}.png"
        el, er = fl.is_file(), fr.is_file()
        if el != er:
            have, lack = (fl, fr) if el else (fr, fl)
            raise JaxlocError(
                lack.parent, f"no {lack.name} to pair with {have}: left and right need the same frames"
            )
        if el:
            keep.append(t)
        else:
            skipped += 1
    if not keep:
        raise JaxlocError(dl, f"none of the {len(times_us)} listed stereo frames has an image here")
    if skipped:
        warn(root, f"{skipped} of {len(times_us)} stereo frames have no images (chunk not downloaded?): skipped")
    times_us = np.asarray(keep, dtype=np.int64)
    files = [(dl / f"{t}.png", dr / f"{t}.png") for t in times_us]
    h, w = image_size(files[0][0])
    rig = StereoRig(Pinhole(*intr_l), baseline, h, w)

    notes = [f"pair {pair} ({left_name}/{right_name}), models {mdir}"]
    maps = []
    for model, fname in ((left_model, left_name), (right_model, right_name)):
        lut_path = mdir / f"{model}_distortion_lut.bin"
        if not lut_path.is_file():
            maps.append(None)
            continue
        lut = np.fromfile(lut_path, dtype=np.float64)
        if lut.size != 2 * h * w:
            raise JaxlocError(lut_path, f"has {lut.size} values, expected 2 x {w} x {h} for {w}x{h} images")
        uv = lut.reshape(2, h * w).T  # row k = (u, v) source position of output pixel k (row-major)
        maps.append((uv[:, 0].reshape(h, w).astype(np.float32), uv[:, 1].reshape(h, w).astype(np.float32)))
    if any(m is None for m in maps):
        warn(mdir, f"no distortion LUT for {left_model}/{right_model}: treating images as rectified")
        notes.append("no distortion LUT: images used as they are")
    else:
        notes.append("undistorted with the SDK LUTs")

    def read_one(f: pathlib.Path, lut_maps) -> np.ndarray:
        raw = imread_raw(f)
        if raw.shape[:2] != (h, w):
            raise JaxlocError(f, f"image is {raw.shape[1]}x{raw.shape[0]} but the first frame is {w}x{h}")
        img = to_gray_float(demosaic_gbrg(raw) if raw.ndim == 2 else raw, f)
        if lut_maps is not None:
            img = cv2.remap(img, lut_maps[0], lut_maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        return img

    def read_pair(i: int) -> tuple[np.ndarray, np.ndarray]:
        return read_one(files[i][0], maps[0]), read_one(files[i][1], maps[1])

    poses, gt_path = None, None
    if gt is not None:
        if gt not in ("auto", "ins", "rtk"):
            raise JaxlocError(root, f"unknown GT source {gt!r}; expected 'auto', 'ins', 'rtk' or None")
        names = {"auto": ("rtk.csv", "ins.csv"), "ins": ("ins.csv",), "rtk": ("rtk.csv",)}[gt]
        cands = [root / "gps" / n for n in names if (root / "gps" / n).is_file()]
        if not cands and gt != "auto":
            raise JaxlocError(root / "gps" / names[0], "missing GT file")
        if cands:
            gt_path = cands[0]
            edir = _find_dir(
                extrinsics_dir,
                EXTRINSICS_ENV,
                [mdir.parent / "extrinsics", root / "extrinsics", root.parent / "extrinsics"],
                "ins.txt",
            )
            if edir is None:
                raise JaxlocError(root, f"RobotCar extrinsics not found: pass extrinsics_dir= or set ${EXTRINSICS_ENV}")
            G_vehicle_stereo = read_extrinsic(edir / "stereo.txt")
            G_vehicle_ins = read_extrinsic(edir / "ins.txt")
            T_ins_stereo = se3_inverse(G_vehicle_ins) @ G_vehicle_stereo
            G_stereo_limg = G_l
            if pair == "narrow" and (mdir / "stereo_wide_right.txt").is_file():
                # The SDK gives the centre camera no offset; it sits between left and
                # right: its lateral offset is the wide baseline minus the narrow one.
                _, G_wr = read_camera_model(mdir / "stereo_wide_right.txt")
                G_stereo_limg = G_l.copy()
                G_stereo_limg[:3, 3] += G_wr[:3, 3] - G_r[:3, 3]
            t_ins, T_world_ins = read_ins_poses(gt_path)
            T_w_ins_img, _ = interpolate_poses(t_ins, T_world_ins, times_us, tolerance=int(gt_tolerance_s * 1e6))
            poses = T_w_ins_img @ T_ins_stereo @ G_stereo_limg
            notes.append(f"GT {gt_path.name} with extrinsics {edir}")

    return SequenceSource(
        format="robotcar",
        path=root,
        times=times_us.astype(np.float64) * 1e-6,
        rig=rig,
        read_pair=read_pair,
        files=files,
        poses=poses,
        gt_path=gt_path,
        meta=read_meta(root),
        route_path=find_route(root),
        notes=tuple(notes),
    )
