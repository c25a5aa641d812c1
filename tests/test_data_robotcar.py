"""Oxford RobotCar loader: Bayer GBRG demosaicing, SDK models, LUT undistortion, INS GT."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest
from scipy.ndimage import map_coordinates
from scipy.spatial.transform import Rotation

from data_fixtures import mosaic_gbrg, write_robotcar_dir
from jaxloc.data import SequenceWarning, open_sequence
from jaxloc.data._robotcar import BAYER_GBRG_TO_BGR, demosaic_gbrg

T0_US = 1418381798000000  # a UNIX time in µs (December 2014)
IMG_US = T0_US + np.array([0, 62_513, 125_007, 187_531, 250_000, 311_999])
INS_US = T0_US - 40_000 + 20_000 * np.arange(20)  # 50 Hz, covering the images


def _ins_motion(t_us):
    """Closed-form INS motion: straight line at constant velocity, constant yaw rate."""
    dt = (np.asarray(t_us) - T0_US) * 1e-6
    return np.stack(
        [5735000.0 + 8.0 * dt, 620000.0 + 3.0 * dt, -110.0 + 0.05 * dt,
         np.full_like(dt, 0.01), np.full_like(dt, -0.02), 0.4 + 0.5 * dt], axis=1
    )  # fmt: skip


def _se3(xyzrpy):
    """Reference pose [Rz(yaw) Ry(pitch) Rx(roll) | t] via scipy's intrinsic ZYX Euler angles."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("ZYX", [xyzrpy[5], xyzrpy[4], xyzrpy[3]]).as_matrix()
    T[:3, 3] = xyzrpy[:3]
    return T


@pytest.fixture
def calib(shared_data):
    return shared_data / "robotcar_calib"


@pytest.fixture
def traversal(tmp_path):
    root = tmp_path / "2014-12-12-10-45-15"
    colours = write_robotcar_dir(root, IMG_US, INS_US, _ins_motion(INS_US))
    return root, colours


def test_opencv_bayer_code_for_gbrg():
    h, w = 32, 32
    bgr = np.zeros((h, w, 3), np.uint8)
    colours = {(0, 0): (200, 40, 90), (0, 1): (20, 220, 60), (1, 0): (70, 30, 240), (1, 1): (250, 250, 10)}
    for (i, j), c in colours.items():
        bgr[16 * i : 16 * i + 16, 16 * j : 16 * j + 16] = c
    raw = mosaic_gbrg(bgr)
    assert BAYER_GBRG_TO_BGR == cv2.COLOR_BayerGR2BGR  # docs/formats.md's claim, verified below
    out = demosaic_gbrg(raw).astype(int)
    wrong = cv2.cvtColor(raw, cv2.COLOR_BayerGB2BGR).astype(int)
    for (i, j), c in colours.items():
        sl = (slice(16 * i + 3, 16 * i + 13), slice(16 * j + 3, 16 * j + 13))
        assert np.abs(out[sl] - np.array(c)).max() <= 1, (i, j, out[sl][4, 4], c)
        # the neighbouring code, COLOR_BayerGB2BGR, swaps red and blue
        assert np.abs(wrong[sl] - np.array(c[::-1])).max() <= 1


def test_traversal_rig_frames_and_interpolated_gt(traversal, calib):
    root, colours = traversal
    with pytest.warns(SequenceWarning, match="no distortion LUT"):
        seq = open_sequence(root, models_dir=calib / "models")
    assert seq.format == "robotcar" and len(seq) == len(IMG_US)
    assert (seq.height, seq.width) == (32, 48)
    cam = seq.rig.cam
    np.testing.assert_allclose([float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy)],
                               [983.044006, 983.044006, 643.646973, 493.378998], rtol=1e-6)
    np.testing.assert_allclose(float(seq.rig.baseline), 0.239983, rtol=1e-6)
    np.testing.assert_array_equal(seq.times, IMG_US * 1e-6)

    left, _ = seq.frame(2)
    gray = cv2.cvtColor(colours[int(IMG_US[2])], cv2.COLOR_BGR2GRAY).astype(np.float32) / 255
    assert np.abs(left - gray)[2:-2, 2:-2].mean() < 0.01  # demosaic of a smooth image

    # Closed form: camera = INS pose · (G_vehicle_ins⁻¹ · G_vehicle_stereo) · G_camera_image.
    G_v_ins = _se3(np.loadtxt(calib / "extrinsics" / "ins.txt"))
    G_v_stereo = _se3(np.loadtxt(calib / "extrinsics" / "stereo.txt"))
    G_st_img = np.loadtxt(calib / "models" / "stereo_wide_left.txt", skiprows=1)
    T_w_cam = np.stack([_se3(x) @ np.linalg.inv(G_v_ins) @ G_v_stereo @ G_st_img for x in _ins_motion(IMG_US)])
    expected = np.linalg.inv(T_w_cam[0]) @ T_w_cam
    # the images fall between INS samples (integer division would snap them to a sample)
    frac = ((IMG_US - INS_US[0]) % 20_000) / 20_000
    assert (frac[1:4] > 0.1).all()
    np.testing.assert_allclose(seq.poses, expected, atol=2e-6)
    np.testing.assert_allclose(seq.poses[0], np.eye(4), atol=1e-12)
    # the camera looks along the vehicle's x: forward motion is along the optical z
    assert seq.poses[-1][2, 3] > 2.0
    np.testing.assert_allclose(seq.gt_path_length(), np.linalg.norm(np.diff(expected[:, :3, 3], axis=0), axis=1).sum(), rtol=1e-6)


def test_distortion_lut_matches_sdk_bilinear_lookup(traversal, calib, tmp_path):
    root, _ = traversal
    models = tmp_path / "models"
    models.mkdir()
    for name in ("stereo_wide_left.txt", "stereo_wide_right.txt"):
        shutil.copy(calib / "models" / name, models)
    h, w = 32, 48
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    u_src, v_src = 1.3 + 0.9 * uu + 0.02 * vv, 2.1 + 0.8 * vv
    np.stack([u_src.ravel(), v_src.ravel()]).astype(np.float64).tofile(models / "stereo_wide_left_distortion_lut.bin")
    np.stack([uu.ravel(), vv.ravel()]).tofile(models / "stereo_wide_right_distortion_lut.bin")  # identity
    with pytest.warns(SequenceWarning):
        raw = open_sequence(root, models_dir=calib / "models", gt=None)
    seq = open_sequence(root, models_dir=models, extrinsics_dir=calib / "extrinsics")
    l_raw, r_raw = raw.frame(1)
    left, right = seq.frame(1)
    ref = map_coordinates(l_raw.astype(np.float64), [v_src, u_src], order=1)  # the SDK's lookup
    inside = (u_src <= w - 1) & (v_src <= h - 1)
    assert inside.sum() > 0.6 * h * w
    np.testing.assert_allclose(left[inside], ref[inside], atol=4e-3)  # OpenCV remap: 1/32 px weights
    np.testing.assert_allclose(right, r_raw, atol=1e-6)
    assert not np.allclose(left[inside], l_raw[inside], atol=0.02)  # the LUT did something


def test_narrow_pair_uses_centre_camera_offset(traversal, calib):
    root, _ = traversal
    shutil.copytree(root / "stereo" / "left", root / "stereo" / "centre")
    with pytest.warns(SequenceWarning):
        wide = open_sequence(root, models_dir=calib / "models")
    with pytest.warns(SequenceWarning):
        narrow = open_sequence(root, models_dir=calib / "models", pair="narrow")
    np.testing.assert_allclose(float(narrow.rig.baseline), 0.119997, rtol=1e-6)
    np.testing.assert_allclose(float(narrow.rig.cam.fx), 964.828979, rtol=1e-6)
    D = np.eye(4)
    D[0, 3] = 0.239983 - 0.119997  # the centre camera sits this far right of the left one
    np.testing.assert_allclose(narrow.poses, np.linalg.inv(D) @ wide.poses @ D, atol=1e-6)


def test_missing_frames_are_skipped_with_a_warning(traversal, calib):
    root, _ = traversal
    for side in ("left", "right"):
        (root / "stereo" / side / f"{IMG_US[3]}.png").unlink()
    with pytest.warns(SequenceWarning) as record:
        seq = open_sequence(root, models_dir=calib / "models")
    assert any("1 of 6 stereo frames have no images" in str(w.message) for w in record)
    np.testing.assert_array_equal(seq.times, np.delete(IMG_US, 3) * 1e-6)


def test_info_on_a_traversal(traversal, calib, capsys):
    from jaxloc.cli.main import main

    root, _ = traversal
    assert main(["info", str(root), "--models-dir", str(calib / "models"), "--check"]) == 0
    out, err = capsys.readouterr()
    assert "robotcar" in out and "0.240 m" in out and "frames      6" in out
    assert err.strip().splitlines() == [
        f"jaxloc: warning: {calib / 'models'}: no distortion LUT for stereo_wide_left/stereo_wide_right: "
        "treating images as rectified"
    ]


def test_gt_that_does_not_cover_the_selection_is_dropped_with_a_warning(tmp_path, calib):
    root = tmp_path / "t"
    ins_us = INS_US[:9]  # ends at T0 + 120 ms; with the 50 ms tolerance it covers images 0..2
    write_robotcar_dir(root, IMG_US, ins_us, _ins_motion(ins_us))
    with pytest.warns(SequenceWarning) as record:
        seq = open_sequence(root, models_dir=calib / "models")
    assert seq.poses is None
    assert any("ground truth covers frames 0..2 of the 6 selected" in str(w.message) for w in record)
    with pytest.warns(SequenceWarning):
        head = open_sequence(root, models_dir=calib / "models", max_frames=3)
    assert head.poses is not None and head.poses.shape == (3, 4, 4)
