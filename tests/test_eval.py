"""jaxloc eval: batched runs equal separate runs, results.csv vs an independent ATE,
tables in the paper's layouts, plots, GeoJSON, suites and one-line errors."""

from __future__ import annotations

import json
import math
import pathlib

import jaxlie
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloc.cli.main import main
from jaxloc.data import read_kitti_poses, read_tum
from jaxloc.evaluate import read_results_csv, table_one, table_two, write_results_csv
from repo_scripts import load_script

from eval_scene import H, W, N, write_scene

ROOT = pathlib.Path(__file__).resolve().parents[1]
MDS, CGRP = str(ROOT / "configs/mds.yaml"), str(ROOT / "configs/mds_cgrp_h.yaml")
# 1/8 of 64×192: flows are ~0.1–0.8 px, so the thresholds are scaled as in test_slam
SETS = ["source=oracle", "frontend.flow_ref_width=0", f"height={H}", f"width={W}", "chunk=20", "frontend.buffer_size=5", "frontend.cull_threshold=0.3",
        "heuristics.threshold_low=0.4", "heuristics.threshold_high=0.6", "heuristics.fixed_threshold=0.6"]  # fmt: skip


def overrides(sets=SETS):
    return [a for s in sets for a in ("--set", s)]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("evalseq") / "turn_rain")


@pytest.fixture(scope="module")
def evaluated(scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    code = main(["eval", str(scene), "--configs", MDS, CGRP, "--thresholds", "0.4", "0.6", "--out", str(out), "--no-progress", *overrides()])
    assert code == 0
    return out


def umeyama_sim3_ate(gt: np.ndarray, est: np.ndarray) -> float:
    """Independent closed-form Sim3 alignment (Umeyama 1991) and RMSE, float64."""
    mg, me = gt.mean(0), est.mean(0)
    G, E = gt - mg, est - me
    U, D, Vt = np.linalg.svd(G.T @ E / len(gt))
    S = np.eye(3)
    S[2, 2] = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    R = U @ S @ Vt
    s = np.trace(np.diag(D) @ S) / (E**2).sum(1).mean()
    t = mg - s * R @ me
    return float(np.sqrt((((s * (R @ est.T)).T + t - gt) ** 2).sum(1).mean()))


def test_results_csv_and_ate_against_independent_reference(scene, evaluated):
    rows = read_results_csv(evaluated / "results.csv")
    got = {(r["method"], r["threshold"]) for r in rows}
    assert got == {("MDS", 0.4), ("MDS", 0.6), ("MDS+CGRP+H", None)}
    gt = np.asarray(read_kitti_poses(scene / "poses.txt").positions)
    for r in rows:
        est = read_tum(pathlib.Path(r["run_dir"]) / "trajectory.tum")
        assert len(est.timestamps) == N == r["frames"]
        ref = umeyama_sim3_ate(gt, np.asarray(est.positions))
        print(r["method"], r["threshold"], r["ate_m"], ref, r["keyframes"])
        assert r["ate_m"] == pytest.approx(ref, rel=1e-4, abs=1e-6)
        length = np.linalg.norm(np.diff(gt, axis=0), axis=1).sum()
        assert r["ate_m"] < 0.005 * length  # oracle correspondences: near-exact
        assert r["rain"] is True and math.isfinite(r["blur_index"]) and 0 <= r["blur_index"] <= 1
        assert r["keyframes"] >= 3 and r["failures"] == 0
    kf = {r["threshold"]: r["keyframes"] for r in rows if r["method"] == "MDS"}
    assert kf[0.4] > kf[0.6]  # a lower threshold makes more keyframes


def test_batched_runs_equal_separate_runs(scene, evaluated):
    from jaxloc import slam
    from jaxloc.slam import open_for_method, resolve_route

    rows = read_results_csv(evaluated / "results.csv")
    cfgs = {
        ("MDS", 0.4): slam.load_method_config(MDS, SETS + ["heuristics.fixed_threshold=0.4"]),
        ("MDS+CGRP+H", None): slam.load_method_config(CGRP, SETS),
    }
    seq = open_for_method(scene, cfgs[("MDS+CGRP+H", None)])
    loaded = resolve_route(seq, cfgs[("MDS+CGRP+H", None)])
    for key, cfg in cfgs.items():
        sep = slam.run_sequence(seq, cfg, loaded.route)  # alone; same route for both: one compile
        row = next(r for r in rows if (r["method"], r["threshold"]) == key)
        est = read_tum(pathlib.Path(row["run_dir"]) / "trajectory.tum")
        p_sep = np.asarray(jaxlie.SE3(jnp.asarray(sep.outputs["T_world_cam"])).translation())
        np.testing.assert_allclose(np.asarray(est.positions), p_sep, atol=1e-9)  # bitwise but for TUM's 9 digits
        frames = np.genfromtxt(pathlib.Path(row["run_dir"]) / "frames.csv", delimiter=",", names=True)
        np.testing.assert_array_equal(frames["is_keyframe"].astype(bool), sep.outputs["is_keyframe"])
        np.testing.assert_allclose(frames["threshold"], sep.outputs["threshold"], rtol=1e-6)


def test_tables_plots_and_geojson(scene, evaluated):
    md = (evaluated / "table.md").read_text()
    assert "Table I" in md and "Table II" in md and "avg. rain" in md
    rows = read_results_csv(evaluated / "results.csv")
    mds = next(r for r in rows if r["method"] == "MDS" and r["threshold"] == 0.6)  # nearest to 2.4
    best = next(r for r in rows if r["method"] == "MDS+CGRP+H")
    imp = 100 * (mds["ate_m"] - best["ate_m"]) / mds["ate_m"]
    assert f"| {imp:.1f} |" in md
    for name in ("turn_rain_trajectories.png", "turn_rain_timeline.png"):
        assert (evaluated / "plots" / name).stat().st_size > 10_000
    gj = json.loads((pathlib.Path(best["run_dir"]) / "trajectory.geojson").read_text())
    lonlat = np.array(gj["features"][0]["geometry"]["coordinates"])
    assert lonlat.shape == (N, 2)
    np.testing.assert_allclose(lonlat[0], [103.8198, 1.3521], atol=2e-5)  # starts at meta start_latlon


def _row(seq, method, ate, blur, rain, thr=None, failed=False, length=None):
    return {"sequence": seq, "method": method, "threshold": thr, "ate_m": ate, "blur_index": blur, "rain": rain,
            "tracking_failed": failed, "tracked_length_m": length}  # fmt: skip


def test_table_layouts_from_rows(tmp_path):
    rows = [
        _row("b", "MDS", 4.0, 0.5, True, 2.4), _row("b", "MDS", 5.0, 0.5, True, 1.2), _row("b", "MDS+CGRP+H", 1.0, 0.5, True),
        _row("a", "MDS", 2.0, 0.2, True, 2.4), _row("a", "MDS", 3.0, 0.2, True, 1.2), _row("a", "MDS+CGRP+H", 1.5, 0.2, True),
        _row("c", "MDS", 1.0, 0.1, False, 2.4), _row("c", "MDS+CGRP+H", 0.5, 0.1, False),
        _row("a", "ORB-VO", 9.0, 0.2, True, failed=True, length=123.4),
    ]  # fmt: skip
    write_results_csv(tmp_path / "r.csv", rows)
    back = read_results_csv(tmp_path / "r.csv")
    t1 = table_one(back)
    lines = t1.splitlines()
    assert lines[0] == "| Method | c | a | b | avg. rain | avg. clear |"  # sorted by blur index
    assert "| ORB-VO |  | - (123 m) |" in t1
    # rain average: MDS (2+4)/2 = 3, CGRP (1.5+1)/2 = 1.25 → 58.3 %; clear: 50 %
    assert lines[-1] == "| improvement MDS+CGRP+H vs MDS (%) | 50.0 | 25.0 | 75.0 | 58.3 | 50.0 |"
    t2 = table_two(back).splitlines()
    assert t2[0] == "| Sequence | Blur index | MDS 1.2 | MDS 2.4 | MDS+CGRP+H |"
    assert t2[-1] == "| average | 0.267 | 4.00 | 2.33 | 1.00 |"


def _err(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jaxloc: error: "), err
    return err[0]


def test_eval_errors_are_one_line(scene, tmp_path, capsys):
    assert main(["eval", str(tmp_path / "nope"), "--configs", MDS, "--out", str(tmp_path / "o")]) == 2
    assert "no such sequence folder" in _err(capsys)
    assert main(["eval", str(scene), "--configs", str(tmp_path / "x.yaml"), "--out", str(tmp_path / "o")]) == 2
    assert "no such method config" in _err(capsys)
    bare = tmp_path / "bare"
    write_scene(bare)
    (bare / "route.geojson").unlink()
    assert main(["eval", str(bare), "--configs", CGRP, "--out", str(tmp_path / "o"), *overrides()]) == 2
    assert "no route file" in _err(capsys)
    assert main(["eval", str(scene), "--configs", MDS, "--thresholds", "-1", "--out", str(tmp_path / "o")]) == 2
    assert "--thresholds" in _err(capsys)
    bad = tmp_path / "suite.yaml"
    bad.write_text("name: s\nsequences:\n  - {name: a, presett: clear}\n")
    assert main(["eval", "--suite", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "presett" in _err(capsys)
    bad.write_text("name: s\nsequences:\n  - {name: a, path: x, preset: clear, frames: 5}\n")
    assert main(["eval", "--suite", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "exactly one of path or preset" in _err(capsys)
    assert main(["eval", "--suite", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "o")]) == 2
    assert "no such suite file" in _err(capsys)
    assert not (tmp_path / "o" / "results.csv").exists()


def test_a_suite_s_methods_are_checked_before_its_drives_are_rendered(tmp_path, capsys):
    # a 600-frame drive takes minutes to render: a typo in a config path or a --set key
    # must be reported first, with the drive still unrendered
    cache = tmp_path / "cache"
    suite = tmp_path / "suite.yaml"
    suite.write_text("name: s\nconfigs: [nowhere/mds.yaml]\nsequences:\n  - {name: a, preset: clear, frames: 600, seed: 1}\n")
    args = ["eval", "--suite", str(suite), "--cache-dir", str(cache), "--no-progress"]
    assert main([*args, "--out", str(tmp_path / "o1")]) == 2
    line = _err(capsys)
    assert line.startswith(f"jaxloc: error: {suite}: method config 'nowhere/mds.yaml': no such file"), line
    assert str(tmp_path) in line  # names where it looked besides the working directory
    suite.write_text(f"name: s\nconfigs: [{MDS}]\nsequences:\n  - {{name: a, preset: clear, frames: 600, seed: 1}}\n")
    assert main([*args, "--set", "frontend.updte_iters=2", "--out", str(tmp_path / "o2")]) == 2
    assert "updte_iters" in _err(capsys)
    assert main([*args, "--configs", str(tmp_path / "x.yaml"), "--out", str(tmp_path / "o3")]) == 2
    assert "no such method config" in _err(capsys)
    assert not cache.exists() or not any(cache.iterdir())


def test_suite_renders_once_and_caches(tmp_path, monkeypatch):
    from jaxloc.evaluate import _suite
    from jaxloc.evaluate import load_suite, ensure_suite

    calls = []

    def fake_render(out, cfg, preset, n, seed, route_variant="main", route_source="centreline", progress=False):
        calls.append((preset, n, seed, route_variant, cfg.camera.height, cfg.traffic.lead_vehicle_prob))
        pathlib.Path(out).mkdir(parents=True)
        (pathlib.Path(out) / "meta.json").write_text("{}")

    import jaxloc.synth

    monkeypatch.setattr(jaxloc.synth, "write_synth_sequence", fake_render)
    f = tmp_path / "s.yaml"
    f.write_text("name: s\nconfigs: [orb-vo]\nsequences:\n"
                 "  - {name: rain, preset: heavy_rain, frames: 600, seed: 4, height: 96, set: [traffic.lead_vehicle_prob=1.0]}\n"
                 "  - {name: real, path: " + str(tmp_path) + "}\n")  # fmt: skip
    suite, base = load_suite(f)
    p1 = ensure_suite(suite, base, tmp_path / "cache")
    p2 = ensure_suite(suite, base, tmp_path / "cache")
    assert p1 == p2 and calls == [("heavy_rain", 600, 4, "main", 96, 1.0)]
    assert (p1[0] / ".complete").is_file() and p1[1] == tmp_path
    assert _suite._spec_hash(suite.sequences[0]) in p1[0].name


def test_shipped_suite_is_valid():
    from jaxloc.evaluate import load_suite

    suite, base = load_suite(ROOT / "eval/suites/synthetic_rain.yaml")
    assert len(suite.sequences) == 5
    assert all(600 <= s.frames <= 1500 for s in suite.sequences)
    assert {s.preset for s in suite.sequences} >= {"clear", "heavy_rain", "night_rain"}
    assert any(s.route_variant == "alt" for s in suite.sequences)
    assert len({s.seed for s in suite.sequences}) >= 2


def test_resume_keeps_finished_runs_and_reruns_changed_ones(scene, evaluated, tmp_path, monkeypatch):
    import shutil

    from jaxloc.evaluate import _runs

    out = tmp_path / "resumed"
    shutil.copytree(evaluated, out)
    args = ["eval", str(scene), "--configs", MDS, CGRP, "--thresholds", "0.4", "0.6", "--out", str(out), "--no-progress", "--no-plots"]
    before = read_results_csv(evaluated / "results.csv")
    ran = []

    def fake_execute(task, progress):  # records what would run; returns the old rows
        ran.extend(m.label for m in task.methods)
        return [dict(next(r for r in before if (r["method"], r["threshold"]) == (m.label, m.threshold))) for m in task.methods]

    monkeypatch.setattr(_runs, "_execute", fake_execute)
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    assert main([*args, "--resume", *overrides()]) == 0
    assert ran == []  # nothing changed: every run is kept
    assert list(cwd.iterdir()) == []  # the blur cache stays in the output folder, not the working directory
    after = read_results_csv(out / "results.csv")
    key = lambda r: (r["method"], str(r["threshold"]))  # noqa: E731
    assert sorted(map(key, after)) == sorted(map(key, before))
    for a in after:
        b = next(r for r in before if key(r) == key(a))
        assert a["ate_m"] == b["ate_m"] and a["blur_index"] == pytest.approx(b["blur_index"])

    # an interrupted evaluation: the run that had not finished is the only one redone
    cgrp = next(r for r in after if r["method"] == "MDS+CGRP+H")
    assert pathlib.Path(cgrp["run_dir"]).parent.parent.parent == out  # rows point into the resumed folder
    (pathlib.Path(cgrp["run_dir"]) / "row.json").unlink()
    assert main([*args, "--resume", *overrides()]) == 0
    assert ran == ["MDS+CGRP+H"]
    # a changed config value is a different run: all are redone
    ran.clear()
    assert main([*args, "--resume", *overrides(SETS + ["heuristics.max_gap_s=0.3"])]) == 0
    assert sorted(ran) == ["MDS", "MDS", "MDS+CGRP+H"]
    # a non-empty folder needs --resume or --overwrite; with --overwrite everything runs again
    ran.clear()
    assert main([*args, *overrides()]) == 2 and ran == []
    assert main([*args, "--overwrite", *overrides()]) == 0
    assert sorted(ran) == ["MDS", "MDS", "MDS+CGRP+H"]


def test_suite_sequences_subset(scene, evaluated, tmp_path, monkeypatch, capsys):
    from jaxloc.evaluate import _runs

    before = read_results_csv(evaluated / "results.csv")
    ran = []

    def fake_execute(task, progress):
        ran.append(task.seq_name)
        row = next(r for r in before if (r["method"], r["threshold"]) == ("MDS", 0.6))
        return [dict(row, sequence=task.seq_name, run_dir=str(tmp_path / "o" / "runs" / task.seq_name / "MDS"))]

    monkeypatch.setattr(_runs, "_execute", fake_execute)
    suite = tmp_path / "two.yaml"
    suite.write_text(f"name: two\nconfigs: [{MDS}]\nthresholds: [0.6]\nsequences:\n  - {{name: a, path: {scene}}}\n  - {{name: b, path: {scene}}}\n")
    (tmp_path / "o" / "runs" / "b" / "MDS").mkdir(parents=True)
    # the folder the fake run writes into exists already: --overwrite lets eval use it
    args = ["eval", "--suite", str(suite), "--out", str(tmp_path / "o"), "--overwrite", "--no-progress", "--no-plots", "--repeats", "1", *overrides()]
    assert main([*args, "--sequences", "b"]) == 0
    assert ran == ["b"] and {r["sequence"] for r in read_results_csv(tmp_path / "o" / "results.csv")} == {"b"}
    assert main([*args, "--sequences", "zz"]) == 2
    assert "no sequence(s) ['zz'] in the suite" in capsys.readouterr().err


def test_diagnose_grp_curvature_and_report(evaluated, capsys):
    """eval/diagnose_grp.py: on a path that runs straight for 20 m, then along a 15 m
    radius, the curvature over an 8 m baseline is 0 on the straight, 1/15 on the arc;
    on an evaluated folder it reports every sequence, and a missing run is a one-line
    error with exit code 2."""
    import subprocess
    import sys

    mod = load_script("eval/diagnose_grp.py")
    R = 15.0
    straight = np.stack([np.zeros(41), np.linspace(0.0, 20.0, 41)], -1)
    v = np.linspace(0.0, 30.0, 121)[1:] / R
    arc = np.stack([R - R * np.cos(v), 20.0 + R * np.sin(v)], -1)
    k = mod.gt_curvature(np.concatenate([straight, arc]), 8.0)
    np.testing.assert_allclose(k[16:24], 0.0, atol=1e-6)  # 8 m of straight on both sides
    np.testing.assert_allclose(k[41 + 40 : 41 + 80], 1.0 / R, rtol=1e-3)
    assert k[0] == 0.0 and k[-1] == 0.0  # no baseline at the ends
    assert mod.main([str(evaluated)]) == 0
    assert "GT max curvature over 8 m" in capsys.readouterr().out
    bad = subprocess.run([sys.executable, str(ROOT / "eval/diagnose_grp.py"), str(evaluated), "--show", "nope", "MDS", "0:3"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("jaxloc: error: ") and len(bad.stderr.strip().splitlines()) == 1


def test_repeats_rows_folders_and_medians(scene, evaluated, tmp_path, capsys):
    out = tmp_path / "rep"
    args = ["eval", str(scene), "--configs", MDS, "--thresholds", "0.6", "--repeats", "3", "--out", str(out), "--no-progress", "--no-plots", *overrides()]
    assert main(args) == 0
    rows = read_results_csv(out / "results.csv")
    assert sorted(r["repeat"] for r in rows) == [0, 1, 2]
    for r in rows:
        assert pathlib.Path(r["run_dir"]).name == f"MDS_r{r['repeat']}" and r["frames"] == N - r["repeat"]
    # repeat 0 is the unperturbed run: bitwise the run of the same config in another batch
    single = next(r for r in read_results_csv(evaluated / "results.csv") if (r["method"], r["threshold"]) == ("MDS", 0.6))
    r0 = next(r for r in rows if r["repeat"] == 0)
    np.testing.assert_array_equal(read_tum(pathlib.Path(r0["run_dir"]) / "trajectory.tum").positions,
                                  read_tum(pathlib.Path(single["run_dir"]) / "trajectory.tum").positions)  # fmt: skip
    ates = [r["ate_m"] for r in sorted(rows, key=lambda r: r["repeat"])]
    md = (out / "table.md").read_text()
    assert "median over 3 repeats" in md
    fmt = lambda v: f"{v:.3f}" if v < 1 else f"{v:.2f}"  # noqa: E731
    assert f"| {fmt(np.median(ates))} [{fmt(min(ates))}–{fmt(max(ates))}] |" in md
    # eval/diagnose_grp.py reads repeats too: repeat 2 starts at the sequence's frame 2

    diag = load_script("eval/diagnose_grp.py")
    capsys.readouterr()
    assert diag.main([str(out)]) == 0
    capsys.readouterr()
    assert diag.main([str(out), "--show", rows[0]["sequence"], "MDS_r2", "0:5"]) == 0
    shown = capsys.readouterr().out.splitlines()[1:]
    assert [line.split()[0] for line in shown] == ["2", "3", "4"]
    assert main([*args, "--resume"]) == 0  # all three kept
    assert "resuming: 3 finished run(s)" in capsys.readouterr().err
    assert main(["eval", str(scene), "--configs", MDS, "--repeats", "0", "--out", str(tmp_path / "z"), *overrides()]) == 2


def test_diagnose_rest_reports_growth_and_the_oracle(scene, evaluated, capsys):
    """eval/diagnose_rest.py: on a drive that never stops, zeroing the motion at rest
    changes nothing (the oracle's ATE is the run's), the growth report covers every frame
    with 8 before it, and a missing run is a one-line error with exit code 2."""
    import re
    import subprocess
    import sys

    mod = load_script("eval/diagnose_rest.py")
    run = next(r for r in read_results_csv(evaluated / "results.csv") if (r["method"], r["threshold"]) == ("MDS", 0.6))
    assert mod.main(["--oracle", str(evaluated), pathlib.Path(run["run_dir"]).name]) == 0
    out = capsys.readouterr().out
    m = re.search(r": 0 rest frames, the estimate moved 0.00 m over them; ATE ([\d.]+) m, with that motion zeroed ([\d.]+) m", out)
    assert m and m.group(1) == m.group(2) and abs(float(m.group(1)) - run["ate_2d_m"]) < 1e-3, out
    g, v, _ = mod.growth(str(scene), 48, 160)
    assert len(g) == N and np.all(np.isinf(g[:8])) and np.all(np.isfinite(g[8:])) and v is not None
    assert mod.main([str(scene), "--height", "48", "--width", "160"]) == 0
    assert f"{N - 8} frames with a growth" in capsys.readouterr().out
    bad = subprocess.run([sys.executable, str(ROOT / "eval/diagnose_rest.py"), "--oracle", str(evaluated), "nope"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("jaxloc: error: ") and len(bad.stderr.strip().splitlines()) == 1
