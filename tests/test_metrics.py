"""Umeyama alignment, ATE (3-D / ground-plane 2-D) and RPE, against evo and closed forms."""

from __future__ import annotations

import copy
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from evo.core import metrics as evo_metrics
from evo.core import sync
from evo.core.geometry import umeyama_alignment
from evo.core.trajectory import Plane, PoseTrajectory3D
from evo.tools import file_interface
from scipy.spatial.transform import Rotation

from jaxloc.cli.main import main
from jaxloc.data import Trajectory, read_tum, write_kitti_poses, write_tum
from jaxloc.errors import JaxlocError
from jaxloc.metrics import (
    DegenerateAlignmentError,
    align_trajectory,
    ate,
    error_stats,
    pose_pairs,
    rpe,
    umeyama,
    umeyama_sim3,
)

SEED = 20240607
RTOL = 1e-6


def curvy_drive(n: int = 240, dt: float = 0.1, t0: float = 1317384506.0) -> Trajectory:
    """A car-like 3-D drive in camera axes (x right, y down, z forward): S-bends and hills."""
    s = np.linspace(0.0, 160.0, n)  # arc parameter ~ metres
    x = 18.0 * np.sin(s / 25.0) + 0.002 * s**2
    z = s + 6.0 * np.sin(s / 40.0)
    y = -3.0 * np.sin(s / 35.0) - 0.5 * np.cos(s / 9.0)  # hills (y is down)
    p = np.stack([x, y, z], axis=1)
    v = np.gradient(p, axis=0)
    yaw = np.arctan2(v[:, 0], v[:, 2])  # about the down axis y
    pitch = -np.arctan2(-v[:, 1], np.hypot(v[:, 0], v[:, 2]))  # about x
    roll = 0.02 * np.sin(s / 7.0)
    R = Rotation.from_euler("YXZ", np.stack([yaw, pitch, roll], axis=1))
    return Trajectory(t0 + dt * np.arange(n), p, R.as_quat(), "gt.tum")


def _sim(traj: Trajectory, rotvec, t, s: float) -> Trajectory:
    return traj.transformed(Rotation.from_rotvec(rotvec).as_matrix(), np.asarray(t, float), s)


@pytest.fixture(scope="module")
def cases() -> dict[str, tuple[Trajectory, Trajectory]]:
    """(gt, est) pairs: curvy, scale ×0.7, 30° yaw + tilt offset, noisy with other timestamps."""
    print(f"seed={SEED}")
    rng = np.random.default_rng(SEED)
    gt = curvy_drive()
    n = len(gt)

    def noisy(tr: Trajectory, sigma_p: float, sigma_r: float) -> Trajectory:
        q = (Rotation.from_rotvec(rng.normal(0, sigma_r, (n, 3))) * Rotation.from_quat(tr.quats_xyzw)).as_quat()
        return Trajectory(tr.timestamps, tr.positions + rng.normal(0, sigma_p, (n, 3)), q, "est.tum")

    out = {"curvy": (gt, noisy(gt, 0.3, 0.01))}
    out["scale"] = (gt, noisy(_sim(gt, [0, 0, 0], [0, 0, 0], 0.7), 0.2, 0.01))
    tilt = (Rotation.from_euler("y", 30, degrees=True) * Rotation.from_euler("x", 8, degrees=True)).as_rotvec()
    out["rotated"] = (gt, noisy(_sim(gt, tilt, [4.0, -1.0, 2.5], 1.0), 0.2, 0.01))
    # Drift (grows along the path) + noise, sampled at its own jittered clock with gaps.
    drift = np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0)
    est = noisy(gt, 0.1, 0.02).with_positions(gt.positions + drift)
    keep = np.sort(rng.choice(n, n - 40, replace=False))
    t = est.timestamps[keep] + 0.05 + rng.uniform(-0.004, 0.004, keep.size)  # 0.05 s clock offset
    out["async"] = (gt, Trajectory(t, est.positions[keep], est.quats_xyzw[keep], "est.tum"))
    return out


def _evo_pair(tmp_path, gt: Trajectory, est: Trajectory, offset: float = 0.0):
    """Write both as TUM, read them with evo, associate with evo."""
    write_tum(tmp_path / "gt.tum", gt)
    write_tum(tmp_path / "est.tum", est)
    g = file_interface.read_tum_trajectory_file(str(tmp_path / "gt.tum"))
    e = file_interface.read_tum_trajectory_file(str(tmp_path / "est.tum"))
    return sync.associate_trajectories(g, e, max_diff=0.01, offset_2=offset)


def _close(a, b, rtol=RTOL):
    np.testing.assert_allclose(a, b, rtol=rtol, atol=0)


OFFSET = {"async": -0.05}


# --------------------------------------------------------------------------- ATE = evo APE


@pytest.mark.parametrize("case", ["curvy", "scale", "rotated", "async"])
@pytest.mark.parametrize("align", ["sim3", "se3", "none"])
def test_ate_equals_evo_ape(tmp_path, cases, case, align):
    gt, est = cases[case]
    off = OFFSET.get(case, 0.0)
    g, e = _evo_pair(tmp_path, gt, est, off)
    if align != "none":
        e.align(g, correct_scale=align == "sim3")
    res = ate(read_tum(tmp_path / "gt.tum"), read_tum(tmp_path / "est.tum"), align, offset=off)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((g, e))
    stats = ape.get_all_statistics()
    assert res.n == len(ape.error)
    _close(res.errors, ape.error)
    for k in ("rmse", "mean", "median", "std", "min", "max", "sse"):
        _close(getattr(res, k), stats[k])
    _close(res.timestamps, g.timestamps)
    _close(res.est_aligned.positions, e.positions_xyz)
    if case == "async":
        assert res.n == len(est) < len(gt)  # every estimate pose found its GT pose...
        with pytest.raises(JaxlocError, match="no timestamps match"):
            ate(gt, est, align)  # ...which takes the clock offset
    print(case, align, res.rmse)


@pytest.mark.parametrize("case", ["curvy", "scale", "rotated", "async"])
def test_ate_2d_equals_evo_projected_to_xz(tmp_path, cases, case):
    gt, est = cases[case]
    off = OFFSET.get(case, 0.0)
    g, e = _evo_pair(tmp_path, gt, est, off)
    e.align(g, correct_scale=True)  # 7 DoF in 3-D first, then drop y (the camera's down axis)
    g.project(Plane.XZ)
    e.project(Plane.XZ)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((g, e))
    res = ate(gt, est, "sim3", two_d=True, offset=off)
    _close(res.errors, ape.error)
    _close(res.rmse, ape.get_statistic(evo_metrics.StatisticsType.rmse))
    res3 = ate(gt, est, "sim3", offset=off)
    assert res.rmse < res3.rmse and np.all(res.errors <= res3.errors + 1e-12)


def test_sim3_alignment_recovers_known_transform(cases):
    gt, _ = cases["curvy"]
    rv = Rotation.from_euler("zyx", [20, -35, 10], degrees=True).as_rotvec()
    est = _sim(gt, rv, [3.0, -2.0, 7.0], 0.7)
    res = ate(gt, est, "sim3", associate=False)
    assert res.rmse < 1e-9
    # The alignment is the inverse of the applied similarity: s = 1/0.7, R = Rᵀ.
    assert res.alignment.scale == pytest.approx(1 / 0.7, rel=1e-12)
    np.testing.assert_allclose(res.alignment.rotation, Rotation.from_rotvec(rv).as_matrix().T, atol=1e-12)
    np.testing.assert_allclose(res.alignment.apply(est.positions), gt.positions, atol=1e-9)
    # SE3 cannot undo the scale: the residual is the scale error about the centroid (closed form).
    c = gt.positions - gt.positions.mean(axis=0)
    r_se3 = ate(gt, est, "se3", associate=False).rmse
    assert r_se3 == pytest.approx(0.3 * math.sqrt(np.mean(np.sum(c * c, axis=1))), rel=1e-9)


def test_ate_none_closed_form_and_2d_drops_down_axis(rng):
    gt = curvy_drive(50)
    d = rng.normal(size=(50, 3))
    est = gt.with_positions(gt.positions + d)
    res = ate(gt, est, "none", associate=False)
    _close(res.errors, np.linalg.norm(d, axis=1), rtol=1e-12)
    res2 = ate(gt, est, "none", two_d=True, associate=False)
    _close(res2.errors, np.hypot(d[:, 0], d[:, 2]), rtol=1e-12)
    assert res2.rmse == pytest.approx(math.sqrt(np.mean(d[:, 0] ** 2 + d[:, 2] ** 2)), rel=1e-12)
    # A pure up/down error is invisible on the ground.
    est_y = gt.with_positions(gt.positions + np.array([0.0, 1.0, 0.0]) * d[:, 1:2])
    assert ate(gt, est_y, "none", two_d=True, associate=False).rmse == 0.0


def test_error_stats_closed_form():
    s = error_stats(np.array([3.0, 4.0, 0.0, 1.0]))
    assert s["rmse"] == pytest.approx(math.sqrt(26 / 4))
    assert (s["mean"], s["median"], s["min"], s["max"], s["sse"]) == (2.0, 2.0, 0.0, 4.0, 26.0)
    assert s["std"] == pytest.approx(math.sqrt(((1 + 4 + 4 + 1) / 4)))


# --------------------------------------------------------------------------- RPE = evo RPE


RPE_SETTINGS = [
    dict(delta=1, delta_unit="f", relation="trans"),
    dict(delta=5, delta_unit="f", relation="trans", all_pairs=True),
    dict(delta=10, delta_unit="m", relation="trans"),
    dict(delta=10, delta_unit="m", relation="trans", all_pairs=True),
    dict(delta=3, delta_unit="f", relation="angle_deg"),
    dict(delta=1, delta_unit="f", relation="trans", align="sim3"),
]
_EVO_REL = {
    "trans": evo_metrics.PoseRelation.translation_part,
    "angle_deg": evo_metrics.PoseRelation.rotation_angle_deg,
}


@pytest.mark.parametrize("case", ["curvy", "scale", "async"])
@pytest.mark.parametrize("k", range(len(RPE_SETTINGS)))
def test_rpe_equals_evo(tmp_path, cases, case, k):
    kw = dict(RPE_SETTINGS[k])
    gt, est = cases[case]
    off = OFFSET.get(case, 0.0)
    g, e = _evo_pair(tmp_path, gt, est, off)
    align = kw.pop("align", "none")
    if align != "none":
        e.align(g, correct_scale=True)
    unit = {"f": evo_metrics.Unit.frames, "m": evo_metrics.Unit.meters}[kw["delta_unit"]]
    m = evo_metrics.RPE(_EVO_REL[kw["relation"]], kw["delta"], unit, all_pairs=kw.get("all_pairs", False))
    m.process_data((g, e))
    res = rpe(gt, est, **kw, align=align, offset=off)
    np.testing.assert_array_equal(res.pairs[:, 1], m.delta_ids)
    _close(res.errors, m.error)
    stats = m.get_all_statistics()
    for key in ("rmse", "mean", "median", "max"):
        _close(getattr(res, key), stats[key])


def test_rpe_closed_form_constant_velocity_scale():
    # Straight line at 1 m/frame, estimate at 0.7 m/frame: each 1-frame pair is 0.3 m short.
    n = 20
    q = np.tile([0, 0, 0, 1.0], (n, 1))
    gt = Trajectory(np.arange(n, dtype=float), np.stack([np.zeros(n), np.zeros(n), np.arange(n, dtype=float)], 1), q)
    est = gt.with_positions(0.7 * gt.positions)
    res = rpe(gt, est)
    _close(res.errors, np.full(n - 1, 0.3), rtol=1e-12)
    _close(rpe(gt, est, 4).errors, np.full(len(range(0, n, 4)) - 1, 1.2), rtol=1e-12)
    np.testing.assert_array_equal(pose_pairs(gt.positions, 2.5, "m")[:3], [[0, 3], [3, 6], [6, 9]])


# --------------------------------------------------------------------------- Umeyama


def test_umeyama_equals_evo_and_handles_reflection(rng):
    x = rng.normal(size=(40, 3))
    R0 = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
    y = 2.5 * x @ R0.T + [1.0, 2.0, 3.0] + 0.01 * rng.normal(size=(40, 3))
    for with_scale in (True, False):
        s, R, t = umeyama(x, y, with_scale)
        R_e, t_e, c_e = umeyama_alignment(x.T, y.T, with_scale)
        np.testing.assert_allclose(R, R_e, atol=1e-12)
        np.testing.assert_allclose(t, t_e, atol=1e-12)
        assert s == pytest.approx(c_e, rel=1e-12)
    # A mirrored target: the best orthogonal map is a reflection; ours must stay a rotation.
    y_m = x * [1.0, 1.0, -1.0]
    s, R, _ = umeyama(x, y_m)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R, umeyama_alignment(x.T, y_m.T, True)[0], atol=1e-12)
    # 2-D works too.
    a = np.deg2rad(40.0)
    R2 = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    s2, Rf, tf = umeyama(x[:, :2], 0.5 * x[:, :2] @ R2.T + [3.0, -1.0])
    np.testing.assert_allclose([s2, *Rf.ravel(), *tf], [0.5, *R2.ravel(), 3.0, -1.0], atol=1e-12)


def test_degenerate_alignment_errors():
    line = np.outer(np.arange(10.0), [1.0, 2.0, 3.0])
    with pytest.raises(DegenerateAlignmentError):
        umeyama(line, line + 1.0)
    gt = Trajectory(np.arange(10.0), line, np.tile([0, 0, 0, 1.0], (10, 1)), "gt")
    est = Trajectory(np.arange(10.0), line * 2, np.tile([0, 0, 0, 1.0], (10, 1)), "est.tum")
    with pytest.raises(JaxlocError, match="collinear") as e:
        ate(gt, est)
    assert e.value.path == "est.tum"
    with pytest.raises(JaxlocError, match="only 2 pose pair.*at least 3"):
        align_trajectory(gt.select(slice(0, 2)), est.select(slice(0, 2)), "se3")
    assert ate(gt.select(slice(0, 2)), est.select(slice(0, 2)), "none").n == 2


def test_umeyama_sim3_jax_matches_numpy_weights_and_gradient(rng):
    x = rng.normal(size=(30, 3))
    R0 = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
    y = 0.8 * x @ R0.T + [0.5, -1.0, 2.0] + 0.05 * rng.normal(size=(30, 3))
    y_bad = y.copy()
    y_bad[20:] += 50.0  # outliers the weights switch off
    w = (np.arange(30) < 20).astype(np.float64)
    A = align_trajectory(
        Trajectory(np.arange(30.0), y, np.tile([0, 0, 0, 1.0], (30, 1))),
        Trajectory(np.arange(30.0), x, np.tile([0, 0, 0, 1.0], (30, 1))),
    )

    @jax.jit
    def everything(x, y, y_bad, w):
        T_w = umeyama_sim3(x, y_bad, w)
        T_1 = umeyama_sim3(x, y)
        dscale_dy = jax.grad(lambda yy: umeyama_sim3(x, yy).scale)(y)
        return T_w.as_matrix(), T_1.as_matrix(), T_1.apply(x), dscale_dy, A.as_sim3().as_matrix()

    with jax.enable_x64(True):
        M_w, M_1, y_fit, grad, M_A = map(np.asarray, everything(x, y, y_bad, jnp.asarray(w)))
    s, R, t = umeyama(x[:20], y[:20])
    np.testing.assert_allclose(M_w[:3], np.c_[s * R, t], atol=1e-10)
    np.testing.assert_allclose(M_1, A.as_matrix(), atol=1e-10)
    np.testing.assert_allclose(M_A, A.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(y_fit, A.apply(x), atol=1e-10)
    # d scale / d y against central finite differences of the NumPy solver.
    h = 1e-6
    fd = np.zeros_like(y)
    for k in np.ndindex(*y.shape):
        yp, ym = y.copy(), y.copy()
        yp[k] += h
        ym[k] -= h
        fd[k] = (umeyama(x, yp)[0] - umeyama(x, ym)[0]) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-8)


# --------------------------------------------------------------------------- CLI


@pytest.fixture
def seq_and_est(tmp_path, cases):
    gt, est = cases["rotated"]
    seq = tmp_path / "seq"
    write_kitti_poses(seq / "poses.txt", gt, seq / "times.txt")
    write_tum(tmp_path / "est.tum", est)
    return seq, tmp_path / "est.tum", gt, est


def _last_line(out: str) -> str:
    return out.strip().splitlines()[-1]


def test_cli_ate_prints_the_number(seq_and_est, capsys):
    seq, est_f, gt, est = seq_and_est
    assert main(["ate", str(seq), str(est_f)]) == 0
    out, err = capsys.readouterr()
    assert float(_last_line(out)) == pytest.approx(ate(gt, est).rmse, abs=1e-6)
    assert "sim3" in err and "rmse" in err
    assert main(["ate", str(seq), str(est_f), "--2d", "--align", "se3", "--max-diff", "0.02"]) == 0
    out, _ = capsys.readouterr()
    assert float(_last_line(out)) == pytest.approx(ate(gt, est, "se3", True, max_diff=0.02).rmse, abs=1e-6)
    # GT as a TUM file, JSON and aligned trajectory outputs.
    write_tum(seq / "gt.tum", gt)
    js, al = seq / "m.json", seq / "aligned.tum"
    assert main(["ate", str(seq / "gt.tum"), str(est_f), "--json", str(js), "--save-aligned", str(al)]) == 0
    import json

    d = json.loads(js.read_text())
    assert d["ate"]["rmse"] == pytest.approx(ate(gt, est).rmse, rel=1e-12) and d["ate"]["n"] == len(gt)
    assert d["rpe"]["rmse"] == pytest.approx(rpe(gt, est).rmse, rel=1e-12)
    np.testing.assert_allclose(read_tum(al).positions, ate(gt, est).est_aligned.positions, rtol=1e-12)


def _expect_error(capsys, argv, path, text):
    assert main(argv) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"jaxloc: error: {path}") and text in lines[0], lines[0]


def test_cli_ate_errors(seq_and_est, capsys, tmp_path):
    seq, est_f, gt, est = seq_and_est
    _expect_error(capsys, ["ate", str(seq), str(tmp_path / "missing.tum")], tmp_path / "missing.tum", "not found")
    far = tmp_path / "far.tum"
    write_tum(far, Trajectory(est.timestamps + 1e4, est.positions, est.quats_xyzw))
    _expect_error(capsys, ["ate", str(seq), str(far)], far, "no timestamps match")
    two = tmp_path / "two.tum"
    write_tum(two, est.select(slice(0, 2)))
    _expect_error(capsys, ["ate", str(seq), str(two)], two, "at least 3")
    bad = tmp_path / "bad.tum"
    bad.write_text("# t x y z qx qy qz qw\n0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 1\n")
    _expect_error(capsys, ["ate", str(seq), str(bad)], bad, "line 3: expected 8 columns")
    (tmp_path / "empty").mkdir()
    _expect_error(capsys, ["ate", str(tmp_path / "empty"), str(est_f)], tmp_path / "empty", "no trajectory")
    with pytest.raises(SystemExit) as e:  # argparse's own usage errors, one line too
        main(["ate", str(seq), str(est_f), "--max-diff", "-1"])
    assert e.value.code == 2
    assert capsys.readouterr().err.strip() == (
        "jaxloc: error: argument --max-diff: expected a finite number of seconds >= 0, got '-1'"
    )
