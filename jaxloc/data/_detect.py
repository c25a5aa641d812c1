"""Find out which dataset layout a folder holds and open it as a `StereoSequence`."""

from __future__ import annotations

import os
import pathlib
from collections.abc import Callable

from jaxloc.data._euroc import euroc_mav_dir
from jaxloc.data._sequence import StereoSequence
from jaxloc.errors import JaxlocError

__all__ = ["detect_format", "open_sequence", "sequence_ground_truth", "FORMATS"]

FORMATS = ("kitti", "robotcar", "euroc", "rosbag")


def detect_format(path: str | os.PathLike) -> str:
    """``"kitti"``, ``"robotcar"``, ``"euroc"`` for a sequence folder; ``"rosbag"`` for a
    ROS 1 ``.bag``, a ROS 2 ``.db3`` / ``.mcap`` file or a ROS 2 bag folder (``metadata.yaml``).

    Raises :class:`JaxlocError` for a missing path, a file, an empty folder or a
    layout none of the loaders knows.
    """
    root = pathlib.Path(path)
    if not root.exists():
        raise JaxlocError(root, "no such file or directory")
    from jaxloc.data._rosbag import is_rosbag

    if is_rosbag(root):
        return "rosbag"
    if not root.is_dir():
        raise JaxlocError(root, "not a directory (expected a stereo sequence folder or a ROS bag: .bag, .db3, .mcap)")
    try:
        entries = sorted(p.name for p in root.iterdir() if not p.name.startswith("."))
    except OSError as e:
        raise JaxlocError(root, f"cannot list directory: {e.strerror or e}") from None
    if not entries:
        raise JaxlocError(root, "empty directory: no stereo sequence found")
    if any((root / f"image_{c}").is_dir() for c in (0, 1, 2, 3)):
        return "kitti"
    if (root / "stereo.timestamps").is_file() or (root / "stereo").is_dir():
        return "robotcar"
    if euroc_mav_dir(root) is not None:
        return "euroc"
    shown = ", ".join(entries[:6]) + (", ..." if len(entries) > 6 else "")
    raise JaxlocError(
        root,
        "unknown sequence layout: expected KITTI (image_0/ image_1/ calib.txt times.txt), "
        f"RobotCar (stereo.timestamps stereo/left/ stereo/right/) or EuRoC (mav0/cam0 mav0/cam1); found {shown}",
    )


def open_sequence(
    path: str | os.PathLike,
    *,
    format: str | None = None,
    start: int = 0,
    stride: int = 1,
    max_frames: int | None = None,
    size: tuple[int, int] | Callable[[int, int], tuple[int, int]] | None = None,
    scale: float | None = None,
    multiple_of: int = 1,
    noise_sigma: float = 0.0,
    noise_seed: int = 0,
    **loader_options,
) -> StereoSequence:
    """Open a stereo sequence folder of any supported layout.

    **Arguments:**

    - `path`: a KITTI-layout folder (jaxloc's own format), a RobotCar traversal, an
      EuRoC sequence (the folder holding ``mav0``, or ``mav0`` itself) or a ROS bag.
    - `format`: force a loader (``"kitti"``, ``"robotcar"``, ``"euroc"``, ``"rosbag"``); default: detect.
    - `start`, `stride`, `max_frames`, `size` (height, width), `scale`, `multiple_of`,
      `noise_sigma`, `noise_seed`: frame selection, working resolution and seeded sensor
      noise, see :class:`StereoSequence`.
    - `loader_options`: passed to the loader: KITTI ``cameras=(0, 1)``; RobotCar
      ``models_dir``, ``extrinsics_dir``, ``pair="wide"|"narrow"``, ``gt="auto"|"ins"|"rtk"|None``;
      EuRoC ``rectify_alpha=0.0``, ``gt="auto"|"csv"|"tum"|None``; ROS bag ``calib`` (Kalibr /
      ORB-SLAM3 YAML, required), ``left``, ``right`` (image topics), ``gt_topic``,
      ``sync_tolerance_s``, ``rectify_alpha``.
    """
    fmt = format or detect_format(path)
    if fmt == "kitti":
        from jaxloc.data._kitti import open_kitti as opener
    elif fmt == "robotcar":
        from jaxloc.data._robotcar import open_robotcar as opener
    elif fmt == "euroc":
        from jaxloc.data._euroc import open_euroc as opener
    elif fmt == "rosbag":
        from jaxloc.data._rosbag import open_rosbag as opener
    else:
        raise JaxlocError(os.fspath(path), f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")
    if fmt != "rosbag" and not pathlib.Path(path).is_dir():
        detect_format(path)  # same errors for a forced format
    source = opener(pathlib.Path(path), **loader_options)
    return StereoSequence(
        source, start=start, stride=stride, max_frames=max_frames, size=size, scale=scale, multiple_of=multiple_of,
        noise_sigma=noise_sigma, noise_seed=noise_seed,
    )  # fmt: skip


def sequence_ground_truth(path: str | os.PathLike, **options):
    """The ground truth of a sequence folder of any layout, as `jaxloc run` scores
    against it: T_world_cam of the left camera at every frame's timestamp, the first
    frame at the origin (a :class:`jaxloc.data.Trajectory`).

    `options` go to :func:`open_sequence` (e.g. ``models_dir`` for RobotCar). Raises
    :class:`JaxlocError` when the folder is not a sequence or has no ground truth.
    """
    from jaxloc.data._trajectory import Trajectory

    seq = open_sequence(path, **options)
    if seq.poses is None:
        raise JaxlocError(seq.path, f"this {seq.format} sequence has no ground truth")
    return Trajectory.from_matrices(seq.times, seq.poses, name=seq.gt_path or seq.path)
