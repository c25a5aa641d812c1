"""eval/diagnose_flow.py: the reference flow, the per-bin statistics and the PnP chain
against closed forms, and the whole report on a rendered sequence with exact depth."""

from __future__ import annotations

import pathlib
import re
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from eval_scene import N, write_scene
from repo_scripts import load_script

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def mod():
    return load_script("eval/diagnose_flow.py")


def _grid(mod, h=6, w=10):
    return mod.Grid(fx=100.0, fy=90.0, cx=39.5, cy=23.5, baseline=0.5, h=h, w=w)


def test_induced_flow_matches_the_closed_forms_of_a_plane(mod):
    """A fronto-parallel plane at Z: a sideways step t_x moves every cell by fx·t_x/Z; a
    step d towards it scales the offsets from the principal point by Z/(Z − d)."""
    g = _grid(mod)
    Z, tx, d = 10.0, 0.4, 2.0
    inv = np.full((g.h, g.w), 1.0 / Z)
    T = np.eye(4)
    T[0, 3] = tx  # X_j = X_i + t: the camera moved by -t_x
    flow, ok = mod.induced_flow(g, inv, T)
    assert ok.all()
    np.testing.assert_allclose(flow[..., 0], g.fx * tx / Z / 8, rtol=1e-12)
    np.testing.assert_allclose(flow[..., 1], 0.0, atol=1e-12)
    T = np.eye(4)
    T[2, 3] = -d
    flow, ok = mod.induced_flow(g, inv, T)
    u, v = g.centres()
    np.testing.assert_allclose(flow[..., 0] * 8, (u - g.cx) * (Z / (Z - d) - 1), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(flow[..., 1] * 8, (v - g.cy) * (Z / (Z - d) - 1), rtol=1e-12, atol=1e-12)
    # unknown depth and points behind camera j are not defined
    inv[0, 0] = 0.0
    T[2, 3] = -2 * Z
    _, ok = mod.induced_flow(g, inv, T)
    assert not ok.any()


def test_pooled_disparity_against_a_loop(mod, rng):
    """Mean of the valid pixels per block, counted where enough are valid and (with the
    spread gate) their standard deviation is small: the same as a per-cell loop."""
    d = rng.uniform(1, 5, (32, 48)).astype(np.float32)
    d[:16, :16] = 3.0 + rng.normal(0, 0.05, (16, 16))  # flat cells pass the spread gate
    valid = rng.uniform(size=d.shape) > 0.3
    mean, ok = mod.pooled_disparity(d, valid, 16, 0.5, 0.3)
    for y in range(2):
        for x in range(3):
            m = valid[16 * y : 16 * y + 16, 16 * x : 16 * x + 16]
            vals = d[16 * y : 16 * y + 16, 16 * x : 16 * x + 16][m].astype(np.float64)
            assert mean[y, x] == pytest.approx(vals.mean(), rel=1e-9)
            assert ok[y, x] == (m.sum() >= 128 and vals.std() <= 0.3)
    assert ok[0, 0] and not ok[1, 2]


def test_bin_errors_recover_a_known_bias_per_bin(mod, rng):
    """Errors of a known component along the reference flow (and any across it) give that
    component as the bin's median; scalars give the signed median."""
    bias = {0: 0.05, 1: -0.03, 2: -0.2}
    bins = ((0.0, 0.5), (0.5, 1.0), (1.0, 4.0))
    ref, err = [], []
    for k, (lo, hi) in enumerate(bins):
        n = 201
        mag = rng.uniform(lo, min(hi, 4.0), n)
        ang = rng.uniform(0, 2 * np.pi, n)
        r = np.stack([np.cos(ang), np.sin(ang)], -1) * mag[:, None]
        spread = np.abs(rng.normal(0, 0.01, n // 2))
        along = bias[k] + np.concatenate([spread, -spread, [0.0]])  # median exactly bias[k]
        rng.shuffle(along)
        across = rng.normal(0, 0.3, n)
        unit = r / mag[:, None]
        perp = np.stack([-unit[:, 1], unit[:, 0]], -1)
        ref.append(r)
        err.append(unit * along[:, None] + perp * across[:, None])
    rows = mod.bin_errors(np.concatenate(err), np.concatenate(ref), bins)
    for k, row in enumerate(rows):
        assert row["n"] == 201 and row["bias"] == pytest.approx(bias[k], abs=1e-12)
    s = mod.bin_errors(np.array([-0.1, 0.2, 0.3, 1.0]), np.array([0.1, 0.2, 0.3, 2.0]), ((0, 1), (1, 3), (3, 9)))
    assert [r["n"] for r in s] == [3, 1, 0] and s[0]["bias"] == pytest.approx(0.2) and s[0]["abs"] == pytest.approx(0.2)
    assert s[1]["bias"] == pytest.approx(1.0) and np.isnan(s[2]["abs"])


def test_pnp_step_recovers_the_motion_with_outliers(mod, rng):
    """Exact correspondences of a random scene under a known motion, a quarter of them
    replaced by random targets: RANSAC-PnP returns the motion."""
    g = mod.Grid(fx=180.0, fy=180.0, cx=159.5, cy=47.5, baseline=0.54, h=12, w=40)
    inv = rng.uniform(1 / 40, 1 / 4, (g.h, g.w))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.01, -0.03, 0.005]).as_matrix()
    T[:3, 3] = [0.05, -0.02, -1.1]
    flow, ok = mod.induced_flow(g, inv, T)
    bad = rng.uniform(size=ok.shape) < 0.25
    flow = np.where(bad[..., None], rng.uniform(-3, 3, flow.shape), flow)
    disp = inv * g.fx * g.baseline / 8
    est = mod.pnp_step(g, disp, np.ones_like(ok), flow, ok)
    np.testing.assert_allclose(est[:3, :3], T[:3, :3], atol=1e-6)
    np.testing.assert_allclose(est[:3, 3], T[:3, 3], atol=1e-5)
    assert mod.pnp_step(g, disp, np.zeros_like(ok), flow, ok) is None


def test_report_on_a_rendered_sequence(mod, tmp_path, capsys):
    """With the rendered depth as the reference, PnP on the reference correspondences
    gives back the ground truth (ATE ~0, scale 1); every table and mix is reported; a
    sequence without ground truth is a one-line error with exit code 2."""
    seq = write_scene(tmp_path / "scene")
    assert mod.main([str(seq), "--height", "64", "--width", "192", "--iters", "2"]) == 0
    out = capsys.readouterr().out
    assert "reference depth: rendered depth" in out and f"{N} frames at 64x192" in out
    m = re.search(r"\| reference \| reference \| ([\d.]+) \| ([\d.]+) \| 0 \|", out)
    assert m and float(m.group(1)) < 1e-3 and abs(float(m.group(2)) - 1.0) < 1e-2, out
    rows = re.findall(r"^\| (reference|classical|learned) \| (reference|classical|learned) \| [\d.]+ \|", out, re.M)
    assert len(rows) == 9
    assert out.count("| [0, 0.25) |") == 2 and "| [2, inf) |" in out
    bare = tmp_path / "bare"
    shutil.copytree(seq, bare)
    (bare / "poses.txt").unlink()
    r = subprocess.run([sys.executable, str(ROOT / "eval/diagnose_flow.py"), str(bare)], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("jaxloc: error: ") and len(r.stderr.strip().splitlines()) == 1, r.stderr
