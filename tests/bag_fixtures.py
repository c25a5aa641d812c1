"""Writers of small ROS bags (ROS 2 sqlite3 / MCAP, ROS 1) and calibration YAMLs for the
bag loader tests, straight from ``rosbags`` and OpenCV (no jaxloc code)."""

from __future__ import annotations

import pathlib

import cv2
import numpy as np
import yaml
from scipy.spatial.transform import Rotation

# 2011-09-26 in UNIX seconds (the KITTI recording day): stamps look like real ones.
BASE_NS = 1_317_000_000 * 1_000_000_000


def kalibr_yaml(path: pathlib.Path, K0, D0, K1, D1, size, T_c1_c0, topics=("/cam0/image_raw", "/cam1/image_raw")) -> pathlib.Path:
    def cam(K, D, topic):
        return {
            "camera_model": "pinhole",
            "intrinsics": [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])],
            "distortion_model": "radtan",
            "distortion_coeffs": [float(v) for v in D],
            "resolution": [int(size[0]), int(size[1])],
            "rostopic": topic,
        }

    y = {"cam0": cam(K0, D0, topics[0]), "cam1": cam(K1, D1, topics[1])}
    y["cam1"]["T_cn_cnm1"] = np.asarray(T_c1_c0, float).tolist()
    path.write_text(yaml.safe_dump(y))
    return path


def orbslam3_yaml(path: pathlib.Path, K0, D0, K1, D1, size, T_c1_c0) -> pathlib.Path:
    """ORB-SLAM3 stereo settings as its Examples/Stereo/EuRoC.yaml lays them out
    (``%YAML:1.0``, ``Stereo.T_c1_c2`` = pose of the right camera in the left one)."""
    lines = ["%YAML:1.0", "", 'Camera.type: "PinHole"']
    for i, (K, D) in enumerate(((K0, D0), (K1, D1)), 1):
        for name, v in zip(("fx", "fy", "cx", "cy"), (K[0, 0], K[1, 1], K[0, 2], K[1, 2])):
            lines.append(f"Camera{i}.{name}: {float(v)!r}")
        for name, v in zip(("k1", "k2", "p1", "p2"), D):
            lines.append(f"Camera{i}.{name}: {float(v)!r}")
    lines += [f"Camera.width: {int(size[0])}", f"Camera.height: {int(size[1])}", "Camera.fps: 20", ""]
    T = np.linalg.inv(np.asarray(T_c1_c0, float))
    data = ", ".join(repr(float(v)) for v in T.reshape(-1))
    lines += ["Stereo.T_c1_c2: !!opencv-matrix", "  rows: 4", "  cols: 4", "  dt: f", f"  data: [{data}]", ""]
    path.write_text("\n".join(lines))
    return path


def write_bag(
    path: pathlib.Path,
    pairs,
    stamps_ns,
    *,
    kind: str = "ros2",
    compressed: bool = False,
    poses=None,
    topics=("/cam0/image_raw", "/cam1/image_raw"),
    gt_topic: str = "/gt/pose",
) -> pathlib.Path:
    """A bag with (left, right) uint8 images at `stamps_ns`, and PoseStamped GT if `poses`.

    `kind`: ``"ros2"`` (sqlite3), ``"mcap"`` (ROS 2, MCAP storage) or ``"ros1"``.
    `compressed`: lossless PNG ``CompressedImage`` instead of mono8 ``Image``.
    """
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE if kind != "ros1" else Stores.ROS1_NOETIC)
    T = ts.types
    img_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    if kind == "ros1":
        from rosbags.rosbag1 import Writer

        writer, ser = Writer(path), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer, ser = Writer(path, version=8, storage_plugin=plugin), ts.serialize_cdr

    def header(ns, seq):
        stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        if kind == "ros1":
            return T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id="cam")
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id="cam")

    with writer:
        conns = [writer.add_connection(t, img_type, typestore=ts) for t in topics]
        gt = writer.add_connection(gt_topic, "geometry_msgs/msg/PoseStamped", typestore=ts) if poses is not None else None
        for k, ((left, right), ns) in enumerate(zip(pairs, stamps_ns)):
            ns = int(ns)
            for conn, img in zip(conns, (left, right)):
                if compressed:
                    data = np.frombuffer(cv2.imencode(".png", img)[1].tobytes(), np.uint8)
                    msg = T[img_type](header=header(ns, k), format="png", data=data)
                else:
                    h, w = img.shape
                    msg = T[img_type](header=header(ns, k), height=h, width=w, encoding="mono8", is_bigendian=0, step=w, data=img.reshape(-1))
                writer.write(conn, ns, ser(msg, img_type))
            if gt is not None:
                M = np.asarray(poses[k], float)
                q = Rotation.from_matrix(M[:3, :3]).as_quat()
                pose = T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=M[0, 3], y=M[1, 3], z=M[2, 3]),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
                )
                msg = T["geometry_msgs/msg/PoseStamped"](header=header(ns, k), pose=pose)
                writer.write(gt, ns, ser(msg, "geometry_msgs/msg/PoseStamped"))
    return path
