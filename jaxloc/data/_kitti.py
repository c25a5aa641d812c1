"""KITTI odometry layout, which is also jaxloc's own sequence format.

``image_0/`` (left) ``image_1/`` (right) rectified images, ``calib.txt`` with rectified
3×4 projections ``P0:`` ``P1:``, ``times.txt`` (s), optional ``poses.txt`` (3×4
T_world_cam0 rows). The colour pair ``image_2/`` ``image_3/`` (``P2``, ``P3``) is used
when ``image_0`` is absent, converted to gray, with GT moved from cam0 to cam2.
KITTI's own tree keeps poses apart (``dataset/poses/00.txt`` beside
``dataset/sequences/00``); that file is used when ``poses.txt`` is absent.
"""

from __future__ import annotations

import pathlib

import numpy as np

from jaxloc.data._common import find_route, read_floats, read_gray, read_meta, read_text, image_size
from jaxloc.data._poses import se3_inverse
from jaxloc.data._sequence import SequenceSource
from jaxloc.data._trajectory import read_kitti_poses, read_times
from jaxloc.errors import JaxlocError
from jaxloc.geometry import Pinhole, StereoRig

__all__ = ["open_kitti", "read_calib", "IMAGE_SUFFIXES"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".tif", ".tiff", ".bmp")


def read_calib(path: pathlib.Path) -> dict[str, np.ndarray]:
    """``calib.txt`` as {name: (3, 4) float64}; lines are ``NAME: 12 numbers``."""
    text = read_text(path, "calibration file calib.txt")
    out = {}
    for k, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        if ":" not in line:
            raise JaxlocError(path, f"line {k}: expected 'NAME: numbers', got {line.strip()[:60]!r}")
        name, rest = line.split(":", 1)
        vals = read_floats(path, rest, k)
        if vals.size == 12:
            out[name.strip()] = vals.reshape(3, 4)
    return out


def _list_images(d: pathlib.Path) -> list[pathlib.Path]:
    files = sorted(p for p in d.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    if not files:
        raise JaxlocError(d, "no images (expected NNNNNN.png files)")
    return files


def open_kitti(path: str | pathlib.Path, *, cameras: tuple[int, int] | None = None) -> SequenceSource:
    """Open a KITTI-layout stereo sequence folder (see the module docstring).

    `cameras`: the (left, right) camera numbers, default (0, 1), or (2, 3) when only the
    colour images are present.
    """
    root = pathlib.Path(path)
    if cameras is None:
        cameras = (0, 1) if (root / "image_0").is_dir() or not (root / "image_2").is_dir() else (2, 3)
    cl, cr = (int(c) for c in cameras)
    dl, dr = root / f"image_{cl}", root / f"image_{cr}"
    for d in (dl, dr):
        if not d.is_dir():
            raise JaxlocError(d, "missing image folder")
    lefts, rights = _list_images(dl), _list_images(dr)
    if len(lefts) != len(rights):
        raise JaxlocError(
            dr, f"{len(rights)} right images but {dl.name} has {len(lefts)} left images; left/right counts must match"
        )
    for a, b in zip(lefts, rights):
        if a.name != b.name:
            raise JaxlocError(b, f"right image does not pair with left image {a.name}: file names must match")

    calib_path = root / "calib.txt"
    calib = read_calib(calib_path)
    for c in (cl, cr):
        if f"P{c}" not in calib:
            raise JaxlocError(calib_path, f"no 'P{c}:' line (12 numbers, the rectified 3x4 projection)")
    Pl, Pr = calib[f"P{cl}"], calib[f"P{cr}"]
    fx, fy, cx, cy = Pl[0, 0], Pl[1, 1], Pl[0, 2], Pl[1, 2]
    if not (fx > 0 and fy > 0):
        raise JaxlocError(calib_path, f"P{cl} focal lengths must be positive, got fx={fx}, fy={fy}")
    if not np.allclose(Pl[:, :3], Pr[:, :3], rtol=1e-6, atol=1e-6):
        raise JaxlocError(calib_path, f"P{cl} and P{cr} have different intrinsics: the pair is not rectified")
    baseline = (Pl[0, 3] - Pr[0, 3]) / fx
    if not baseline > 0:
        raise JaxlocError(
            calib_path, f"baseline {baseline:g} m is not positive (P{cr}[0,3] must be -fx * baseline for the right camera)"
        )
    h, w = image_size(lefts[0])
    rig = StereoRig(Pinhole(fx, fy, cx, cy), baseline, h, w)

    times_path = root / "times.txt"
    if not times_path.is_file():
        raise JaxlocError(times_path, "missing timestamps file times.txt (one time in seconds a line)")
    times = read_times(times_path)
    if len(times) != len(lefts):
        raise JaxlocError(times_path, f"has {len(times)} timestamps but {dl.name} has {len(lefts)} images")

    poses, gt_path = None, None
    for cand in (root / "poses.txt", root.parent.parent / "poses" / f"{root.name}.txt"):
        if cand.is_file():
            gt_path = cand
            break
    if gt_path is not None:
        n_rows = sum(1 for s in read_text(gt_path, "poses file").splitlines() if s.strip() and not s.lstrip().startswith("#"))
        if n_rows != len(lefts):
            raise JaxlocError(gt_path, f"has {n_rows} poses but {dl.name} has {len(lefts)} images")
        T_w_c0 = read_kitti_poses(gt_path, times).as_matrices()
        if cl != 0 and "P0" in calib:
            # Rectified cameras differ by a translation t = K⁻¹ P[:, 3] (KITTI devkit).
            K_inv = np.linalg.inv(Pl[:, :3])
            T_cl_c0 = np.eye(4)
            T_cl_c0[:3, 3] = K_inv @ Pl[:, 3] - K_inv @ calib["P0"][:, 3]
            T_w_c0 = T_w_c0 @ se3_inverse(T_cl_c0)
        poses = T_w_c0

    def read_pair(i: int) -> tuple[np.ndarray, np.ndarray]:
        out = []
        for f in (lefts[i], rights[i]):
            img = read_gray(f)
            if img.shape != (h, w):
                raise JaxlocError(f, f"image is {img.shape[1]}x{img.shape[0]} but the first frame is {w}x{h}")
            out.append(img)
        return out[0], out[1]

    return SequenceSource(
        format="kitti",
        path=root,
        times=times,
        rig=rig,
        read_pair=read_pair,
        files=list(zip(lefts, rights)),
        poses=poses,
        gt_path=gt_path,
        meta=read_meta(root),
        route_path=find_route(root),
        notes=(f"cameras image_{cl}/image_{cr}",),
    )
