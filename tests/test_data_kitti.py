"""KITTI-layout loader, StereoSequence selection / resizing / chunking, the writer, `jaxloc info`."""

from __future__ import annotations

import json
import pathlib

import cv2
import numpy as np
import pytest

from data_fixtures import write_kitti_dir
from jaxloc.cli.main import main
from jaxloc.data import SequenceWriter, open_sequence, write_sequence_dir
from jaxloc.geometry import Pinhole, StereoRig


def _calib(path: pathlib.Path) -> dict[str, np.ndarray]:
    out = {}
    for line in path.read_text().splitlines():
        k, v = line.split(":")
        out[k] = np.array(v.split(), float).reshape(3, 4)
    return out


def _f(x) -> float:
    return float(np.asarray(x))


@pytest.fixture(scope="module")
def kitti(request):
    from conftest import SHARED_DATA

    root = SHARED_DATA / "kitti_clip"
    if not root.is_dir():
        pytest.skip(f"shared data not found at {root}")
    return root


def test_kitti_clip_calibration_times_gt(kitti):
    seq = open_sequence(kitti)
    P = _calib(kitti / "calib.txt")
    assert seq.format == "kitti" and len(seq) == 51
    assert (seq.height, seq.width) == (370, 1226)
    cam = seq.rig.cam
    np.testing.assert_allclose([_f(cam.fx), _f(cam.fy), _f(cam.cx), _f(cam.cy)],
                               [P["P0"][0, 0], P["P0"][1, 1], P["P0"][0, 2], P["P0"][1, 2]], rtol=1e-6)
    np.testing.assert_allclose(_f(seq.rig.baseline), -P["P1"][0, 3] / P["P1"][0, 0], rtol=1e-6)
    np.testing.assert_allclose(_f(seq.rig.baseline), 0.537, atol=5e-4)
    np.testing.assert_array_equal(seq.times, np.loadtxt(kitti / "times.txt"))
    assert seq.times.dtype == np.float64
    rows = np.loadtxt(kitti / "poses.txt").reshape(-1, 3, 4)
    assert seq.poses.shape == (51, 4, 4)
    np.testing.assert_allclose(seq.poses[0], np.eye(4), atol=1e-6)
    np.testing.assert_allclose(seq.poses[:, :3, :], rows, atol=2e-6)  # file's first pose is I
    assert seq.route_path == kitti / "route.geojson"
    length = np.linalg.norm(np.diff(rows[:, :, 3], axis=0), axis=1).sum()
    np.testing.assert_allclose(seq.gt_path_length(), length, rtol=1e-6)
    left, right = seq.frame(7)
    assert left.dtype == np.float32 and left.shape == (370, 1226)
    np.testing.assert_array_equal(left, cv2.imread(str(kitti / "image_0/000007.png"), 0).astype(np.float32) / 255)
    np.testing.assert_array_equal(right, cv2.imread(str(kitti / "image_1/000007.png"), 0).astype(np.float32) / 255)
    np.testing.assert_array_equal(seq.frame(-1)[0], seq.frame(50)[0])
    with pytest.raises(IndexError):
        seq.frame(51)


def test_start_stride_max_frames_rebase_gt(kitti):
    seq = open_sequence(kitti, start=10, stride=3, max_frames=8)
    rows = np.loadtxt(kitti / "poses.txt").reshape(-1, 3, 4)
    T = np.concatenate([rows, np.broadcast_to([[[0, 0, 0, 1.0]]], (len(rows), 1, 4))], axis=1)
    idx = 10 + 3 * np.arange(8)
    np.testing.assert_array_equal(seq.indices, idx)
    np.testing.assert_array_equal(seq.times, np.loadtxt(kitti / "times.txt")[idx])
    expected = np.linalg.inv(T[10]) @ T[idx]  # world = the left camera of the first selected frame
    np.testing.assert_allclose(seq.poses, expected, atol=1e-5)
    np.testing.assert_array_equal(seq.frame(2)[0], open_sequence(kitti).frame(16)[0])
    assert seq.files(0)[0].name == "000010.png"


def test_resize_matches_opencv_area_and_scaled_intrinsics(kitti):
    full = open_sequence(kitti, max_frames=2)
    half = open_sequence(kitti, max_frames=2, scale=0.5, multiple_of=8)
    assert (half.height, half.width) == (184, 608)  # 185x613 cropped bottom/right to /8
    left_full = full.frame(1)[0]
    ref = cv2.resize(left_full, (613, 185), interpolation=cv2.INTER_AREA)[:184, :608]
    np.testing.assert_allclose(half.frame(1)[0], ref, atol=1e-6)
    c0, c1 = full.rig.cam, half.rig.cam
    sx, sy = 613 / 1226, 185 / 370
    np.testing.assert_allclose(_f(c1.fx), _f(c0.fx) * sx, rtol=1e-6)
    np.testing.assert_allclose(_f(c1.cx), (_f(c0.cx) + 0.5) * sx - 0.5, rtol=1e-6)
    np.testing.assert_allclose(_f(c1.cy), (_f(c0.cy) + 0.5) * sy - 0.5, rtol=1e-6)
    np.testing.assert_allclose(_f(half.rig.baseline), _f(full.rig.baseline))


def test_resized_intrinsics_follow_the_image_content(tmp_path):
    """A blob at the projection of a 3-D point stays at its projection after INTER_AREA resizing."""
    h, w = 60, 80
    rig = StereoRig(Pinhole(50.0, 48.0, 39.2, 29.7), 0.3, h, w)
    p_cam = np.array([0.21, -0.13, 2.0])
    u = 50.0 * p_cam[0] / p_cam[2] + 39.2
    v = 48.0 * p_cam[1] / p_cam[2] + 29.7
    vv, uu = np.mgrid[0:h, 0:w]
    blob = np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2 * 2.5**2))
    write_sequence_dir(tmp_path, [blob], [blob], [0.0], rig, bit_depth=16)
    for size in ((45, 60), (30, 40), (48, 56)):
        seq = open_sequence(tmp_path, size=size)
        img = seq.frame(0)[0].astype(np.float64)
        gv, gu = np.mgrid[0 : size[0], 0 : size[1]]
        cam = seq.rig.cam
        u_ref = _f(cam.fx) * p_cam[0] / p_cam[2] + _f(cam.cx)
        v_ref = _f(cam.fy) * p_cam[1] / p_cam[2] + _f(cam.cy)
        np.testing.assert_allclose([(img * gu).sum() / img.sum(), (img * gv).sum() / img.sum()], [u_ref, v_ref], atol=0.02)


def test_chunks_stream_all_frames_with_fixed_shape(kitti):
    seq = open_sequence(kitti, start=3, max_frames=7, scale=0.25)
    for prefetch in (True, False):
        chunks = list(seq.chunks(3, prefetch=prefetch))
        assert [c.left.shape for c in chunks] == [(3, seq.height, seq.width)] * 3
        np.testing.assert_array_equal(np.concatenate([c.valid for c in chunks]), [True] * 7 + [False] * 2)
        np.testing.assert_array_equal(np.concatenate([c.index for c in chunks]), [0, 1, 2, 3, 4, 5, 6, 6, 6])
        lefts = np.concatenate([c.left for c in chunks])
        rights = np.concatenate([c.right for c in chunks])
        for i in range(7):
            li, ri = seq.frame(i)
            np.testing.assert_array_equal(lefts[i], li)
            np.testing.assert_array_equal(rights[i], ri)
        np.testing.assert_array_equal(chunks[-1].times, seq.times[[6, 6, 6]])
    unpadded = list(seq.chunks(3, pad=False))
    assert [len(c.left) for c in unpadded] == [3, 3, 1]


def test_writer_round_trip_and_byte_identical(tmp_path, rng):
    h, w = 20, 28
    rig = StereoRig(Pinhole(31.5, 30.25, 13.4, 9.6), 0.42, h, w)
    n = 5
    lefts = rng.uniform(0, 1, (n, h, w))
    rights = rng.uniform(0, 1, (n, h, w))
    times = 1403715273.262142976 + 0.05 * np.arange(n)
    ang = 0.1 * np.arange(n)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 0] = poses[:, 2, 2] = np.cos(ang)
    poses[:, 0, 2], poses[:, 2, 0] = np.sin(ang), -np.sin(ang)
    poses[:, :3, 3] = np.stack([0.3 * np.arange(n), 0.01 * np.arange(n), 1.1 * np.arange(n)], 1)
    for bits in (8, 16):
        outs = []
        for rep in range(2):
            out = tmp_path / f"seq{bits}_{rep}"
            with SequenceWriter(out, rig, bit_depth=bits, meta={"preset": "rain", "seed": 3}) as wr:
                for k in range(n):  # streaming: one frame at a time
                    assert wr.add(lefts[k], rights[k], times[k], poses[k]) == k
            outs.append(out)
        files = sorted(p.relative_to(outs[0]) for p in outs[0].rglob("*") if p.is_file())
        assert len(files) == 2 * n + 4
        for f in files:
            assert (outs[0] / f).read_bytes() == (outs[1] / f).read_bytes(), f
        seq = open_sequence(outs[0])
        q = 255 if bits == 8 else 65535
        for k in range(n):
            l, r = seq.frame(k)
            np.testing.assert_allclose(l, lefts[k], atol=0.5 / q + 1e-6)
            np.testing.assert_allclose(r, rights[k], atol=0.5 / q + 1e-6)
        np.testing.assert_array_equal(seq.times, times)  # lossless text
        np.testing.assert_allclose(seq.poses, poses, atol=1e-12)
        assert seq.meta == {"preset": "rain", "seed": 3}
        cam = seq.rig.cam
        np.testing.assert_allclose([_f(cam.fx), _f(cam.fy), _f(cam.cx), _f(cam.cy), _f(seq.rig.baseline)],
                                   [31.5, 30.25, 13.4, 9.6, 0.42], rtol=1e-6)
    with pytest.raises(Exception, match="already holds a sequence"):
        SequenceWriter(outs[0], rig)
    with pytest.raises(ValueError, match="after the previous"):
        wr = SequenceWriter(tmp_path / "bad", rig)
        wr.add(lefts[0], rights[0], 1.0)
        wr.add(lefts[1], rights[1], 1.0)


def test_colour_pair_gt_moves_to_cam2(tmp_path):
    root = write_kitti_dir(tmp_path / "c", n=3)
    for a, b in (("image_0", "image_2"), ("image_1", "image_3")):
        (root / a).rename(root / b)
    fx = 40.0
    t2 = np.array([0.06, -0.002, 0.003])  # camera 2's offset from camera 0 (m)
    K = np.array([[fx, 0, 15.5], [0, fx, 11.5], [0, 0, 1]])
    P2 = np.concatenate([K, (K @ t2)[:, None]], 1)
    P3 = np.concatenate([K, (K @ (t2 + [-0.5, 0, 0]))[:, None]], 1)
    P0 = np.concatenate([K, np.zeros((3, 1))], 1)
    txt = "".join(f"P{i}: " + " ".join(f"{v:.12e}" for v in P.ravel()) + "\n" for i, P in ((0, P0), (2, P2), (3, P3)))
    (root / "calib.txt").write_text(txt)
    yaw = 0.3
    T = np.eye(4)
    T[:3, :3] = [[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]]
    T[:3, 3] = [1.0, 0.0, 2.0]
    rows = [np.eye(4), np.eye(4), T]
    (root / "poses.txt").write_text("".join(" ".join(f"{v:.12e}" for v in M[:3].ravel()) + "\n" for M in rows))
    seq = open_sequence(root)
    np.testing.assert_allclose(_f(seq.rig.baseline), 0.5, rtol=1e-9)
    # x_cam2 = x_cam0 + t2, so T_world_cam2 = T_world_cam0 · [I | -t2]
    C = np.eye(4)
    C[:3, 3] = -t2
    expected = np.linalg.inv(rows[0] @ C) @ (T @ C)
    np.testing.assert_allclose(seq.poses[2], expected, atol=1e-9)


def test_info_reports_kitti_clip(kitti, capsys):
    assert main(["info", str(kitti)]) == 0
    out = capsys.readouterr().out
    assert "kitti" in out
    lines = dict(line.split(None, 1) for line in out.splitlines() if line.split()[0] in ("frames", "baseline"))
    assert lines["frames"].strip() == "51"
    assert lines["baseline"].strip() == "0.537 m"
    assert main(["info", str(kitti), "--json", "--scale", "0.5"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == 51 and (info["width"], info["height"]) == (613, 185)
    np.testing.assert_allclose(info["baseline_m"], 0.53716, atol=1e-4)
    np.testing.assert_allclose(info["duration_s"], 5.0)
    rows = np.loadtxt(kitti / "poses.txt").reshape(-1, 3, 4)
    np.testing.assert_allclose(info["gt_path_length_m"], np.linalg.norm(np.diff(rows[:, :, 3], axis=0), axis=1).sum(), rtol=1e-6)


def test_working_size_never_enlarges_and_runs_record_it(tmp_path):
    """A method's working size shrinks frames to the config's size, never enlarges them
    (each side at most the frames' own, in multiples of 8), and a run on smaller frames
    records the size it ran at; `enlarge` restores the enlarging."""
    import dataclasses

    from jaxloc.errors import JaxlocError
    from jaxloc.slam import MethodConfig, fit_to_sequence, open_for_method

    cfg = MethodConfig()
    assert (cfg.height, cfg.width) == (192, 640)
    cases = {(376, 1241): (192, 640), (96, 320): (96, 320), (100, 330): (96, 328), (150, 1000): (144, 640), (480, 752): (192, 640), (9, 9): (16, 16)}
    for native, want in cases.items():
        assert cfg.working_size(*native) == want, native
    assert dataclasses.replace(cfg, enlarge=True).working_size(96, 320) == (192, 640)

    root = write_kitti_dir(tmp_path / "small", n=2, h=100, w=330)
    seq = open_for_method(root, cfg)
    assert (seq.height, seq.width) == (96, 328)
    native = open_sequence(root).frame(1)[0]
    np.testing.assert_allclose(seq.frame(1)[0], cv2.resize(native, (328, 96), interpolation=cv2.INTER_AREA), atol=1e-6)
    exact = write_kitti_dir(tmp_path / "exact", n=2, h=96, w=320)  # a rendered drive's size: read as it is
    np.testing.assert_array_equal(open_for_method(exact, cfg).frame(1)[0], open_sequence(exact).frame(1)[0])
    fitted = fit_to_sequence(cfg, seq)
    assert (fitted.height, fitted.width) == (96, 328) and dataclasses.replace(fitted, height=192, width=640) == cfg
    big = open_for_method(root, dataclasses.replace(cfg, enlarge=True))
    assert (big.height, big.width) == (192, 640) and fit_to_sequence(dataclasses.replace(cfg, enlarge=True), big).height == 192
    # opened at the config's own size: allowed as before; at any third size: an error naming both
    assert fit_to_sequence(cfg, open_sequence(root, size=(192, 640), multiple_of=8)) is cfg
    with pytest.raises(JaxlocError, match=r"opened at 48x160, config wants 192x640 \(96x328 for its 100x330 frames\)"):
        fit_to_sequence(cfg, open_sequence(root, size=(48, 160), multiple_of=8))
