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
