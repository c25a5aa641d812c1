"""EuRoC loader: stereo rectification (rows align, rig consistent with the images), GT, skips."""

from __future__ import annotations

import pathlib

import cv2
import numpy as np
import pytest

from jaxloc.data import SequenceWarning, open_sequence


def _read_sensor(path: pathlib.Path) -> dict:
    """Independent parse of an ASL sensor.yaml with OpenCV's FileStorage."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    seq = lambda node: np.array([node.at(i).real() for i in range(node.size())])  # noqa: E731
    fu, fv, cu, cv = seq(fs.getNode("intrinsics"))
    out = {
        "K": np.array([[fu, 0, cu], [0, fv, cv], [0, 0, 1.0]]),
        "D": seq(fs.getNode("distortion_coefficients")),
        "T_BS": seq(fs.getNode("T_BS").getNode("data")).reshape(4, 4),
        "size": tuple(int(v) for v in seq(fs.getNode("resolution"))),
    }
    fs.release()
    return out


@pytest.fixture
def euroc(shared_data):
    return shared_data / "euroc_micro"


@pytest.fixture
def cams(euroc):
    c0 = _read_sensor(euroc / "mav0" / "cam0" / "sensor.yaml")
    c1 = _read_sensor(euroc / "mav0" / "cam1" / "sensor.yaml")
    T_c1_c0 = np.linalg.inv(c1["T_BS"]) @ c0["T_BS"]
    R1, R2, P1, P2, *_ = cv2.stereoRectify(
        c0["K"], c0["D"], c1["K"], c1["D"], c0["size"], T_c1_c0[:3, :3].copy(), T_c1_c0[:3, 3:].copy(),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=0.0,
    )  # fmt: skip
    return c0, c1, T_c1_c0, R1


def _orb_dy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row offsets (px) of ratio-test ORB matches between two images."""
    a, b = (np.rint(x * 255).astype(np.uint8) for x in (a, b))
    orb = cv2.ORB_create(1500)
    ka, da = orb.detectAndCompute(a, None)
    kb, db = orb.detectAndCompute(b, None)
    pairs = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(da, db, k=2)
    m = [x for x, y in pairs if x.distance < 0.7 * y.distance]
    return np.array([ka[x.queryIdx].pt[1] - kb[x.trainIdx].pt[1] for x in m])


def test_euroc_micro_rig_times_and_rows_align(euroc, cams):
    c0, _, T_c1_c0, _ = cams
    seq = open_sequence(euroc)
    assert seq.format == "euroc" and len(seq) == 20 and (seq.height, seq.width) == (480, 752)
    rows = [s.split(",") for s in (euroc / "mav0/cam0/data.csv").read_text().splitlines() if not s.startswith("#")]
    np.testing.assert_allclose(seq.times, [int(r[0]) * 1e-9 for r in rows], rtol=0, atol=1e-6)
    # rectification keeps the distance between the camera centres
    np.testing.assert_allclose(float(seq.rig.baseline), np.linalg.norm(T_c1_c0[:3, 3]), rtol=1e-5)
    left, right = seq.frame(0)
    dy = _orb_dy(left, right)
    assert len(dy) > 200
    assert np.mean(np.abs(dy) < 1.5) > 0.6, np.percentile(np.abs(dy), [25, 50, 75])
    inl = np.abs(dy)[np.abs(dy) < 3]
    assert inl.mean() < 0.6
    raw = [cv2.imread(str(f), 0).astype(np.float32) / 255 for f in seq.files(0)]
    assert np.mean(np.abs(_orb_dy(*raw)) < 1.5) < 0.1  # the check fails on unrectified images


def test_rectified_images_agree_with_the_rig(euroc, cams, tmp_path, rng):
    """Dots drawn at the distorted projections of 3-D points land where the rig projects them."""
    c0, c1, T_c1_c0, R1 = cams
    w, h = c0["size"]
    mav = tmp_path / "seq" / "mav0"
    X0 = []
    for gx in np.linspace(-0.35, 0.35, 6):
        for gy in np.linspace(-0.25, 0.25, 4):
            z = rng.uniform(1.5, 6.0)
            X0.append([gx * z, gy * z, z])
    X0 = np.array(X0)
    X1 = X0 @ T_c1_c0[:3, :3].T + T_c1_c0[:3, 3]
    ts = 1403715273262142976
    vv, uu = np.mgrid[0:h, 0:w]
    for cam, c, X in (("cam0", c0, X0), ("cam1", c1, X1)):
        (mav / cam / "data").mkdir(parents=True)
        (mav / cam / "sensor.yaml").write_text((euroc / "mav0" / cam / "sensor.yaml").read_text())
        (mav / cam / "data.csv").write_text(f"#timestamp [ns],filename\n{ts},{ts}.png\n")
        uv, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), c["K"], c["D"])
        img = np.zeros((h, w))
        for u, v in uv[:, 0]:
            img += np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2 * 1.6**2))
        cv2.imwrite(str(mav / cam / "data" / f"{ts}.png"), np.rint(np.clip(img, 0, 1) * 65535).astype(np.uint16))
    seq = open_sequence(tmp_path / "seq")
    assert seq.poses is None
    left, right = (x.astype(np.float64) for x in seq.frame(0))
    cam, b = seq.rig.cam, float(seq.rig.baseline)
    fx, fy, cx, cy = (float(v) for v in (cam.fx, cam.fy, cam.cx, cam.cy))
    Xr = X0 @ R1.T  # rectified left camera frame (OpenCV's R1 as the reference)
    for img, shift in ((left, 0.0), (right, b)):
        for x, y, z in Xr:
            u, v = fx * (x - shift) / z + cx, fy * y / z + cy
            i0, j0 = int(round(v)), int(round(u))
            win = img[i0 - 5 : i0 + 6, j0 - 5 : j0 + 6]
            gi, gj = np.mgrid[i0 - 5 : i0 + 6, j0 - 5 : j0 + 6]
            assert win.sum() > 1.0, (u, v)
            np.testing.assert_allclose([(win * gj).sum() / win.sum(), (win * gi).sum() / win.sum()], [u, v], atol=0.2)


def test_gt_is_the_rectified_left_camera(euroc, cams):
    c0, _, _, R1 = cams
    seq = open_sequence(euroc)
    tum = np.loadtxt(euroc / "groundtruth_tum.txt")
    from scipy.spatial.transform import Rotation

    def body(t):
        k = np.argmin(np.abs(tum[:, 0] - t))
        assert abs(tum[k, 0] - t) < 1e-4  # these GT rows are stamped at the image times
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(tum[k, 4:8]).as_matrix()
        T[:3, 3] = tum[k, 1:4]
        return T

    X = c0["T_BS"].copy()
    X[:3, :3] = X[:3, :3] @ R1.T  # T_body_rect0 = T_BS0 · [R1ᵀ | 0]
    T_w_c = np.stack([body(t) @ X for t in seq.times])
    np.testing.assert_allclose(seq.poses, np.linalg.inv(T_w_c[0]) @ T_w_c, atol=2e-5)
    np.testing.assert_allclose(seq.poses[0], np.eye(4), atol=1e-9)


def test_missing_image_row_is_skipped_with_a_warning(euroc, tmp_path):
    mav = tmp_path / "mav0"
    for cam in ("cam0", "cam1"):
        (mav / cam).mkdir(parents=True)
        (mav / cam / "sensor.yaml").write_text((euroc / "mav0" / cam / "sensor.yaml").read_text())
        (mav / cam / "data").symlink_to(euroc / "mav0" / cam / "data")
        lines = (euroc / "mav0" / cam / "data.csv").read_text().splitlines()
        if cam == "cam1":
            lines.insert(6, "1403715273512143000,1403715273512143000.png")  # listed, not on disk
        (mav / cam / "data.csv").write_text("\n".join(lines) + "\n")
    with pytest.warns(SequenceWarning, match="1 listed image"):
        seq = open_sequence(mav)  # mav0 itself works too
    assert len(seq) == 20


def test_asl_groundtruth_csv_is_preferred_and_matches_tum(euroc, tmp_path):
    mav = tmp_path / "mav0"
    for cam in ("cam0", "cam1"):
        (mav / cam).mkdir(parents=True)
        for name in ("sensor.yaml", "data.csv"):
            (mav / cam / name).write_text((euroc / "mav0" / cam / name).read_text())
        (mav / cam / "data").symlink_to(euroc / "mav0" / cam / "data")
    tum = np.loadtxt(euroc / "groundtruth_tum.txt")
    (mav / "state_groundtruth_estimate0").mkdir()
    lines = ["#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], v_RS_R_x"]
    for r in tum:
        q = r[[7, 4, 5, 6]]  # TUM xyzw -> ASL wxyz
        lines.append(f"{int(round(r[0] * 1e6)) * 1000}," + ",".join(f"{v:.9f}" for v in (*r[1:4], *q)) + ",0.0")
    (mav / "state_groundtruth_estimate0" / "data.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "groundtruth_tum.txt").write_text((euroc / "groundtruth_tum.txt").read_text())
    from_csv = open_sequence(tmp_path)
    from_tum = open_sequence(tmp_path, gt="tum")
    assert from_csv.gt_path.name == "data.csv" and from_tum.gt_path.name == "groundtruth_tum.txt"
    np.testing.assert_allclose(from_csv.poses, from_tum.poses, atol=1e-7)
    assert open_sequence(tmp_path, gt=None).poses is None
