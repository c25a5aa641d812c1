"""ROS bag loader: KITTI frames written to ROS 2 (sqlite3, MCAP) and ROS 1 bags read back
frame-exact with their stamps and GT; a distorted pair rectified exactly as the EuRoC
loader does (Kalibr and ORB-SLAM3 calibrations); `jaxloc run` on a bag gives the
folder's trajectory; one-line errors."""

from __future__ import annotations

import json
import pathlib

import cv2
import numpy as np
import pytest

pytest.importorskip("rosbags.image", reason="the ROS bag loader needs jaxloc[ros] (rosbags, rosbags-image)")

from bag_fixtures import BASE_NS, kalibr_yaml, orbslam3_yaml, write_bag  # noqa: E402
from jaxloc.cli.main import main  # noqa: E402
from jaxloc.data import open_sequence, read_kitti_poses, read_times  # noqa: E402

N_BAG = 12  # frames of kitti_clip in the bag: the first 12 (~1.2 s, ~11 m)


def _kitti_calib(root: pathlib.Path):
    P = {k: np.array(v.split(), float).reshape(3, 4) for k, v in (ln.split(":") for ln in (root / "calib.txt").read_text().splitlines() if ln.strip())}
    K = P["P0"][:, :3]
    T_c1_c0 = np.eye(4)
    T_c1_c0[0, 3] = P["P1"][0, 3] / P["P1"][0, 0]  # = -baseline (KITTI: P1[0,3] = -fx·b)
    return K, T_c1_c0


def _kitti_pairs(root: pathlib.Path, n: int):
    return [
        tuple(cv2.imread(str(root / d / f"{k:06d}.png"), cv2.IMREAD_GRAYSCALE) for d in ("image_0", "image_1"))
        for k in range(n)
    ]


@pytest.fixture(scope="module")
def kitti():
    from conftest import SHARED_DATA

    root = SHARED_DATA / "kitti_clip"
    if not root.is_dir():
        pytest.skip(f"shared data not found at {root}")
    return root


@pytest.fixture(scope="module")
def kitti_bag(kitti, tmp_path_factory):
    """A ROS 2 (sqlite3) bag of the first 12 frames, mono8, with PoseStamped GT, and its Kalibr file."""
    tmp = tmp_path_factory.mktemp("bag")
    times = read_times(kitti / "times.txt")[:N_BAG]
    poses = read_kitti_poses(kitti / "poses.txt").as_matrices()[:N_BAG]
    stamps = BASE_NS + np.round(times * 1e9).astype(np.int64)
    bag = write_bag(tmp / "kitti_ros2", _kitti_pairs(kitti, N_BAG), stamps, poses=poses)
    K, T = _kitti_calib(kitti)
    h, w = cv2.imread(str(kitti / "image_0" / "000000.png"), cv2.IMREAD_GRAYSCALE).shape
    calib = kalibr_yaml(tmp / "camchain.yaml", K, np.zeros(4), K, np.zeros(4), (w, h), T)
    return bag, calib, stamps, poses


def test_ros2_bag_reads_back_frame_exact(kitti, kitti_bag):
    bag, calib, stamps, poses = kitti_bag
    seq = open_sequence(bag, calib=calib, gt_topic="/gt/pose")  # topics from the Kalibr rostopic
    ref = open_sequence(kitti, max_frames=N_BAG)
    assert seq.format == "rosbag" and len(seq) == N_BAG
    for k in range(N_BAG):
        (l, r), (l0, r0) = seq.frame(k), ref.frame(k)
        assert np.array_equal(l, l0) and np.array_equal(r, r0), k
    # float64 seconds at 1.3e9 s resolve 2.4e-7 s
    np.testing.assert_allclose(seq.times, stamps / 1e9, rtol=0, atol=3e-7)
    for a, b in ((seq.rig.cam.fx, ref.rig.cam.fx), (seq.rig.cam.cx, ref.rig.cam.cx), (seq.rig.cam.cy, ref.rig.cam.cy), (seq.rig.baseline, ref.rig.baseline)):
        assert float(a) == pytest.approx(float(b), rel=1e-6)
    np.testing.assert_allclose(seq.poses, ref.poses, atol=1e-9)
    # out of order: the reader restarts inside the bag
    assert np.array_equal(seq.frame(3)[0], ref.frame(3)[0]) and np.array_equal(seq.frame(1)[1], ref.frame(1)[1])


def test_info_on_a_bag(kitti_bag, capsys):
    bag, calib, _, _ = kitti_bag
    assert main(["info", str(bag), "--calib", str(calib), "--gt-topic", "/gt/pose", "--check", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == "rosbag" and info["frames"] == N_BAG and info["checked"]
    assert info["gt"] == f"{bag}#/gt/pose" and info["fps"] == pytest.approx(10.0, rel=1e-3)


@pytest.mark.parametrize("kind,compressed", [("mcap", True), ("ros1", False)])
def test_mcap_and_ros1_bags(kitti, tmp_path, kind, compressed):
    n = 3
    pairs = _kitti_pairs(kitti, n)
    stamps = BASE_NS + np.arange(n, dtype=np.int64) * 103_000_000
    path = tmp_path / ("b.bag" if kind == "ros1" else "b_mcap")
    write_bag(path, pairs, stamps, kind=kind, compressed=compressed, topics=("/l", "/r"))
    if kind == "mcap":
        path = next(path.glob("*.mcap"))  # one MCAP file, without its metadata.yaml
    K, T = _kitti_calib(kitti)
    calib = orbslam3_yaml(tmp_path / "orb.yaml", K, np.zeros(4), K, np.zeros(4), pairs[0][0].shape[::-1], T)
    seq = open_sequence(path, calib=calib, left="/l", right="/r")
    assert len(seq) == n and seq.poses is None
    for k in range(n):
        l, r = seq.frame(k)
        assert np.array_equal(l, pairs[k][0] / np.float32(255)) and np.array_equal(r, pairs[k][1] / np.float32(255))
    np.testing.assert_allclose(seq.times - seq.times[0], np.arange(n) * 0.103, atol=3e-7)  # float64 at 1.3e9 s


def test_distorted_pair_rectified_like_euroc(shared_data, tmp_path):
    """EuRoC's raw cam0/cam1 in a bag + a Kalibr / ORB-SLAM3 file from its sensor.yaml
    give exactly the EuRoC loader's rectified frames and rig."""
    euroc = shared_data / "euroc_micro"
    ref = open_sequence(euroc, max_frames=2)
    import yaml

    cams = []
    for c in ("cam0", "cam1"):
        text = (euroc / "mav0" / c / "sensor.yaml").read_text().replace("%YAML:1.0", "")
        y = yaml.safe_load(text)
        fu, fv, cu, cv = y["intrinsics"]
        cams.append((np.array([[fu, 0, cu], [0, fv, cv], [0, 0, 1.0]]), np.array(y["distortion_coefficients"]), tuple(y["resolution"]), np.array(y["T_BS"]["data"]).reshape(4, 4)))
    T_c1_c0 = np.linalg.inv(cams[1][3]) @ cams[0][3]
    files = [ref.files(k) for k in range(2)]
    pairs = [tuple(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in fs) for fs in files]
    stamps = [int(pathlib.Path(fs[0]).stem) for fs in files]
    bag = write_bag(tmp_path / "euroc_bag", pairs, stamps)
    ka = kalibr_yaml(tmp_path / "k.yaml", cams[0][0], cams[0][1], cams[1][0], cams[1][1], cams[0][2], T_c1_c0)
    for calib in (ka, orbslam3_yaml(tmp_path / "o.yaml", cams[0][0], cams[0][1], cams[1][0], cams[1][1], cams[0][2], T_c1_c0)):
        seq = open_sequence(bag, calib=calib, left="/cam0/image_raw", right="/cam1/image_raw")
        assert float(seq.rig.baseline) == pytest.approx(float(ref.rig.baseline), rel=1e-5)
        assert float(seq.rig.cam.fx) == pytest.approx(float(ref.rig.cam.fx), rel=1e-5)
        for k in range(2):
            (l, r), (l0, r0) = seq.frame(k), ref.frame(k)
            tol = 0 if calib == ka else 1e-4  # ORB-SLAM3 stores the inverse: float64 rounding
            assert np.abs(l - l0).max() <= tol and np.abs(r - r0).max() <= tol
        # the rectification did something: rows of raw and rectified differ
        assert np.abs(seq.frame(0)[0] - pairs[0][0] / 255.0).mean() > 0.01


@pytest.mark.slow
def test_run_on_bag_gives_the_folders_trajectory(kitti, kitti_bag, tmp_path):
    from conftest import ROOT
    from jaxloc.data import read_tum

    bag, calib, _, _ = kitti_bag
    sets = [a for s in ("height=48", "width=160", "chunk=12", "frontend.update_iters=1", "frontend.track_iters=1", "frontend.track_rounds=1") for a in ("--set", s)]
    common = ["--config", str(ROOT / "configs/mds.yaml"), "--max-frames", str(N_BAG), "--no-progress", *sets]
    assert main(["run", str(kitti), "--out", str(tmp_path / "folder"), *common]) == 0
    assert main(["run", str(bag), "--calib", str(calib), "--gt-topic", "/gt/pose", "--out", str(tmp_path / "bag"), *common]) == 0
    a, b = read_tum(tmp_path / "folder" / "trajectory.tum"), read_tum(tmp_path / "bag" / "trajectory.tum")
    assert len(a.timestamps) == len(b.timestamps) == N_BAG
    gap = np.abs(np.asarray(a.positions) - np.asarray(b.positions)).max()
    print(f"max position difference folder vs bag: {gap:.3g} m")
    assert gap <= 1e-6  # same frames, same rig: the same run (measured: 0 m)
    ma, mb = (json.loads((tmp_path / d / "metrics.json").read_text()) for d in ("folder", "bag"))
    assert mb["ate_m"] == pytest.approx(ma["ate_m"], rel=1e-6)  # GT from the pose topic = poses.txt
    assert np.linalg.norm(np.asarray(a.positions)[-1]) > 5.0  # the car drove ~11 m: a real trajectory


def test_bag_errors(kitti_bag, kitti, tmp_path, capsys):
    bag, calib, _, _ = kitti_bag
    cases = [
        ([str(bag)], "a ROS bag needs --calib"),
        ([str(bag), "--calib", str(calib), "--left", "/nope"], "--left topic '/nope' is not in the bag; image topics: /cam0/image_raw, /cam1/image_raw"),
        ([str(bag), "--calib", str(calib), "--gt-topic", "/cam0/image_raw"], "not a pose"),
        ([str(kitti), "--calib", str(calib)], "--calib apply to ROS bags only"),
        ([str(bag), "--calib", str(tmp_path / "none.yaml")], "missing stereo calibration file"),
    ]
    bad = tmp_path / "bad.bag"
    bad.write_bytes(b"#ROSBAG V2.0\nthis is not a bag")
    cases.append(([str(bad), "--calib", str(calib)], "cannot read the bag"))
    cfg = pathlib.Path(__file__).resolve().parents[1] / "configs" / "mds.yaml"
    for argv, msg in cases:
        code = main(["run", *argv, "--config", str(cfg), "--out", str(tmp_path / "o"), "--no-progress"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2, argv
        assert len(err) == 1 and err[0].startswith("jaxloc: error: ") and msg in err[0], err


def test_body_frame_gt_and_rectified_orbslam3(kitti, tmp_path):
    """GT on a body (IMU) frame moved to the camera with Kalibr's T_cam_imu; an ORB-SLAM3
    "Rectified" file (Camera1.* and the baseline Stereo.b) used as stored."""
    import yaml
    from scipy.spatial.transform import Rotation

    n = 3
    pairs = _kitti_pairs(kitti, n)
    poses = read_kitti_poses(kitti / "poses.txt").as_matrices()[:n]
    T_cam_imu = np.eye(4)
    T_cam_imu[:3, :3] = Rotation.from_euler("zyx", [90, 5, -90], degrees=True).as_matrix()
    T_cam_imu[:3, 3] = (0.3, -1.1, 0.8)
    body = poses @ T_cam_imu[None]  # T_world_imu = T_world_cam · T_cam_imu
    stamps = BASE_NS + np.arange(n, dtype=np.int64) * 100_000_000
    bag = write_bag(tmp_path / "b", pairs, stamps, poses=body)
    K, T = _kitti_calib(kitti)
    h, w = pairs[0][0].shape
    kal = kalibr_yaml(tmp_path / "k.yaml", K, np.zeros(4), K, np.zeros(4), (w, h), T)
    y = yaml.safe_load(kal.read_text())
    y["cam0"]["T_cam_imu"] = T_cam_imu.tolist()
    kal.write_text(yaml.safe_dump(y))
    seq = open_sequence(bag, calib=kal, gt_topic="/gt/pose")
    ref = open_sequence(kitti, max_frames=n)
    np.testing.assert_allclose(seq.poses, ref.poses, atol=1e-9)

    orb = tmp_path / "rect.yaml"
    orb.write_text(
        "%YAML:1.0\nCamera.type: \"Rectified\"\n"
        + "".join(f"Camera1.{k}: {float(v)!r}\n" for k, v in zip(("fx", "fy", "cx", "cy"), (K[0, 0], K[1, 1], K[0, 2], K[1, 2])))
        + f"Camera.width: {w}\nCamera.height: {h}\nStereo.b: {float(-T[0, 3])!r}\n"
    )
    seq = open_sequence(bag, calib=orb, left="/cam0/image_raw", right="/cam1/image_raw")
    assert float(seq.rig.baseline) == pytest.approx(float(ref.rig.baseline), rel=1e-6)
    assert np.array_equal(seq.frame(2)[1], ref.frame(2)[1])


def test_unpaired_images_are_skipped_with_a_warning(kitti, tmp_path):
    from jaxloc.data import SequenceWarning

    pairs = _kitti_pairs(kitti, 4)
    stamps = BASE_NS + np.arange(4, dtype=np.int64) * 100_000_000
    bag = write_bag(tmp_path / "b", pairs, stamps)
    # a second bag whose right image of frame 2 comes 5 ms late: beyond the 1 ms pairing tolerance
    late = stamps.copy()
    K, T = _kitti_calib(kitti)
    h, w = pairs[0][0].shape
    calib = kalibr_yaml(tmp_path / "k.yaml", K, np.zeros(4), K, np.zeros(4), (w, h), T)
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    Img, Hdr, Time = (ts.types[k] for k in ("sensor_msgs/msg/Image", "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    late[2] += 5_000_000
    with Writer(tmp_path / "late", version=8) as wr:
        conns = [wr.add_connection(t, Img.__msgtype__, typestore=ts) for t in ("/cam0/image_raw", "/cam1/image_raw")]
        for k, (l, r) in enumerate(pairs):
            for c, img, ns in ((conns[0], l, int(stamps[k])), (conns[1], r, int(late[k]))):
                msg = Img(header=Hdr(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="c"), height=h, width=w, encoding="mono8", is_bigendian=0, step=w, data=img.reshape(-1))
                wr.write(c, ns, ts.serialize_cdr(msg, Img.__msgtype__))
    assert len(open_sequence(bag, calib=calib)) == 4
    with pytest.warns(SequenceWarning, match="2 image\\(s\\) without a partner within 1 ms"):
        seq = open_sequence(tmp_path / "late", calib=calib)
    assert len(seq) == 3
    assert np.array_equal(seq.frame(2)[0], pairs[3][0] / np.float32(255))  # frame 2 dropped: 0, 1, 3 remain
    assert open_sequence(tmp_path / "late", calib=calib, sync_tolerance_s=0.01).times.shape == (4,)
