"""Trajectory type, TUM / KITTI / EuRoC I/O and timestamp association, checked against evo."""

from __future__ import annotations

import math

import numpy as np
import pytest
from evo.core import sync
from evo.core.trajectory import PoseTrajectory3D
from evo.tools import file_interface
from scipy.spatial.transform import Rotation

from jaxloc.data import (
    Trajectory,
    associate,
    associate_trajectories,
    read_euroc_gt,
    read_kitti_poses,
    read_times,
    read_trajectory,
    read_tum,
    write_kitti_poses,
    write_times,
    write_tum,
)
from jaxloc.errors import JaxlocError


def random_traj(rng: np.random.Generator, n: int = 30, t0: float = 1403715273.262142) -> Trajectory:
    t = t0 + np.cumsum(rng.uniform(0.03, 0.07, n))
    p = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    q = Rotation.random(n, random_state=int(rng.integers(1 << 31))).as_quat()
    return Trajectory(t, p, q, "random")


# --------------------------------------------------------------------------- the type


def test_matrices_round_trip_and_quaternion_convention(rng):
    tr = random_traj(rng)
    T = tr.as_matrices()
    assert T.shape == (len(tr), 4, 4)
    np.testing.assert_allclose(T[:, 3], np.tile([0, 0, 0, 1.0], (len(tr), 1)))
    # Independent: the Hamilton quaternion rotation q v q* applied to e_x equals column 0 of R.
    x, y, z, w = tr.quats_xyzw.T
    col0 = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], axis=1)
    np.testing.assert_allclose(T[:, :3, 0], col0, atol=1e-12)
    back = Trajectory.from_matrices(tr.timestamps, T)
    np.testing.assert_allclose(back.as_matrices(), T, atol=1e-12)
    back34 = Trajectory.from_matrices(tr.timestamps, T[:, :3, :])
    np.testing.assert_allclose(back34.positions, tr.positions)
    np.testing.assert_allclose(np.abs(np.sum(back34.quats_xyzw * tr.quats_xyzw, axis=1)), 1.0, atol=1e-12)


def test_se3_round_trip(rng):
    import jax

    tr = random_traj(rng, 5)
    with jax.enable_x64(True):
        T = tr.as_se3(dtype=np.float64)
        np.testing.assert_allclose(np.asarray(T.as_matrix()), tr.as_matrices(), atol=1e-12)
        back = Trajectory.from_se3(tr.timestamps, T)
    np.testing.assert_allclose(back.positions, tr.positions)
    np.testing.assert_allclose(back.quats_xyzw, tr.quats_xyzw)


def test_path_length_closed_form():
    # A regular 12-gon of circumradius 5, closed: perimeter 12 · 2 · 5 · sin(π/12).
    a = np.linspace(0, 2 * np.pi, 13)
    p = np.stack([5 * np.cos(a), np.zeros(13), 5 * np.sin(a)], axis=1)
    tr = Trajectory(np.arange(13.0), p, np.tile([0, 0, 0, 1.0], (13, 1)))
    assert math.isclose(tr.path_length(), 120 * math.sin(math.pi / 12), rel_tol=1e-12)
    assert tr.select(slice(0, 1)).path_length() == 0.0


def test_constructor_normalises_and_rejects_bad_arrays():
    tr = Trajectory(np.array([0.0, 1.0]), np.zeros((2, 3)), np.array([[0, 0, 0, 2.0], [0, 3.0, 0, 0]]))
    np.testing.assert_allclose(tr.quats_xyzw, [[0, 0, 0, 1], [0, 1, 0, 0]])
    assert not tr.positions.flags.writeable
    with pytest.raises(ValueError, match="strictly increase"):
        Trajectory(np.array([1.0, 1.0]), np.zeros((2, 3)), np.tile([0, 0, 0, 1.0], (2, 1)))
    # Shapes: jaxtyping's TypeCheckError (a TypeError) under pytest, our ValueError otherwise.
    with pytest.raises((ValueError, TypeError)):
        Trajectory(np.array([1.0, 2.0]), np.zeros((2, 2)), np.tile([0, 0, 0, 1.0], (2, 1)))
    with pytest.raises(ValueError, match="zero quaternion"):
        Trajectory(np.array([1.0]), np.zeros((1, 3)), np.zeros((1, 4)))


# --------------------------------------------------------------------------- TUM


def test_tum_round_trip_through_evo(tmp_path, rng):
    tr = random_traj(rng)
    f = tmp_path / "est.tum"
    write_tum(f, tr)
    mine = read_tum(f)
    np.testing.assert_array_equal(mine.timestamps, tr.timestamps)  # full precision written
    np.testing.assert_array_equal(mine.positions, tr.positions)
    np.testing.assert_allclose(mine.quats_xyzw, tr.quats_xyzw, rtol=0, atol=1e-15)
    evo_tr = file_interface.read_tum_trajectory_file(str(f))
    np.testing.assert_array_equal(evo_tr.timestamps, tr.timestamps)
    np.testing.assert_array_equal(evo_tr.positions_xyz, tr.positions)
    np.testing.assert_allclose(evo_tr.orientations_quat_wxyz, tr.quats_wxyz, atol=1e-15)
    # And the other way: what evo writes, we read.
    g = tmp_path / "evo.tum"
    file_interface.write_tum_trajectory_file(str(g), evo_tr)
    back = read_tum(g)
    np.testing.assert_allclose(back.positions, tr.positions, rtol=1e-12)
    np.testing.assert_allclose(back.timestamps, tr.timestamps, rtol=0, atol=1e-6)


def test_tum_tolerates_commas_tabs_comments_blank_lines(tmp_path):
    f = tmp_path / "mixed.txt"
    f.write_text(
        "# timestamp tx ty tz qx qy qz qw\n\n"
        "1.0, 1, 2, 3, 0, 0, 0, 1\n"
        "  # a comment in between\n"
        "2.5\t4\t5\t6\t0\t0\t1\t0\n"
        "3.0 7 8 9 0 0 0 -1   \n"
    )
    tr = read_tum(f)
    np.testing.assert_array_equal(tr.timestamps, [1.0, 2.5, 3.0])
    np.testing.assert_array_equal(tr.positions, [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    np.testing.assert_array_equal(tr.quats_xyzw[1], [0, 0, 1, 0])
    assert tr.name == str(f)


def test_euroc_micro_gt_matches_evo(shared_data):
    f = shared_data / "euroc_micro" / "groundtruth_tum.txt"
    mine = read_trajectory(f)
    ref = file_interface.read_tum_trajectory_file(str(f))
    np.testing.assert_array_equal(mine.timestamps, ref.timestamps)
    np.testing.assert_array_equal(mine.positions, ref.positions_xyz)
    ref_q = ref.orientations_quat_wxyz / np.linalg.norm(ref.orientations_quat_wxyz, axis=1, keepdims=True)
    np.testing.assert_allclose(mine.quats_wxyz, ref_q, atol=1e-12)


BAD_FILES = {
    "columns": ("# header\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n", "line 3: expected 8 columns"),
    "non_numeric": ("1 0 0 0 0 0 0 1\n2 0 x 0 0 0 0 1\n", "line 2: expected a number, got 'x'"),
    "duplicate": ("1 0 0 0 0 0 0 1\n#\n1 0 0 0 0 0 0 1\n", "line 3: duplicate timestamp"),
    "backwards": ("2 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n", "line 2: non-monotonic timestamp"),
    "empty": ("# only a header\n\n", "empty"),
    "nan": ("1 0 0 nan 0 0 0 1\n", "line 1: non-finite"),
    "zero_quat": ("1 0 0 0 0 0 0 0\n", "line 1: zero quaternion"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_tum_bad_files_name_file_and_line(tmp_path, case):
    text, msg = BAD_FILES[case]
    f = tmp_path / f"{case}.tum"
    f.write_text(text)
    with pytest.raises(JaxlocError) as e:
        read_tum(f)
    assert e.value.path == str(f)
    assert msg in e.value.problem


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(JaxlocError, match="not found"):
        read_tum(tmp_path / "nope.tum")
    with pytest.raises(JaxlocError, match="directory"):
        read_tum(tmp_path)
    with pytest.raises(JaxlocError, match="no trajectory in this directory"):
        read_trajectory(tmp_path)


# --------------------------------------------------------------------------- KITTI


def test_kitti_clip_matches_evo(shared_data, tmp_path):
    seq = shared_data / "kitti_clip"
    mine = read_kitti_poses(seq / "poses.txt")  # times.txt found next to it
    ref = file_interface.read_kitti_poses_file(str(seq / "poses.txt"))
    times = np.loadtxt(seq / "times.txt")
    np.testing.assert_array_equal(mine.timestamps, times)
    np.testing.assert_array_equal(mine.positions, ref.positions_xyz)
    # Our rotations are the nearest rotations to the 7-digit matrices in the file.
    np.testing.assert_allclose(mine.as_matrices(), np.array(ref.poses_se3), atol=1e-6)
    assert read_trajectory(seq).path_length() == pytest.approx(ref.path_length, rel=1e-12)
    # Write and read back, through evo too.
    write_kitti_poses(tmp_path / "poses.txt", mine, tmp_path / "times.txt")
    again = read_kitti_poses(tmp_path / "poses.txt")
    np.testing.assert_allclose(again.as_matrices(), mine.as_matrices(), atol=1e-15)
    np.testing.assert_array_equal(again.timestamps, times)
    evo_again = file_interface.read_kitti_poses_file(str(tmp_path / "poses.txt"))
    np.testing.assert_allclose(np.array(evo_again.poses_se3), mine.as_matrices(), atol=1e-15)


def test_kitti_errors(tmp_path):
    row = " ".join(map(str, np.eye(4)[:3].reshape(-1)))
    (tmp_path / "poses.txt").write_text(f"{row}\n{row}\n")
    with pytest.raises(JaxlocError, match="no times.txt next to it"):
        read_kitti_poses(tmp_path / "poses.txt")
    write_times(tmp_path / "times.txt", np.array([0.0, 0.1, 0.2]))
    with pytest.raises(JaxlocError, match="3 timestamps but .* has 2 poses"):
        read_kitti_poses(tmp_path / "poses.txt")
    (tmp_path / "times.txt").write_text("0.0\n0.1\n0.1\n")
    with pytest.raises(JaxlocError, match="line 3: duplicate timestamp") as e:
        read_times(tmp_path / "times.txt")
    assert e.value.path == str(tmp_path / "times.txt")
    (tmp_path / "bad.txt").write_text(row.replace("1.0", "2.0", 1) + "\n")
    with pytest.raises(JaxlocError, match="line 1: the 3x3 block is not a rotation"):
        read_kitti_poses(tmp_path / "bad.txt", times=np.array([0.0]))
    (tmp_path / "short.txt").write_text(row + " 7\n")
    with pytest.raises(JaxlocError, match="line 1: expected 12 columns"):
        read_kitti_poses(tmp_path / "short.txt", times=np.array([0.0]))
    with pytest.raises(JaxlocError, match="TUM .8 columns. or KITTI .12 columns.* has 13 columns"):
        read_trajectory(tmp_path / "short.txt")


# --------------------------------------------------------------------------- EuRoC


def test_euroc_csv_matches_evo_and_wxyz_order(tmp_path):
    ns = [1403636579758555392, 1403636579763555584, 1403636579768555520]
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)  # 90° about z
    rows = [
        "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
        "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], "
        "b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]"
    ]
    for k, t in enumerate(ns):
        rows.append(f"{t},{k}.5,2.0,-1.0,{c},0.0,0.0,{s}," + ",".join(["0.1"] * 9))
    f = tmp_path / "data.csv"
    f.write_text("\n".join(rows) + "\n")
    mine = read_euroc_gt(f)
    ref = file_interface.read_euroc_csv_trajectory(str(f))
    np.testing.assert_allclose(mine.timestamps, ref.timestamps, rtol=0, atol=1e-7)
    assert mine.timestamps[1] - mine.timestamps[0] == pytest.approx(0.005000192, abs=5e-7)  # float64 s at 1.4e9: 2.4e-7 s steps
    np.testing.assert_array_equal(mine.positions, ref.positions_xyz)
    np.testing.assert_allclose(mine.quats_wxyz, ref.orientations_quat_wxyz, atol=1e-15)
    # 90° about z maps the body x axis onto world y.
    np.testing.assert_allclose(mine.rotation_matrices()[0] @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    # The directory forms find it too.
    gt = tmp_path / "mav0" / "state_groundtruth_estimate0"
    gt.mkdir(parents=True)
    (gt / "data.csv").write_text(f.read_text())
    np.testing.assert_array_equal(read_trajectory(tmp_path).positions, mine.positions)
    np.testing.assert_array_equal(read_trajectory(tmp_path / "mav0").positions, mine.positions)
    (tmp_path / "short.csv").write_text("#t,x,y,z\n1,2,3,4\n")
    with pytest.raises(JaxlocError, match="line 2: expected at least 8 columns"):
        read_trajectory(tmp_path / "short.csv")


# --------------------------------------------------------------------------- association


def _evo(tr: Trajectory) -> PoseTrajectory3D:
    return PoseTrajectory3D(tr.positions.copy(), tr.quats_wxyz.copy(), tr.timestamps.copy())


@pytest.mark.parametrize("longer", ["a", "b", "same"])
def test_association_equals_evo(rng, longer):
    n_a, n_b = {"a": (60, 45), "b": (45, 60), "same": (50, 50)}[longer]
    a = random_traj(rng, n_a)
    # b: a's clock resampled with jitter and gaps, partly outside a's span.
    t_b = np.sort(rng.choice(a.timestamps, n_b, replace=n_b > n_a) + rng.uniform(-0.012, 0.012, n_b))
    t_b = np.unique(t_b)
    b = Trajectory(t_b, rng.normal(size=(t_b.size, 3)), np.tile([0, 0, 0, 1.0], (t_b.size, 1)))
    for max_diff, offset in [(0.01, 0.0), (0.005, 0.0), (0.01, 0.003)]:
        ia, ib = associate(a.timestamps, b.timestamps, max_diff, offset)
        ea, eb = sync.associate_trajectories(_evo(a), _evo(b), max_diff=max_diff, offset_2=offset)
        # max_diff < half the smallest frame gap (0.03 s): evo is one-to-one too, so equal.
        np.testing.assert_array_equal(a.timestamps[ia], ea.timestamps)
        np.testing.assert_array_equal(b.timestamps[ib], eb.timestamps)
        assert np.all(np.abs(a.timestamps[ia] - b.timestamps[ib] - offset) <= max_diff + 1e-12)
        assert np.all(np.diff(ia) > 0) and np.all(np.diff(ib) > 0)
    # Something was matched and compared against evo for the default setting.
    ia, ib = associate(a.timestamps, b.timestamps)
    assert ia.size > 10


def test_association_is_one_to_one_where_evo_is_not():
    a = np.array([0.0, 0.1, 0.2, 0.3])
    b = np.array([0.11, 0.3])  # with max_diff 0.1, b[0] is nearest for a[1] only
    ia, ib = associate(a, b, max_diff=0.1)
    np.testing.assert_array_equal(ia, [1, 3])
    np.testing.assert_array_equal(ib, [0, 1])
    # Longer side used at most once; the closer candidate wins (0.0 and 0.1 both pick 0.04).
    ia, ib = associate(np.array([0.0, 0.1]), np.array([0.06, 0.5, 0.6]), max_diff=0.1)
    np.testing.assert_array_equal(ia, [1])
    np.testing.assert_array_equal(ib, [0])
    # Ties go to the earlier stamp, as evo's.
    ia, ib = associate(np.array([0.0, 1.0, 2.0]), np.array([0.5]), max_diff=0.5)
    np.testing.assert_array_equal(ia, [0])


def test_associate_trajectories_no_match_names_estimate(rng):
    a = random_traj(rng, 10)
    b = Trajectory(a.timestamps + 100.0, a.positions, a.quats_xyzw, "est.tum")
    with pytest.raises(JaxlocError) as e:
        associate_trajectories(a, b)
    assert e.value.path == "est.tum" and "no timestamps match" in e.value.problem
    a2, b2 = associate_trajectories(a, b, offset_b=-100.0)
    np.testing.assert_array_equal(a2.positions, b2.positions)
