"""What real cameras and real users do: a bad ``--out``, a stalled camera, frames that
all fail, an interrupted or killed run, timestamps, and GT in every layout.

Runs use the oracle source on a small synthetic drive (the resolution, chunk and frontend
of ``test_slam_cli``, so the compiled step is shared); the stalled-camera accuracy test
runs the learned source on the real KITTI clip.
"""

from __future__ import annotations

import csv
import json
import math
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from data_fixtures import write_kitti_dir
from jaxloc import geometry as g
from jaxloc.cli.main import EXIT_MOSTLY_FAILED, main
from jaxloc.data import SequenceWriter, read_tum
from jaxloc.outputs import FRAME_COLUMNS
from jaxloc.slam import write_depth
from slam_scene import drive, scene_invdepth, textures, write_oracle_config

H, W, N, FPS = 64, 192, 40, 16.0
ROOT = pathlib.Path(__file__).resolve().parents[1]


def _config(tmp: pathlib.Path, name: str = "MDS", **extra) -> pathlib.Path:
    return write_oracle_config(tmp, name, H, W, **extra)


def write_drive(out: pathlib.Path, n: int = N, freeze: range | None = None, white: bool = False) -> pathlib.Path:
    """The analytic drive as a sequence folder (images, depth_0/, poses): with `freeze`
    those frames repeat the frame before them (a stalled camera; poses and depth stay
    true), with `white` every image is blank."""
    rig = g.StereoRig(g.Pinhole(160.0, 160.0, W / 2 - 0.5, H / 2 - 0.5), 0.24, H, W)
    poses = drive(n, FPS, braking=True)
    left, right = textures(n, H, W)
    if white:
        left[:], right[:] = 1.0, 1.0
    for k in freeze or ():
        left[k], right[k] = left[freeze.start - 1], right[freeze.start - 1]
    with SequenceWriter(out, rig) as wr:
        for k, T in enumerate(poses):
            wr.add(left[k], right[k], k / FPS, np.asarray(T.as_matrix(), np.float64))
    (out / "depth_0").mkdir()
    for k, T in enumerate(poses):
        inv = scene_invdepth(T, rig.cam, H, W)
        write_depth(out / "depth_0" / f"{k:06d}.png", np.where(inv > 0, 1.0 / np.maximum(inv, 1e-9), 0.0))
    return out


@pytest.fixture(scope="module")
def seq(tmp_path_factory) -> pathlib.Path:
    return write_drive(tmp_path_factory.mktemp("drive") / "drive")


def _err_lines(capsys) -> tuple[str, list[str]]:
    c = capsys.readouterr()
    return c.out, [ln for ln in c.err.replace("\r", "\n").splitlines() if ln.strip()]


def _one_error(lines: list[str], path, *phrases) -> str:
    """The error is the last line, the only error line, names `path`; no traceback."""
    assert lines, "nothing on stderr"
    assert lines[-1].startswith(f"jaxloc: error: {path}: "), lines
    assert sum(ln.startswith("jaxloc: error:") for ln in lines) == 1, lines
    assert not any("Traceback" in ln for ln in lines), lines
    for p in phrases:
        assert p in lines[-1], lines[-1]
    return lines[-1]


def _frames_csv(out: pathlib.Path) -> list[dict[str, str]]:
    with open(out / "frames.csv", newline="") as f:
        return list(csv.DictReader(f))


def _no_nan(out: pathlib.Path) -> int:
    """No NaN in any number of a run folder's text outputs; returns how many were read."""

    def walk(v):
        if isinstance(v, dict):
            return sum(walk(x) for x in v.values())
        if isinstance(v, list):
            return sum(walk(x) for x in v)
        if isinstance(v, float):
            assert not math.isnan(v)
            return 1
        return 0

    n = 0
    for p in out.rglob("*"):
        if p.is_file() and p.suffix in (".json", ".geojson"):
            n += walk(json.loads(p.read_text()))
        elif p.is_file() and p.suffix in (".tum", ".csv", ".partial"):
            for tok in p.read_text().replace(",", " ").split():
                try:
                    v = float(tok)
                except ValueError:
                    continue
                assert not math.isnan(v), p
                n += 1
    return n


# --------------------------------------------------------------------------- output folders


def _read_only(path: pathlib.Path, monkeypatch) -> None:
    """Make `path` unwritable: chmod for a normal user; root writes through a chmod, so
    there the OS's answer for that folder is made 'no'."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        path.chmod(0o555)
        return
    import jaxloc.io

    real_access = os.access
    real_probe = jaxloc.io._can_create
    monkeypatch.setattr(jaxloc.io.os, "access", lambda p, mode, **kw: False if pathlib.Path(p) == path else real_access(p, mode, **kw))
    monkeypatch.setattr(jaxloc.io, "_can_create", lambda d: False if pathlib.Path(d) == path else real_probe(d))


@pytest.mark.parametrize("command", ["run", "eval"])
@pytest.mark.parametrize("problem", ["file", "read_only", "not_empty", "parent_is_file"])
def test_output_folder_is_checked_before_any_computation(seq, tmp_path, capsys, monkeypatch, command, problem):
    import jaxloc.evaluate
    import jaxloc.slam._run

    def never(*a, **k):
        raise AssertionError("computation started before the output folder was checked")

    monkeypatch.setattr(jaxloc.slam._run, "run_method", never)
    monkeypatch.setattr(jaxloc.evaluate, "plan_eval", never)
    monkeypatch.setattr(jaxloc.evaluate, "ensure_suite", never)
    out = tmp_path / "out"
    phrase = {"file": "exists and is not a directory", "read_only": "not writable", "not_empty": "not empty",
              "parent_is_file": "is a file, not a directory"}[problem]  # fmt: skip
    if problem == "file":
        out.write_text("a previous result\n")
    elif problem == "read_only":
        _read_only(out, monkeypatch)
    elif problem == "not_empty":
        out.mkdir()
        (out / "trajectory.tum").write_text("0 0 0 0 0 0 0 1\n")
    else:
        out.write_text("x\n")
        out = out / "sub"
    argv = ["run", str(seq), "--config", str(_config(tmp_path))] if command == "run" else ["eval", str(seq), "--configs", str(_config(tmp_path))]
    t0 = time.perf_counter()
    assert main([*argv, "--out", str(out), "--no-progress"]) == 2
    assert time.perf_counter() - t0 < 5.0
    _, lines = _err_lines(capsys)
    msg = _one_error(lines, out, phrase)
    if problem == "not_empty":
        assert ("--resume or --overwrite" if command == "eval" else "--overwrite") in msg


def test_overwrite_and_an_interrupted_runs_leftover(seq, tmp_path, capsys):
    cfg = str(_config(tmp_path))
    out = tmp_path / "out"
    out.mkdir()
    (out / "trajectory.tum.partial").write_text("0.0 0 0 0 0 0 0 1\n")  # an interrupted run's rows
    (out / ".tmp-abc123frames.csv").write_text("frame,t\n0,")  # and a half-written file of a killed one
    assert main(["run", str(seq), "--config", cfg, "--out", str(out), "--no-progress", "--max-frames", "12"]) == 0
    assert not (out / "trajectory.tum.partial").exists() and not list(out.glob(".tmp-*"))
    assert len(read_tum(out / "trajectory.tum")) == 12
    assert main(["run", str(seq), "--config", cfg, "--out", str(out), "--no-progress", "--max-frames", "12"]) == 2
    assert main(["run", str(seq), "--config", cfg, "--out", str(out), "--no-progress", "--max-frames", "14", "--overwrite"]) == 0
    assert len(read_tum(out / "trajectory.tum")) == 14


# --------------------------------------------------------------------------- stalled camera


def test_stalled_frames_are_flagged_and_carried_by_the_motion_model(seq, tmp_path, capsys):
    """Frames 10-19 repeat frame 9 while the car drives at ~10 m/s: exactly those are
    flagged, each gets the motion model's pose (no standstill), and a drive without a
    stall gives the same trajectory with stall detection on or off."""
    frozen = write_drive(tmp_path / "frozen", freeze=range(10, 20))
    cfg = str(_config(tmp_path))
    runs = {}
    for name, path, extra in (("plain", seq, []), ("off", seq, ["--set", "frontend.stall_max_diff=0"]), ("frozen", frozen, [])):
        out = tmp_path / f"out_{name}"
        assert main(["run", str(path), "--config", cfg, "--out", str(out), "--no-progress", *extra]) == 0
        runs[name] = (read_tum(out / "trajectory.tum"), _frames_csv(out), json.loads((out / "metrics.json").read_text()))
    capsys.readouterr()
    np.testing.assert_array_equal(runs["plain"][0].positions, runs["off"][0].positions)  # normal input: unchanged
    assert runs["plain"][2]["stalled_frames"] == 0
    rows = runs["frozen"][1]
    stalled = [int(r["frame"]) for r in rows if r["stalled"] == "1"]
    assert stalled == list(range(10, 20))
    assert all(rows[k]["bad_frame"] == "1" for k in stalled) and runs["frozen"][2]["stalled_frames"] == 10
    est = np.asarray(runs["frozen"][0].positions)
    gt = np.asarray([np.asarray(T.translation()) for T in drive(N, FPS, braking=True)])
    steps = np.linalg.norm(np.diff(est[9:21], axis=0), axis=1)
    gt_steps = np.linalg.norm(np.diff(gt[9:21], axis=0), axis=1)
    print("steps", steps.round(3), "gt", gt_steps.round(3))
    assert np.all(steps > 0.8 * gt_steps)  # nothing stands still ...
    assert np.abs(est[20] - est[19]).max() < 2 * gt_steps.max()  # ... and nothing jumps after it
    assert np.linalg.norm(est[:N] - gt, axis=1).max() < 0.3


def test_a_run_that_mostly_fails_warns_and_exits_3(tmp_path, capsys):
    white = write_drive(tmp_path / "white", n=12, white=True)
    out = tmp_path / "out"
    code = main(["run", str(white), "--config", str(_config(tmp_path)), "--out", str(out), "--no-progress"])
    assert code == EXIT_MOSTLY_FAILED == 3
    _, lines = _err_lines(capsys)
    assert lines[-1] == f"jaxloc: warning: {out}: 12 of 12 frames failed (bad input or tracking lost); their poses are the motion model's"
    for f in ("trajectory.tum", "frames.csv", "metrics.json", "config.yaml", "trajectory.png"):
        assert (out / f).is_file(), f
    assert len(read_tum(out / "trajectory.tum")) == 12
    assert _no_nan(out) > 12 * 8


def test_a_decode_error_is_the_last_line_and_leaves_no_empty_partial(seq, tmp_path, capsys):
    for bad_frame, rows_left in ((0, None), (27, 20)):
        broken = tmp_path / f"broken{bad_frame}"
        shutil.copytree(seq, broken)
        png = broken / "image_0" / f"{bad_frame:06d}.png"
        png.write_bytes(png.read_bytes()[:100])  # truncated
        out = tmp_path / f"out{bad_frame}"
        assert main(["run", str(broken), "--config", str(_config(tmp_path)), "--out", str(out)]) == 2  # with the progress bar
        _, lines = _err_lines(capsys)
        _one_error(lines, png, "truncated PNG")
        partial = out / "trajectory.tum.partial"
        if rows_left is None:
            assert not partial.exists()
        else:  # the frames before the bad one (at least the first chunk) are kept, whole
            t = read_tum(partial)
            assert len(t) >= rows_left and np.isfinite(np.asarray(t.positions)).all()


# --------------------------------------------------------------------------- partial trajectory


def test_the_partial_trajectory_grows_per_frame(seq, tmp_path):
    from jaxloc.slam import load_method_config
    from jaxloc.slam import open_for_method, run_method

    cfg = load_method_config(_config(tmp_path))
    out = tmp_path / "out"
    seen = []

    def progress(n):
        p = out / "trajectory.tum.partial"
        seen.append((n, len(p.read_text().splitlines()) if p.exists() else 0))

    run_method(open_for_method(seq, cfg), cfg, out, progress=progress)
    assert [n for n, _ in seen] == list(range(1, N + 1))  # once per frame, not per 20-frame chunk
    assert all(rows == n for n, rows in seen)  # every finished frame is on disk


def _parse_all(out: pathlib.Path) -> dict[str, int]:
    """Parse every file in a run folder (temporary .tmp-* files excepted): each must be
    complete. Returns {name: rows or 1}."""
    from PIL import Image

    seen = {}
    for p in sorted(out.iterdir()):
        if p.name.startswith(".tmp-"):
            continue
        if p.name in ("trajectory.tum", "trajectory.tum.partial"):
            lines = p.read_text().splitlines()
            assert lines and p.read_text().endswith("\n"), p
            t = read_tum(p)
            assert np.isfinite(np.asarray(t.positions)).all()
            if p.name == "trajectory.tum":
                assert len(t) == N
            seen[p.name] = len(t)
        elif p.name == "frames.csv":
            rows = _frames_csv(out)
            assert len(rows) == N and all(None not in r.values() and tuple(r) == FRAME_COLUMNS for r in rows)
            seen[p.name] = len(rows)
        elif p.suffix == ".json":
            assert json.loads(p.read_text())["frames"] == N
            seen[p.name] = 1
        elif p.suffix == ".yaml":
            assert yaml.safe_load(p.read_text())["name"] == "MDS"
            seen[p.name] = 1
        elif p.suffix == ".png":
            with Image.open(p) as im:
                im.load()
            seen[p.name] = 1
        else:
            raise AssertionError(f"unexpected file {p}")
    return seen


def _wait_for(path: pathlib.Path, proc: subprocess.Popen, timeout: float = 600.0) -> bool:
    """Poll (every 5 ms) until `path` exists; False if `proc` ends first."""
    end = time.perf_counter() + timeout
    while not path.exists():
        if proc.poll() is not None or time.perf_counter() > end:
            return False
        time.sleep(0.005)
    return True


@pytest.mark.slow
def test_sigkill_at_any_moment_leaves_only_complete_files(seq, tmp_path):
    """A full run, then 5 runs SIGKILLed at random moments of the phase in which files
    are written (from the first partial row to the end, measured on the full run): every
    file left parses as complete."""
    cfg = str(_config(tmp_path))
    argv = [sys.executable, "-m", "jaxloc", "run", str(seq), "--config", cfg, "--no-progress"]
    # the six processes share their compiled steps through JAX's persistent cache (the
    # session's, tests/conftest.py), so the five killed runs do not each compile for ~30 s
    env = dict(os.environ)
    full = tmp_path / "full"
    proc = subprocess.Popen([*argv, "--out", str(full)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    assert _wait_for(full / "trajectory.tum.partial", proc)
    t_first = time.perf_counter()
    assert proc.wait(timeout=600) == 0
    phase = time.perf_counter() - t_first
    assert set(_parse_all(full)) == {"trajectory.tum", "frames.csv", "metrics.json", "config.yaml", "trajectory.png"}
    delays = np.sort(np.random.default_rng(16).uniform(0.0, phase, 5))
    print(f"writing phase {phase:.2f} s; kills at", delays.round(3), "s after the first row")
    left = []
    for k, d in enumerate(delays):
        out = tmp_path / f"kill{k}"
        proc = subprocess.Popen([*argv, "--out", str(out)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if _wait_for(out / "trajectory.tum.partial", proc):
            time.sleep(d)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        left.append(_parse_all(out))
        print(f"killed {d:.3f} s after the first row (rc {proc.returncode}):", left[-1])
    assert any("trajectory.tum.partial" in s_ for s_ in left)  # some kill fell inside the frame loop


# --------------------------------------------------------------------------- ground truth in every layout


def test_ate_and_gt_read_every_layout_info_opens(shared_data, tmp_path, capsys):
    from data_fixtures import write_robotcar_dir

    calib = shared_data / "robotcar_calib"
    t0 = 1_418_381_000_000_000  # µs; six frames at 16 Hz inside 50 Hz INS with a closed-form motion
    img_us = t0 + 62_500 * np.arange(6)
    ins_us = t0 - 40_000 + 20_000 * np.arange(22)
    dt = (ins_us - t0) * 1e-6
    ins = np.stack([5735000.0 + 8.0 * dt, 620000.0 + 3.0 * dt, -110.0 + 0.05 * dt, 0 * dt, 0 * dt, 0.4 + 0.2 * dt], axis=1)
    write_robotcar_dir(tmp_path / "rc", img_us, ins_us, ins)
    write_kitti_dir(tmp_path / "kitti", n=5)
    cases = [(tmp_path / "kitti", []), (shared_data / "euroc_micro", []), (tmp_path / "rc", ["--models-dir", str(calib / "models")])]
    for path, opts in cases:
        assert main(["info", str(path), "--json", *opts]) == 0
        info = json.loads(capsys.readouterr().out)
        tum = tmp_path / f"{pathlib.Path(path).name}.tum"
        assert main(["gt", str(path), "--out", str(tum), *opts]) == 0
        gt = read_tum(tum)
        assert len(gt) == info["frames"]
        assert gt.path_length() == pytest.approx(info["gt_path_length_m"], rel=1e-6, abs=1e-9)
        assert main(["ate", str(path), str(tum), "--align", "none", *opts]) == 0
        assert float(capsys.readouterr().out.strip().splitlines()[-1]) < 1e-6
    no_gt = write_kitti_dir(tmp_path / "nogt", n=4, poses=False)
    assert main(["gt", str(no_gt), "--out", str(tmp_path / "x.tum")]) == 2
    _one_error(_err_lines(capsys)[1], no_gt, "no ground truth")


def test_timestamps_in_errors_are_plain_numbers(tmp_path, capsys):
    seq_dir = write_kitti_dir(tmp_path / "seq", n=4)
    (seq_dir / "times.txt").write_text("0.0\n1.0\n1.0\n2.0\n")
    assert main(["info", str(seq_dir)]) == 2
    msg = _one_error(_err_lines(capsys)[1], seq_dir / "times.txt", "duplicate")
    assert msg.endswith("line 3: duplicate timestamp 1.0 (line 2 has 1.0); timestamps must strictly increase"), msg
    tum = tmp_path / "t.tum"
    tum.write_text("0.0 0 0 0 0 0 0 1\n1.5 0 0 0 0 0 0 1\n1.25 0 0 1 0 0 0 1\n")
    assert main(["ate", str(tum), str(tum)]) == 2
    msg = _one_error(_err_lines(capsys)[1], tum, "non-monotonic timestamp 1.25 (line 2 has 1.5)")
    # the EuRoC / RobotCar loaders' check
    from jaxloc.data._common import check_times
    from jaxloc.errors import JaxlocError

    with pytest.raises(JaxlocError) as e:
        check_times(np.array([0.0, 1.0, 1.0]), "data.csv")
    assert "line 3 (1.0) does not come after line 2 (1.0)" in e.value.problem, e.value.problem


# --------------------------------------------------------------------------- the bad-input matrix


def _copy(seq: pathlib.Path, tmp: pathlib.Path) -> pathlib.Path:
    d = tmp / "seq"
    shutil.copytree(seq, d)
    return d


def _truncate(p: pathlib.Path) -> pathlib.Path:
    p.write_bytes(p.read_bytes()[:100])
    return p


def _case_missing_seq(tmp, seq):
    return ["run", str(tmp / "nope"), "--config", str(_config(tmp))], tmp / "nope", "no such file or directory"


def _case_seq_is_file(tmp, seq):
    return ["run", str(seq / "calib.txt"), "--config", str(_config(tmp))], seq / "calib.txt", "not a directory"


def _case_missing_calib(tmp, seq):
    d = _copy(seq, tmp)
    (d / "calib.txt").unlink()
    return ["run", str(d), "--config", str(_config(tmp))], d / "calib.txt", "missing calibration"


def _case_corrupt_png(tmp, seq):
    d = _copy(seq, tmp)
    return ["run", str(d), "--config", str(_config(tmp))], _truncate(d / "image_1" / "000003.png"), "truncated PNG"


def _case_duplicate_time(tmp, seq):
    d = _copy(seq, tmp)
    t = (d / "times.txt").read_text().splitlines()
    t[2] = t[1]
    (d / "times.txt").write_text("\n".join(t) + "\n")
    return ["run", str(d), "--config", str(_config(tmp))], d / "times.txt", f"duplicate timestamp {float(t[1])!r} (line 2"


def _case_unknown_config_key(tmp, seq):
    cfg = _config(tmp, frontend_typo=1)
    return ["run", str(seq), "--config", str(cfg)], cfg, "frontend_typo"


def _case_grp_without_route(tmp, seq):
    return ["run", str(seq), "--config", str(_config(tmp, grp=True))], seq, "no route"


def _case_bad_latlon(tmp, seq):
    return ["run", str(seq), "--config", str(_config(tmp)), "--start-latlon", "north"], "--start-latlon", "expected LAT,LON"


def _case_run_out_is_file(tmp, seq):
    (tmp / "o").write_text("x\n")
    return ["run", str(seq), "--config", str(_config(tmp)), "--out", str(tmp / "o")], tmp / "o", "not a directory"


def _case_run_out_not_empty(tmp, seq):
    (tmp / "o").mkdir()
    (tmp / "o" / "frames.csv").write_text("frame\n")
    return ["run", str(seq), "--config", str(_config(tmp)), "--out", str(tmp / "o")], tmp / "o", "--overwrite"


def _case_eval_out_is_file(tmp, seq):
    (tmp / "o").write_text("x\n")
    return ["eval", str(seq), "--configs", str(_config(tmp)), "--out", str(tmp / "o")], tmp / "o", "not a directory"


def _case_eval_out_not_empty(tmp, seq):
    (tmp / "o").mkdir()
    (tmp / "o" / "results.csv").write_text("method\n")
    return ["eval", str(seq), "--configs", str(_config(tmp)), "--out", str(tmp / "o")], tmp / "o", "--resume or --overwrite"


def _case_sweep_out_is_file(tmp, seq):
    (tmp / "o").write_text("x\n")
    return ["sweep", str(seq), "--config", str(_config(tmp)), "--grid", "cgrp_factor=0.5", "--out", str(tmp / "o")], tmp / "o", "not a directory"


def _case_demo_out_is_file(tmp, seq):
    (tmp / "o").write_text("x\n")
    return ["demo", "--out", str(tmp / "o")], tmp / "o", "not a directory"


def _case_ate_gt_without_gt(tmp, seq):
    d = write_kitti_dir(tmp / "nogt", n=4, poses=False)
    return ["ate", str(d), str(tmp / "est.tum")], d, "no ground truth"


def _case_ate_garbage_est(tmp, seq):
    (tmp / "est.tum").write_text("this is not a trajectory\n")
    return ["ate", str(seq), str(tmp / "est.tum")], tmp / "est.tum", ""


def _case_gt_without_gt(tmp, seq):
    d = write_kitti_dir(tmp / "nogt", n=4, poses=False)
    return ["gt", str(d), "--out", str(tmp / "gt.tum")], d, "no ground truth"


MATRIX = {k[len("_case_"):]: v for k, v in dict(globals()).items() if k.startswith("_case_")}


@pytest.mark.parametrize("case", sorted(MATRIX))
def test_bad_input_matrix(seq, tmp_path, capsys, case):
    """Each bad input: exit 2, one `jaxloc: error:` line naming the file, the last line
    (progress bar closed first), no traceback, no NaN in whatever was written."""
    argv, path, phrase = MATRIX[case](tmp_path, seq)
    if argv[0] == "run" and "--out" not in argv:
        argv = [*argv, "--out", str(tmp_path / "o")]
    if argv[0] in ("run", "eval", "sweep", "demo") and case != "corrupt_png":  # the decode error is checked with the progress bar on
        argv = [*argv, "--no-progress"]
    code = main(argv)
    _, lines = _err_lines(capsys)
    assert code == 2, lines
    _one_error(lines, path, phrase)
    if (tmp_path / "o").is_dir():
        _no_nan(tmp_path / "o")
    if case == "corrupt_png":  # frames 0-2 were read in the same chunk: nothing was computed, no file left
        assert not (tmp_path / "o" / "trajectory.tum.partial").exists()


def test_a_write_refused_mid_run_is_one_line(seq, tmp_path, capsys, monkeypatch):
    """A write the up-front check could not foresee (here: the disk fills at the first
    final file) is one line naming the file, exit 2."""
    import jaxloc.data._trajectory as traj

    def full_disk(path, text):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(traj, "atomic_write_text", full_disk)
    out = tmp_path / "o"
    assert main(["run", str(seq), "--config", str(_config(tmp_path)), "--out", str(out), "--no-progress", "--max-frames", "8"]) == 2
    _one_error(_err_lines(capsys)[1], out / "trajectory.tum", "no space left on device")
    assert len(read_tum(out / "trajectory.tum.partial")) == 8  # the computed poses are kept


def test_atomic_writes_give_the_permissions_of_a_plain_open(tmp_path):
    # The reference is open() itself: a results file written atomically must be as readable
    # by others as one written directly (mkstemp's temporary file starts at 0o600).
    import stat

    from jaxloc.io import atomic_write_bytes, atomic_write_text

    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    atomic_write_text(tmp_path / "a.txt", "x")
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == stat.S_IMODE(plain.stat().st_mode)
    # a file that exists keeps its mode when it is replaced
    (tmp_path / "b.bin").write_bytes(b"0")
    (tmp_path / "b.bin").chmod(0o640)
    atomic_write_bytes(tmp_path / "b.bin", b"12")
    assert (tmp_path / "b.bin").read_bytes() == b"12" and stat.S_IMODE((tmp_path / "b.bin").stat().st_mode) == 0o640
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp-")]
