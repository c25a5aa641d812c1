"""jaxloc sweep: vmapped grid points, CSV/heatmap/best.yaml, grid errors, Ray (local)."""

from __future__ import annotations

import csv
import pathlib

import numpy as np
import pytest
import yaml

from jaxloc.cli.main import main
from jaxloc.evaluate import parse_grid

from eval_scene import write_scene
from test_eval import CGRP, overrides

# the same static config and batch size (3) as test_eval's batch: the jit cache hits


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    seq = write_scene(tmp_path_factory.mktemp("sweepseq") / "turn")
    out = tmp_path_factory.mktemp("sweep")
    grid = ["threshold_low=0.3,0.4,0.5", "heuristics.confidence_low=0.02,0.5"]  # 0.5 >= confidence_high: skipped
    assert main(["sweep", str(seq), "--config", CGRP, "--grid", *grid, "--out", str(out), "--no-progress", *overrides()]) == 0
    return out


def test_sweep_outputs_and_best(swept):
    rows = list(csv.DictReader(open(swept / "sweep.csv")))
    per = [r for r in rows if r["sequence"] != "mean"]
    assert len(per) == 3 and {float(r["heuristics.threshold_low"]) for r in per} == {0.3, 0.4, 0.5}
    ates = {int(r["point"]): float(r["ate_m"]) for r in per}
    best = yaml.safe_load((swept / "best.yaml").read_text())
    i = min(ates, key=ates.get)
    assert best["heuristics"]["threshold_low"] == pytest.approx([0.3, 0.4, 0.5][i])
    assert best["heuristics"]["confidence_low"] == pytest.approx(0.02)
    kf = [int(r["keyframes"]) for r in sorted(per, key=lambda r: float(r["heuristics.threshold_low"]))]
    assert kf[0] >= kf[-1]  # lower threshold bound, at least as many keyframes
    assert (swept / "heatmap.png").stat().st_size > 5_000
    assert "confidence_low" in (swept / "summary.json").read_text()


def test_grid_parsing_and_errors(tmp_path, capsys):
    assert parse_grid(["cgrp_factor=0.3,0.5", "infeasible_angle_deg=30"]) == [("grp.cgrp_factor", [0.3, 0.5]), ("heuristics.turn_angle_deg", [30.0])]
    seq = write_scene(tmp_path / "s")
    for grid, msg in [("frontend.buffer_size=3,4", "unknown grid key"), ("cgrp_factor=a,b", "must be numbers"), ("cgrp_factor", "KEY=V1")]:
        assert main(["sweep", str(seq), "--config", CGRP, "--grid", grid, "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("jaxloc: error: --grid:") and msg in err[0], err
    assert main(["sweep", str(tmp_path / "none"), "--config", CGRP, "--grid", "cgrp_factor=0.5", "--out", str(tmp_path / "o")]) == 2
    assert "no such sequence folder" in capsys.readouterr().err
    assert main(["sweep", str(seq), "--config", CGRP, "--grid", "cgrp_factor=2.0", "--out", str(tmp_path / "o")]) == 2
    assert "no valid configuration" in capsys.readouterr().err


def test_eval_over_local_ray(shared_data, tmp_path):
    pytest.importorskip("ray", reason="ray not installed (the jaxloc[dist] extra; part of jaxloc[test])")
    out = tmp_path / "ray"
    kitti = shared_data / "kitti_clip"
    code = main(["eval", str(kitti), "--configs", "orb-vo", "--max-frames", "12", "--ray", "local", "--out", str(out), "--no-progress", "--no-plots"])
    assert code == 0
    from jaxloc.evaluate import read_results_csv

    (r,) = read_results_csv(out / "results.csv")
    assert r["method"] == "ORB-VO" and r["frames"] == 12 and not r["tracking_failed"] and r["ate_m"] < 0.2
    assert (pathlib.Path(r["run_dir"]) / "trajectory.tum").is_file()
