"""The classical correspondences (OpenCV SGBM + DIS) against independent references:
Middlebury's ground-truth disparity, exactly shifted images, closed-form pooling, and the
classical source through the VO on the analytic textured world."""

from __future__ import annotations

import json
import pathlib

import cv2
import numpy as np
import pytest

from jaxloc.classical import ClassicalConfig, block_targets, dense_flow, stereo_disparity, to_uint8

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    t = np.zeros((h, w), np.float32)
    for s, a in ((3, 1.0), (9, 0.7), (27, 0.5)):
        t += a * cv2.resize(rng.standard_normal((h // s + 2, w // s + 2)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    return (t - t.min()) / np.ptp(t)


def test_sgbm_matches_middlebury_ground_truth(shared_data):
    d = shared_data / "middlebury_motorcycle"
    left = cv2.imread(str(d / "motorcycle_left.png"), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(d / "motorcycle_right.png"), cv2.IMREAD_GRAYSCALE)
    gt = np.load(d / "motorcycle_disp.npz")["arr_0"]
    disp, ok = stereo_disparity(left, right)
    m = ok & np.isfinite(gt)
    err = np.abs(disp[m] - gt[m])
    # measured: 57 % of pixels pass the left-right check, mean error 0.95 px, 7 % above 1 px
    assert ok.mean() > 0.45
    assert err.mean() < 1.3
    assert (err > 1.0).mean() < 0.12
    # the check removes what it should: unchecked SGBM pixels are worse than checked ones
    raw = cv2.StereoSGBM_create(0, 64, 5).compute(left, right).astype(np.float32) / 16
    bad = (raw > 0) & ~ok & np.isfinite(gt)
    assert np.abs(raw[bad] - gt[bad]).mean() > 2 * err.mean()


def test_dis_flow_recovers_a_known_translation(rng):
    H, W = 96, 320
    big = _texture(rng, H + 20, W + 20)
    a = big[10 : 10 + H, 10 : 10 + W]
    b = big[7 : 7 + H, 5 : 5 + W]  # content moves by (+5, +3) px from a to b
    flow, ok = dense_flow(a, b)
    inner = np.zeros_like(ok)
    inner[12:-12, 12:-12] = True
    assert ok[inner].mean() > 0.95
    np.testing.assert_allclose(np.median(flow[inner & ok], axis=0), [5.0, 3.0], atol=0.05)
    # pixels that move out of view fail the forward-backward check
    assert not ok[:, -3:].any()


def test_block_targets_pool_in_closed_form():
    H, W = 16, 24
    disp = np.zeros((H, W, 2), np.float32)
    disp[..., 0] = 8.0  # +1 cell at 1/8
    disp[..., 1] = -4.0
    valid = np.ones((H, W), bool)
    valid[:8, :8] = False  # first cell: no valid pixel
    valid[8:, 16:] = np.arange(64).reshape(8, 8) < 16  # last cell: a quarter
    disp[8:, 16:, 0] = np.where(np.arange(64).reshape(8, 8) < 16, 16.0, 99.0)  # only valid pixels count
    t, c = block_targets(disp, valid, min_valid_frac=0.2)
    assert t.shape == (2, 3, 2) and c.shape == (2, 3)
    np.testing.assert_allclose(t[0, 0], [0.0, 0.0])  # invalid cell: stays put, confidence 0
    assert c[0, 0] == 0.0
    np.testing.assert_allclose(t[0, 1], [1.0 + 1.0, -0.5])
    np.testing.assert_allclose(c[0, 1], 1.0)
    np.testing.assert_allclose(t[1, 2], [2.0 + 2.0, 1.0 - 0.5])
    np.testing.assert_allclose(c[1, 2], 0.25)
    _, c2 = block_targets(disp, valid, min_valid_frac=0.3)
    assert c2[1, 2] == 0.0


def test_config_is_checked():
    for bad in (dict(block_size=4), dict(max_disparity_frac=0.0), dict(fb_tol_px=0.0), dict(min_valid_frac=1.5)):
        with pytest.raises(ValueError):
            ClassicalConfig(**bad)
    assert to_uint8(np.array([[0.0, 0.5, 1.2]])).tolist() == [[0, 128, 255]]


@pytest.mark.slow
def test_classical_source_tracks_a_rendered_drive(tmp_path):
    from jaxloc.cli.main import main

    seq = tmp_path / "drive"
    assert main(["synth", str(seq), "--preset", "clear", "--frames", "60", "--seed", "11", "--height", "96", "--width", "320"]) == 0
    out = tmp_path / "run"
    assert main(["run", str(seq), "--config", str(ROOT / "configs/mds_classical.yaml"), "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["source"] == "classical" and m["frames"] == 60 and m["failures"] == 0
    # 60 frames, 9.5 m of the rendered city: measured 0.15 m (1.6 % of the path)
    assert m["ate_m"] < 0.03 * 9.5
