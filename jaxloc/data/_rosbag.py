"""ROS 1 bags, ROS 2 bags (sqlite3 or MCAP) through ``rosbags``, as a stereo sequence.

A bag holds two image topics (``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage``)
and, optionally, a pose topic for ground truth (``geometry_msgs/PoseStamped``,
``PoseWithCovarianceStamped``, ``TransformStamped`` or ``nav_msgs/Odometry``). The
calibration comes from a Kalibr or ORB-SLAM3 YAML file (:mod:`jaxloc.data._calib`);
a pair with distortion or rotation is rectified with OpenCV exactly as the EuRoC loader
does (``cv2.stereoRectify`` + ``cv2.initUndistortRectifyMap``), a pair that is already
rectified is used as stored (frame-exact).

Frames are the left images, stamped by ``header.stamp``, each paired with the right
image of the nearest stamp within `sync_tolerance_s`. Opening the bag reads only the
message headers (one pass); images are decoded on demand by streaming the bag from
the requested frame on, so memory holds a few messages, not the recording.
"""

from __future__ import annotations

import pathlib
import struct
import threading

import cv2
import numpy as np

from jaxloc.data._calib import StereoCalibration, read_stereo_calibration
from jaxloc.data._common import find_route, read_meta, to_gray_float, warn
from jaxloc.data._euroc import stereo_rectification
from jaxloc.data._poses import interpolate_poses, se3_inverse
from jaxloc.data._sequence import SequenceSource
from jaxloc.errors import JaxlocError
from jaxloc.geometry import Pinhole, StereoRig

__all__ = ["open_rosbag", "is_rosbag", "IMAGE_TYPES", "POSE_TYPES"]

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
POSE_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "geometry_msgs/msg/TransformStamped",
    "nav_msgs/msg/Odometry",
)
# File suffixes of bag files: ROS 1 bag, ROS 2 sqlite3 and MCAP storage.
BAG_SUFFIXES = (".bag", ".db3", ".mcap")


def is_rosbag(path: pathlib.Path) -> bool:
    """A ROS 1 ``.bag`` file, a ROS 2 ``.db3`` / ``.mcap`` file or a ROS 2 bag folder."""
    if path.is_file():
        return path.suffix.lower() in BAG_SUFFIXES
    return path.is_dir() and (path / "metadata.yaml").is_file()


def _reader(path: pathlib.Path):
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ModuleNotFoundError:
        raise JaxlocError(path, "reading ROS bags needs the 'rosbags' package: pip install 'jaxloc[ros]'") from None
    # Bags without embedded definitions (ROS 2 sqlite3 before Iron) use ROS 2's types.
    return AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))


def _stamp_ns(msg) -> int:
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def _header_stamp_ns(raw: bytes, ros2: bool) -> int:
    """``header.stamp`` (ns) of a serialized Image / CompressedImage without decoding it.

    Both start with ``std_msgs/Header``. ROS 2 CDR: a 4-byte encapsulation header (byte 1:
    1 = little endian), then ``int32 sec``, ``uint32 nanosec``; ROS 1: ``uint32 seq``,
    ``uint32 secs``, ``uint32 nsecs``, little endian. Either way the stamp is bytes 4..12.
    Reading only these keeps the index pass from copying every image (450 KB a KITTI frame).
    """
    order = "<" if (not ros2 or raw[1] == 1) else ">"
    sec, nsec = struct.unpack_from(order + ("iI" if ros2 else "II"), raw, 4)
    return int(sec) * 1_000_000_000 + int(nsec)


def _pose_matrix(msg, typ: str) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    if typ.endswith("TransformStamped"):
        p, q = msg.transform.translation, msg.transform.rotation
    elif typ.endswith("PoseStamped"):
        p, q = msg.pose.position, msg.pose.orientation
    else:  # PoseWithCovarianceStamped, Odometry
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    T[:3, 3] = (p.x, p.y, p.z)
    return T


def _to_gray(msg, where: str) -> np.ndarray:
    """(H, W) float32 in [0, 1] from an Image / CompressedImage message."""
    try:
        from rosbags.image import ImageError, message_to_cvimage
    except ModuleNotFoundError:
        raise JaxlocError(where, "decoding ROS images needs the 'rosbags-image' package: pip install 'jaxloc[ros]'") from None
    compressed = hasattr(msg, "format")
    if not compressed:
        depth = 2 if "16" in msg.encoding else 1
        channels = 1 if msg.encoding in ("mono8", "mono16", "8UC1", "16UC1") or msg.encoding.startswith("bayer") else None
        if channels == 1 and int(msg.step) != int(msg.width) * depth:
            raise JaxlocError(where, f"image rows are padded (step {msg.step} for width {msg.width}); not supported")
    try:
        if compressed:
            img = message_to_cvimage(msg)  # gray or BGR as cv2.imdecode gives it
        elif msg.encoding in ("mono8", "mono16", "8UC1", "16UC1"):
            img = message_to_cvimage(msg)
        else:
            img = message_to_cvimage(msg, "mono8")  # colour and Bayer to gray by the message's own layout
    except (ImageError, AssertionError, ValueError, TypeError, cv2.error) as e:
        enc = getattr(msg, "format", None) or getattr(msg, "encoding", "?")
        raise JaxlocError(where, f"cannot decode image ({enc}): {e}") from None
    return to_gray_float(np.asarray(img), where)


def _index(path: pathlib.Path, left: str, right: str, gt_topic: str | None):
    """One pass over the bag: image stamps per topic and the GT samples."""
    stamps: dict[str, list[int]] = {left: [], right: []}
    log: dict[str, list[int]] = {left: [], right: []}
    gt_t, gt_T = [], []
    with _reader(path) as reader:
        by_topic = {c.topic: c for c in reader.connections}
        images = sorted(t for t, c in by_topic.items() if c.msgtype in IMAGE_TYPES)
        for name, topic in (("--left", left), ("--right", right)):
            if topic not in by_topic:
                raise JaxlocError(path, f"{name} topic {topic!r} is not in the bag; image topics: {', '.join(images) or 'none'}")
            if by_topic[topic].msgtype not in IMAGE_TYPES:
                raise JaxlocError(path, f"{name} topic {topic!r} has type {by_topic[topic].msgtype}, not an image")
        conns = [by_topic[left], by_topic[right]]
        if gt_topic is not None:
            if gt_topic not in by_topic:
                poses = sorted(t for t, c in by_topic.items() if c.msgtype in POSE_TYPES)
                raise JaxlocError(path, f"--gt-topic {gt_topic!r} is not in the bag; pose topics: {', '.join(poses) or 'none'}")
            if by_topic[gt_topic].msgtype not in POSE_TYPES:
                raise JaxlocError(path, f"--gt-topic {gt_topic!r} has type {by_topic[gt_topic].msgtype}, not a pose (expected {', '.join(POSE_TYPES)})")
            conns.append(by_topic[gt_topic])
        for conn, t_log, raw in reader.messages(connections=conns):
            if conn.topic == gt_topic:
                msg = reader.deserialize(raw, conn.msgtype)
                gt_t.append(_stamp_ns(msg))
                gt_T.append(_pose_matrix(msg, conn.msgtype))
            else:
                stamps[conn.topic].append(_header_stamp_ns(raw, reader.is2))
                log[conn.topic].append(int(t_log))
    return stamps, log, (np.asarray(gt_t, np.int64), np.asarray(gt_T).reshape(-1, 4, 4))


def _pair(path, t_left: np.ndarray, t_right: np.ndarray, tol_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (a, b) into left/right stamps of the pairs within `tol_ns` (nearest right for each left)."""
    order = np.argsort(t_right, kind="stable")
    tr = t_right[order]
    j = np.clip(np.searchsorted(tr, t_left), 1, max(len(tr) - 1, 1))
    cand = np.stack([j - 1, np.minimum(j, len(tr) - 1)])
    best = cand[np.argmin(np.abs(tr[cand] - t_left[None]), axis=0), np.arange(len(t_left))]
    ok = np.abs(tr[best] - t_left) <= tol_ns
    a = np.flatnonzero(ok)
    return a, order[best[ok]]


def open_rosbag(
    path: str | pathlib.Path,
    *,
    calib: str | pathlib.Path | None = None,
    left: str | None = None,
    right: str | None = None,
    gt_topic: str | None = None,
    sync_tolerance_s: float = 0.001,
    rectify_alpha: float = 0.0,
    gt_tolerance_s: float = 0.01,
) -> SequenceSource:
    """Open a ROS 1 / ROS 2 bag as a :class:`SequenceSource` (module docstring).

    **Arguments:**

    - `path`: a ``.bag`` file, a ROS 2 bag folder (``metadata.yaml``), or one ``.db3`` /
      ``.mcap`` file.
    - `calib`: the Kalibr / ORB-SLAM3 YAML of the raw pair (required).
    - `left`, `right`: image topics; default the calibration's ``rostopic`` (Kalibr).
    - `gt_topic`: a pose topic for ground truth. Its poses are of the body frame when
      the calibration gives one (Kalibr ``T_cam_imu``, ORB-SLAM3 ``IMU.T_b_c1``), else of
      the left camera; they are moved to the rectified left camera
      (``T_world_rect0 = T_world_body · T_c0_body⁻¹ · R1ᵀ``) and interpolated to the
      image stamps (frames within `gt_tolerance_s` outside the GT span take its end).
    - `sync_tolerance_s`: largest stamp difference of a left/right pair (s; 1 ms: a
      hardware-triggered pair shares its stamp, separately stamped drivers differ by
      far less than a 10-50 ms frame period).
    - `rectify_alpha`: OpenCV's free scaling for a pair that needs rectifying.
    """
    root = pathlib.Path(path)
    if not root.exists():
        raise JaxlocError(root, "no such file or directory")
    if calib is None:
        raise JaxlocError(root, "a ROS bag needs --calib CALIB.yaml (Kalibr camchain or ORB-SLAM3 stereo settings)")
    cal: StereoCalibration = read_stereo_calibration(calib)
    if left is None or right is None:
        if cal.topics is None:
            raise JaxlocError(root, "give the image topics with --left TOPIC --right TOPIC (the calibration names none)")
        left, right = left or cal.topics[0], right or cal.topics[1]
    if left == right:
        raise JaxlocError(root, f"--left and --right are the same topic {left!r}")
    try:
        stamps, log, (gt_t, gt_T) = _index(root, left, right, gt_topic)
    except JaxlocError:
        raise
    except Exception as e:  # rosbags' reader errors: a truncated or foreign file
        raise JaxlocError(root, f"cannot read the bag: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}") from None
    tl, tr = np.asarray(stamps[left], np.int64), np.asarray(stamps[right], np.int64)
    if tl.size == 0 or tr.size == 0:
        raise JaxlocError(root, f"no images on {(left if tl.size == 0 else right)!r}")
    a, b = _pair(root, tl, tr, int(round(sync_tolerance_s * 1e9)))
    if len(a) == 0:
        raise JaxlocError(root, f"no stereo pairs: no {right} image within {sync_tolerance_s * 1e3:g} ms of a {left} image")
    unpaired = len(tl) + len(tr) - 2 * len(a)
    if unpaired:
        warn(root, f"{unpaired} image(s) without a partner within {sync_tolerance_s * 1e3:g} ms on the other topic: skipped")
    # Frames in stamp order (a bag is in receive order, which may differ slightly).
    order = np.argsort(tl[a], kind="stable")
    a, b = a[order], b[order]
    keep = np.r_[True, np.diff(tl[a]) > 0]
    if not keep.all():
        warn(root, f"{int((~keep).sum())} left image(s) repeat an earlier stamp: skipped")
    a, b = a[keep], b[keep]

    W, H = cal.size
    if cal.rectified:
        K = cal.K0
        rig = StereoRig(Pinhole(K[0, 0], K[1, 1], K[0, 2], K[1, 2]), -cal.T_c1_c0[0, 3], H, W)
        R1, maps = np.eye(3), None
        note = "calibration already rectified: images used as stored"
    else:
        rect = stereo_rectification(
            {"K": cal.K0, "D": cal.D0, "size": (W, H), "T_BS": np.eye(4)},
            {"K": cal.K1, "D": cal.D1, "size": (W, H), "T_BS": se3_inverse(cal.T_c1_c0)},
            rectify_alpha,
        )
        P1, P2 = rect["P1"], rect["P2"]
        rig = StereoRig(Pinhole(P1[0, 0], P1[1, 1], P1[0, 2], P1[1, 2]), -P2[0, 3] / P2[0, 0], H, W)
        R1 = rect["R1"]
        maps = [
            cv2.initUndistortRectifyMap(K, D, R, P, (W, H), cv2.CV_32FC1)
            for K, D, R, P in ((cal.K0, cal.D0, rect["R1"], P1), (cal.K1, cal.D1, rect["R2"], P2))
        ]
        note = f"rectified with cv2.stereoRectify (alpha={rectify_alpha:g})"

    want_l, want_r = tl[a], tr[b]
    start_log = np.minimum(np.asarray(log[left], np.int64)[a], np.asarray(log[right], np.int64)[b])
    files = [(pathlib.Path(f"{root}#{left}@{sl}"), pathlib.Path(f"{root}#{right}@{sr}")) for sl, sr in zip(want_l, want_r)]
    stream = _Stream(root, left, right, start_log)

    def read_pair(i: int) -> tuple[np.ndarray, np.ndarray]:
        ml, mr = stream.pair(i, int(want_l[i]), int(want_r[i]))
        out = []
        for msg, f, m in zip((ml, mr), files[i], maps or (None, None)):
            img = _to_gray(msg, str(f))
            if img.shape != (H, W):
                raise JaxlocError(f, f"image is {img.shape[1]}x{img.shape[0]} but the calibration says {W}x{H}")
            if m is not None:
                img = cv2.remap(img, m[0], m[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            out.append(img)
        return out[0], out[1]

    # Split the ns so float64 seconds keep sub-µs resolution (as the EuRoC loader does).
    times_s = (want_l // 1_000_000_000).astype(np.float64) + (want_l % 1_000_000_000).astype(np.float64) * 1e-9
    poses, gt_path = None, None
    if gt_topic is not None:
        if gt_t.size == 0:
            raise JaxlocError(root, f"--gt-topic {gt_topic!r} has no messages")
        o = np.argsort(gt_t, kind="stable")
        T_w_b, _ = interpolate_poses(gt_t[o], gt_T[o], want_l, tolerance=int(round(gt_tolerance_s * 1e9)))
        T_b_c0 = se3_inverse(cal.T_c0_body) if cal.T_c0_body is not None else np.eye(4)
        T_c0_rect0 = np.eye(4)
        T_c0_rect0[:3, :3] = R1.T
        poses = T_w_b @ T_b_c0 @ T_c0_rect0
        gt_path = pathlib.Path(f"{root}#{gt_topic}")
    folder = root if root.is_dir() else root.parent
    return SequenceSource(
        format="rosbag",
        path=root,
        times=times_s,
        rig=rig,
        read_pair=read_pair,
        files=files,
        poses=poses,
        gt_path=gt_path,
        meta=read_meta(folder),
        route_path=find_route(folder),
        notes=(f"topics {left} / {right}", f"calibration {cal.path} ({cal.layout})", note),
    )


class _Stream:
    """Sequential access to the image messages of a bag, restartable at any frame.

    Frames are requested in order while a sequence streams its chunks, so the bag is
    read forward once; a request out of order reopens the bag at the frame's receive
    time (``messages(start=...)``, which the bag indices make cheap).
    """

    def __init__(self, path: pathlib.Path, left: str, right: str, start_log: np.ndarray):
        self._path, self._topics, self._start_log = path, (left, right), start_log
        self._reader = None
        self._gen = None
        self._next = -1
        self._pending: dict[tuple[str, int], object] = {}
        self._lock = threading.Lock()

    def _restart(self, i: int) -> None:
        # The reader is closed here, on a restart, not by a context manager inside a
        # generator: that would run its close during interpreter shutdown.
        if self._reader is not None:
            self._reader.close()
        self._reader = reader = _reader(self._path)
        reader.open()
        conns = [c for c in reader.connections if c.topic in self._topics]
        raw = reader.messages(connections=conns, start=int(self._start_log[i]))
        self._gen = ((c.topic, reader.deserialize(r, c.msgtype)) for c, _, r in raw)
        self._pending = {}

    def pair(self, i: int, stamp_left: int, stamp_right: int):
        with self._lock:
            if i != self._next or self._gen is None:
                self._restart(i)
            want = {(self._topics[0], stamp_left), (self._topics[1], stamp_right)}
            while not want <= self._pending.keys():
                try:
                    topic, msg = next(self._gen)
                except StopIteration:
                    self._gen = None
                    raise JaxlocError(self._path, f"frame {i}: image message(s) not found when reading the bag again") from None
                stamp = _stamp_ns(msg)
                if stamp >= (stamp_left if topic == self._topics[0] else stamp_right):
                    self._pending[(topic, stamp)] = msg
            msgs = [self._pending.pop(k) for k in ((self._topics[0], stamp_left), (self._topics[1], stamp_right))]
            # Messages older than this frame's are never asked for again in forward order.
            self._pending = {k: v for k, v in self._pending.items() if k[1] > min(stamp_left, stamp_right)}
            self._next = i + 1
            return msgs[0], msgs[1]
