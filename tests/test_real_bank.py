"""Real-video clip banks: clips written with `write_clip` read back through `ClipBank`,
and training batches drawn from the real bank as `data.real_fraction` says."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from jaxloc.net import BALossConfig, DataConfig, TrainConfig, make_batch
from jaxloc.synth import ClipBank, write_clip

H, W, F = 32, 64, 6


def _bank(root, fx: float, n_clips: int) -> None:
    rng = np.random.default_rng(int(fx))
    for k in range(n_clips):
        T = np.tile(np.eye(4, dtype=np.float32), (F, 1, 1))
        T[:, 2, 3] = 0.5 * np.arange(F)  # 0.5 m forward per frame
        inv = np.full((F, H, W), 0.1, np.float32)  # a wall 10 m ahead
        write_clip(
            root, k, images=rng.uniform(0, 1, (F, 2, H, W)), T_world_cam=T, invdepth=inv, valid=np.ones((F, H, W), bool),
            intrinsics=np.array([fx, fx, W / 2 - 0.5, H / 2 - 0.5], np.float32), baseline=0.5,
            dynamic_id=np.full((F, H, W), -1, np.int8), T_world_obj=np.tile(np.eye(4, dtype=np.float32), (F, 1, 1, 1)),
            times=0.1 * np.arange(F, dtype=np.float32), frame_index=np.arange(F, dtype=np.int32), facing=np.zeros(F, np.float32),
        )  # fmt: skip


def test_written_clips_read_back_with_induced_labels(tmp_path):
    _bank(tmp_path / "real", 50.0, 1)
    bank = ClipBank(tmp_path / "real")
    d = bank.clip(0)
    assert d["images"].shape == (F, 2, H, W) and d["images"].dtype == np.float32
    # stereo pair: disparity fx b rho = 50 * 0.5 * 0.1 = 2.5 px
    p = bank.pair(np.random.default_rng(0), "stereo", "clear")
    np.testing.assert_allclose(p.flow[p.valid][:, 0], -2.5, atol=1e-5)
    # the centre pixel of a forward-moving camera does not move
    p = bank.pair(np.random.default_rng(1), "motion", "clear")
    assert abs(p.flow[H // 2 - 1 : H // 2 + 1, W // 2 - 1 : W // 2 + 1]).max() < 0.2


def test_batches_mix_the_real_bank_by_fraction(tmp_path):
    _bank(tmp_path / "city", 40.0, 12)
    _bank(tmp_path / "real", 60.0, 12)
    with pytest.raises(ValueError, match="real_bank"):
        DataConfig(source="bank", bank=str(tmp_path / "city"), real_fraction=0.5)
    data = DataConfig(source="bank", bank=str(tmp_path / "city"), bank_val_clips=4, height=H, width=W, synth_fraction=1.0,
                      real_bank=str(tmp_path / "real"))  # fmt: skip
    ba = BALossConfig(weight=1.0, windows=8, frames=3)
    fx = {}
    for frac in (0.0, 1.0, 0.5):
        cfg = TrainConfig(seed=0, batch=2, data=dataclasses.replace(data, real_fraction=frac), ba=ba)
        fx[frac] = np.concatenate([make_batch(cfg, s)["windows"]["intrinsics"][:, 0] for s in range(4)])
    assert set(fx[0.0]) == {40.0} and set(fx[1.0]) == {60.0}
    assert 0.2 < (fx[0.5] == 60.0).mean() < 0.8
    # deterministic by (seed, step)
    cfg = TrainConfig(seed=0, batch=2, data=dataclasses.replace(data, real_fraction=0.5), ba=ba)
    a, b = make_batch(cfg, 3), make_batch(cfg, 3)
    np.testing.assert_array_equal(a["image1"], b["image1"])
    np.testing.assert_array_equal(a["windows"]["intrinsics"], b["windows"]["intrinsics"])


def _find(full: np.ndarray, crop: np.ndarray) -> tuple[int, int]:
    """The offset (y0, x0) at which `crop` is a window of `full` (brute force)."""
    h, w = crop.shape
    hits = [(y, x) for y in range(full.shape[0] - h + 1) for x in range(full.shape[1] - w + 1) if np.array_equal(full[y : y + h, x : x + w], crop)]
    assert len(hits) == 1
    return hits[0]


def test_clips_larger_than_the_drawn_size_are_cropped_consistently(tmp_path):
    """A 32x64 clip drawn at 16x40: images, labels and intrinsics are those of one window
    of the full clip (found by searching the full image), the flow at each cropped pixel is
    the full clip's flow there, valid only where the match lands inside the crop."""
    rng = np.random.default_rng(5)
    T = np.tile(np.eye(4, dtype=np.float32), (F, 1, 1))
    T[:, 0, 3] = 0.05 * np.arange(F)
    T[:, 2, 3] = 0.4 * np.arange(F)
    # a wall 12 m ahead of the first camera: each frame sees it closer (a consistent scene, no occlusion)
    inv = np.broadcast_to((1.0 / (12.0 - T[:, 2, 3]))[:, None, None], (F, H, W)).astype(np.float32)
    write_clip(
        tmp_path / "big", 0, images=rng.uniform(0, 1, (F, 2, H, W)), T_world_cam=T, invdepth=inv, valid=np.ones((F, H, W), bool),
        intrinsics=np.array([40.0, 40.0, W / 2 - 0.5, H / 2 - 0.5], np.float32), baseline=0.5,
        dynamic_id=np.full((F, H, W), -1, np.int8), T_world_obj=np.tile(np.eye(4, dtype=np.float32), (F, 1, 1, 1)),
        times=0.1 * np.arange(F, dtype=np.float32), frame_index=np.arange(F, dtype=np.int32), facing=np.zeros(F, np.float32),
    )  # fmt: skip
    full, crop = ClipBank(tmp_path / "big"), ClipBank(tmp_path / "big", size=(16, 40))
    d = full.clip(0)
    for seed in range(4):
        s = crop.pair(np.random.default_rng(seed), "stereo", "clear")
        y0, x0 = _find(d["images"][:, 0].reshape(-1, W), s.image1)  # frames stacked: the row tells the frame
        i, y0 = divmod(y0, H)
        np.testing.assert_array_equal(s.image2, d["images"][i, 1, y0 : y0 + 16, x0 : x0 + 40])
        disp = 40.0 * 0.5 * inv[i, y0 : y0 + 16, x0 : x0 + 40]
        np.testing.assert_allclose(s.flow[..., 0], -disp, rtol=1e-5)
        np.testing.assert_array_equal(s.valid, np.arange(40)[None, :] - disp >= 0)
    for seed in range(4):
        m = crop.pair(np.random.default_rng(seed), "motion", "clear")
        y0, x0 = _find(d["images"][:, 0].reshape(-1, W), m.image1)
        i, y0 = divmod(y0, H)
        y1, x1 = _find(d["images"][:, 0].reshape(-1, W), m.image2)
        j, y1 = divmod(y1, H)
        assert (y1, x1) == (y0, x0) and i != j
        # the full clip's flow i -> j in closed form: back-project, move, project
        cx, cy = W / 2 - 0.5, H / 2 - 0.5
        uu, vv = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        z = 1.0 / inv[i]
        X = np.stack([(uu - cx) / 40.0 * z, (vv - cy) / 40.0 * z, z, np.ones_like(z)], -1)
        Xj = X @ (np.linalg.inv(T[j].astype(np.float64)) @ T[i]).T
        ref = np.stack([40.0 * Xj[..., 0] / Xj[..., 2] + cx - uu, 40.0 * Xj[..., 1] / Xj[..., 2] + cy - vv], -1)
        ref = ref[y0 : y0 + 16, x0 : x0 + 40]
        assert m.valid.mean() > 0.3
        np.testing.assert_allclose(m.flow[m.valid], ref[m.valid], atol=1e-3)
        u = np.arange(40)[None, :] + ref[..., 0]
        v = np.arange(16)[:, None] + ref[..., 1]
        assert not (m.valid & ((u < 0) | (u > 39) | (v < 0) | (v > 15))).any()
    w = crop.window(np.random.default_rng(0), 3, "clear")
    y0, x0 = _find(d["images"][:, 0].reshape(-1, W), w.left[0])
    np.testing.assert_allclose(w.intrinsics, [40.0, 40.0, W / 2 - 0.5 - x0, H / 2 - 0.5 - y0 % H])
    with pytest.raises(Exception, match="smaller than"):
        ClipBank(tmp_path / "big", size=(40, 40)).pair(np.random.default_rng(0), "stereo", "clear")
