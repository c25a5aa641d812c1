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
    cfg = str(ROOT / "configs/mds_classical.yaml")
    assert main(["run", str(seq), "--config", cfg, "--out", str(out), "--set", "height=96", "--set", "width=320"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["source"] == "classical" and m["frames"] == 60 and m["failures"] == 0
    # 60 frames, 9.5 m of the rendered city: measured 0.15 m (1.6 % of the path)
    assert m["ate_m"] < 0.03 * 9.5


def test_classical_source_edges_and_the_stereo_mask(rng):
    import jax
    import jax.numpy as jnp

    from jaxloc.slam import ClassicalSource, FrameData

    H, W = 96, 320
    big = _texture(rng, H + 40, W + 60)
    left = big[20 : 20 + H, 30 : 30 + W]
    right = big[20 : 20 + H, 38 : 38 + W].copy()  # disparity 8 px everywhere
    right[:, 160:] = _texture(np.random.default_rng(7), H, 160)  # no match for the right half
    nxt = big[18 : 18 + H, 26 : 26 + W]  # the next frame: content moves (+4, +2) px
    src = ClassicalSource(cfg=ClassicalConfig(), eta=jnp.asarray(1e-3))
    def f(a, b):
        z = jnp.zeros(())
        return src.features(FrameData(jnp.asarray(a), jnp.asarray(b), z, jnp.asarray(True), jnp.zeros(7), jnp.zeros((12, 40))))

    fi, fj = f(left, right), f(nxt, nxt)
    stack = lambda x: jax.tree.map(lambda v: jnp.stack([v, v]), x)  # noqa: E731
    edges = src.init_edges(stack(fi), stack(fj), jnp.array([True, False]), jnp.zeros(2, jnp.int32))
    _, rev = src.update(edges, None, None)
    t, c = np.asarray(rev.target), np.asarray(rev.confidence)
    grid = np.stack(np.meshgrid(np.arange(40), np.arange(12)), -1).astype(np.float32)
    good = np.zeros((12, 40), bool)
    good[2:-2, 10:17] = True  # away from the borders, left of the mismatched half
    # stereo edge: u_r = u - 8 px = u8 - 1 cell
    np.testing.assert_allclose((t[0] - grid)[good], np.broadcast_to([-1.0, 0.0], (good.sum(), 2)), atol=0.05)
    # temporal edge: (+4, +2) px = (+0.5, +0.25) cells, where the stereo check passed
    np.testing.assert_allclose((t[1] - grid)[good], np.broadcast_to([0.5, 0.25], (good.sum(), 2)), atol=0.05)
    assert c[0][good].min() > 0.9 and c[1][good].min() > 0.9
    # no disparity on the right half: neither edge trusts it, although DIS tracks it fine
    # (SGBM finds a few chance matches in unrelated texture that pass the check)
    assert c[0][2:-2, 22:-2].mean() < 0.2 and c[1][2:-2, 22:-2].mean() < 0.2
    flow, ok = dense_flow(left, nxt)
    assert ok[16:-16, 180:-16].mean() > 0.95
    # pure: a second call (served from the memo) gives the same values
    _, rev2 = src.update(src.init_edges(stack(fi), stack(fj), jnp.array([True, False]), jnp.zeros(2, jnp.int32)), None, None)
    np.testing.assert_array_equal(np.asarray(rev2.target), t)
