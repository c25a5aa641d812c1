"""Still-image pairs (`jaxloc.synth.still_pair`): a frame re-rendered from a moved camera
over its depth, checked against closed forms and OpenCV's warps of the same scenes."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from jaxloc.net import DataConfig, TrainConfig, make_batch
from jaxloc.synth import ClipBank, sample_motion, still_pair, write_clip

H, W = 48, 160
F = 200.0
K4 = np.array([F, F, W / 2 - 0.5, H / 2 - 0.5])
K = np.array([[F, 0, K4[2]], [0, F, K4[3]], [0, 0, 1.0]])


def _texture(seed: int, h: int = H, w: int = W) -> np.ndarray:
    t = cv2.GaussianBlur(np.random.default_rng(seed).random((h, w)).astype(np.float32), (0, 0), 1.5)
    return (t - t.min()) / np.ptp(t)


def _grid():
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    return u, v


def _apply_h(Hm: np.ndarray, u: np.ndarray, v: np.ndarray):
    q = np.stack([u, v, np.ones_like(u)], -1) @ Hm.T
    return q[..., 0] / q[..., 2], q[..., 1] / q[..., 2]


def _interior(mask: np.ndarray, px: int = 1) -> np.ndarray:
    return cv2.erode(mask.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0


def test_a_rotation_is_the_homography_k_r_k_inverse_whatever_the_depth():
    img = _texture(0)
    inv = cv2.resize(np.random.default_rng(1).uniform(0.05, 0.5, (4, 8)).astype(np.float32), (W, H))
    R, _ = cv2.Rodrigues(np.array([0.01, np.deg2rad(3.0), 0.005]))
    T = np.eye(4)
    T[:3, :3] = R
    p = still_pair(img, inv, np.ones((H, W), bool), K4, T)
    Hm = K @ R @ np.linalg.inv(K)
    u, v = _grid()
    u2, v2 = _apply_h(Hm, u, v)
    np.testing.assert_allclose(p.flow[..., 0], u2 - u, atol=1e-4)
    np.testing.assert_allclose(p.flow[..., 1], v2 - v, atol=1e-4)
    ref = cv2.warpPerspective(img, Hm, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    keep = _interior(~p.holes)
    assert keep.mean() > 0.8
    np.testing.assert_allclose(p.image2[keep], ref[keep], atol=1e-4)
    # every pixel whose rotated position is in view is visible (a rotation occludes nothing)
    inview = (np.rint(u2) >= 0) & (np.rint(u2) < W) & (np.rint(v2) >= 0) & (np.rint(v2) < H)
    assert (p.valid == inview).mean() > 0.995


def test_forward_motion_towards_a_wall_is_its_plane_homography_without_cracks():
    # A fronto-parallel wall at 8 m, the camera 3 m closer: x2 = x1 + t, t = (0, 0, -3);
    # the plane z = 8 induces H = K (I + t n^T / 8) K^-1 with n = (0, 0, 1): 1.6x magnification.
    img = _texture(2)
    inv = np.full((H, W), 1 / 8.0, np.float32)
    T = np.eye(4)
    T[2, 3] = -3.0
    p = still_pair(img, inv, np.ones((H, W), bool), K4, T)
    Hm = K @ (np.eye(3) + np.outer([0, 0, -3.0], [0, 0, 1.0]) / 8.0) @ np.linalg.inv(K)
    ref = cv2.warpPerspective(img, Hm, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    assert not p.holes.any()  # the whole target view comes from inside the source
    np.testing.assert_allclose(p.image2, ref, atol=1e-4)
    u, v = _grid()
    u2, v2 = _apply_h(Hm, u, v)
    np.testing.assert_allclose(p.flow[..., 0], u2 - u, atol=1e-3)
    np.testing.assert_allclose(p.depth2, 5.0, atol=1e-4)


def test_a_near_box_occludes_the_wall_behind_it_exactly_where_it_moves():
    img = _texture(3)
    inv = np.full((H, W), 1 / 20.0, np.float32)
    box = np.zeros((H, W), bool)
    box[15:35, 50:80] = True
    inv[box] = 1 / 5.0
    T = np.eye(4)
    T[0, 3] = -0.5  # the camera moves 0.5 m right: the wall shifts 5 px left, the box 20 px
    p = still_pair(img, inv, np.ones((H, W), bool), K4, T)
    d_wall, d_box = F * -0.5 / 20.0, F * -0.5 / 5.0
    u, v = _grid()
    shift = np.where(box, d_box, d_wall)
    np.testing.assert_allclose(p.flow[..., 0], shift, atol=1e-4)
    np.testing.assert_allclose(p.flow[..., 1], 0.0, atol=1e-4)
    tu = u + shift
    inview = (np.rint(tu) >= 0) & (np.rint(tu) < W)
    under_box = (v >= 15) & (v < 35) & (tu >= 50 + d_box - 0.5) & (tu < 80 + d_box - 0.5)  # the box's footprint in the target
    np.testing.assert_array_equal(p.valid, inview & (box | ~under_box))
    # the wall away from the box is the source shifted (OpenCV's affine warp)
    ref = cv2.warpAffine(img, np.float32([[1, 0, d_wall], [0, 1, 0]]), (W, H), borderMode=cv2.BORDER_REPLICATE)
    far = ~p.holes & ~((v >= 13) & (v < 37) & (u >= 50 + d_box - 3) & (u < 83))
    np.testing.assert_allclose(p.image2[far], ref[far], atol=1e-4)
    # the wall uncovered behind the box's trailing edge is a hole (no source point reaches it)
    assert p.holes[20:30, 66:72].all()


def test_pixels_without_measured_depth_move_but_never_carry_a_label():
    img = _texture(4)
    inv = np.full((H, W), 1 / 10.0, np.float32)
    valid = np.ones((H, W), bool)
    valid[:10] = False  # sky: no SGBM disparity
    valid[20:26, 40:60] = False  # a textureless patch
    T = np.eye(4)
    T[2, 3] = -1.0
    p = still_pair(img, np.where(valid, inv, 0.0), valid, K4, T)
    assert not (p.valid & ~valid).any()
    # their depth is the nearest measured one: the wall moves as one plane, no holes inside
    assert not p.holes.any()
    Hm = K @ (np.eye(3) + np.outer([0, 0, -1.0], [0, 0, 1.0]) / 10.0) @ np.linalg.inv(K)
    ref = cv2.warpPerspective(img, Hm, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    np.testing.assert_allclose(p.image2, ref, atol=1e-4)
    with pytest.raises(ValueError, match="no valid depth"):
        still_pair(img, inv, np.zeros((H, W), bool), K4, T)


def test_sampled_motions_are_rigid_within_their_ranges_and_go_both_ways():
    rng = np.random.default_rng(0)
    fwd, yaw = [], []
    for _ in range(300):
        T = sample_motion(rng, 2.0, 8.0)
        R = T[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0)
        c = -R.T @ T[:3, 3]  # camera 2's centre in camera 1
        fwd.append(c[2])
        axis_z = R.T @ [0, 0, 1.0]  # camera 2's optical axis in camera 1
        yaw.append(np.degrees(np.arctan2(axis_z[0], axis_z[2])))
    fwd, yaw = np.array(fwd), np.array(yaw)
    assert np.abs(fwd).max() <= 2.0 and fwd.min() < -1.5 and fwd.max() > 1.5
    assert np.abs(yaw).max() <= 8.0 + 0.1 and yaw.min() < -6.0 and yaw.max() > 6.0


def _real_like_bank(root, n_clips: int = 6, frames: int = 4) -> None:
    """Clips of a road scene at 2x the drawn size: a ground plane 1.6 m below the camera,
    a wall at 25 m above the horizon, smooth texture."""
    h, w = 2 * H, 2 * W
    fx = 2 * F
    cy = h / 2 - 0.5
    v = np.arange(h, dtype=np.float64)[:, None] * np.ones((1, w))
    ground = np.where(v > cy + 1, (v - cy) / (fx * 1.6), 0.0)  # 1/z of the road: (v - cy) / (f h)
    inv = np.maximum(ground, 1 / 25.0).astype(np.float32)
    for k in range(n_clips):
        imgs = np.stack([np.stack([_texture(10 * k + f, h, w)] * 2) for f in range(frames)])
        write_clip(
            root, k, images=imgs, T_world_cam=np.tile(np.eye(4, dtype=np.float32), (frames, 1, 1)),
            invdepth=np.broadcast_to(inv, (frames, h, w)), valid=np.ones((frames, h, w), bool),
            intrinsics=np.array([fx, fx, w / 2 - 0.5, cy], np.float32), baseline=0.5,
            dynamic_id=np.full((frames, h, w), -1, np.int8), T_world_obj=np.tile(np.eye(4, dtype=np.float32), (frames, 1, 1, 1)),
            times=0.1 * np.arange(frames, dtype=np.float32), frame_index=np.arange(frames, dtype=np.int32), facing=np.zeros(frames, np.float32),
        )  # fmt: skip


@pytest.mark.parametrize("preset", ["clear", "heavy_rain"])
def test_bank_still_pairs_are_cropped_after_the_warp_and_their_labels_match_the_images(tmp_path, preset):
    _real_like_bank(tmp_path / "real")
    bank = ClipBank(tmp_path / "real", size=(H, W))
    for seed in range(3):
        p = bank.pair(np.random.default_rng(seed), "still", preset, still_motion=(2.0, 8.0))
        assert p.image1.shape == p.image2.shape == (H, W) and p.flow.shape == (H, W, 2)
        assert p.valid.mean() > 0.3
        u, v = _grid()
        x2, y2 = u + p.flow[..., 0], v + p.flow[..., 1]
        assert not (p.valid & ((x2 < -0.5) | (x2 > W - 0.5) | (y2 < -0.5) | (y2 > H - 0.5))).any()  # labels stay in the crop
        if preset == "clear":  # image 2 at the labelled position is image 1 up to an exposure change
            warped = cv2.remap(p.image2, x2.astype(np.float32), y2.astype(np.float32), cv2.INTER_LINEAR)
            keep = _interior(p.valid, 2)
            assert np.corrcoef(warped[keep], p.image1[keep])[0, 1] > 0.97
    with pytest.raises(ValueError, match="kind must be one of"):
        bank.pair(np.random.default_rng(0), "mono", "clear")
    # a clip with no measured depth at all (a black night frame) is a one-line error, not a traceback
    from jaxloc.errors import JaxlocError

    with np.load(bank.files[0]) as z:
        d = dict(z)
    d["valid"] = np.zeros_like(d["valid"])
    d["images"] = d["images"] / 255.0  # stored as 8 bit, written from [0, 1]
    write_clip(tmp_path / "blind", 0, **{k: v for k, v in d.items()})
    with pytest.raises(JaxlocError, match="no frame with a measured depth"):
        ClipBank(tmp_path / "blind", size=(H, W)).pair(np.random.default_rng(0), "still", "clear")


def test_batches_draw_still_pairs_only_from_the_real_bank_and_only_when_asked(tmp_path):
    _real_like_bank(tmp_path / "city")
    _real_like_bank(tmp_path / "real")
    with pytest.raises(ValueError, match="still_fraction"):
        DataConfig(source="bank", bank=str(tmp_path / "city"), still_fraction=0.5)
    data = DataConfig(source="bank", bank=str(tmp_path / "city"), bank_val_clips=2, height=H, width=W, synth_fraction=1.0,
                      real_bank=str(tmp_path / "real"), real_fraction=1.0, stereo_fraction=0.0)  # fmt: skip
    base = make_batch(TrainConfig(seed=0, batch=3, data=data), 1)
    off = make_batch(TrainConfig(seed=0, batch=3, data=dataclasses.replace(data, still_fraction=0.0)), 1)
    on = make_batch(TrainConfig(seed=0, batch=3, data=dataclasses.replace(data, still_fraction=1.0)), 1)
    np.testing.assert_array_equal(base["flow"], off["flow"])
    # the bank's clips are static frames of one pose: its temporal pairs have zero flow,
    # still pairs the flow of the drawn motion
    assert np.abs(base["flow"]).max() < 1e-4
    assert all(np.abs(on["flow"][k][on["valid"][k]]).mean() > 0.05 for k in range(3))


def test_the_still_pair_training_config_loads_and_differs_from_its_recipe_only_in_the_still_pairs():
    import pathlib

    from jaxloc.config import load_config

    root = pathlib.Path(__file__).resolve().parents[1] / "configs"
    still = load_config(TrainConfig, root / "train_real_still.yaml")
    recipe = load_config(TrainConfig, root / "train_real_ms.yaml")
    assert (still.data.still_fraction, still.data.still_motion) == (0.5, (3.0, 10.0))
    same = dataclasses.replace(still.data, still_fraction=recipe.data.still_fraction, still_motion=recipe.data.still_motion)
    assert same == recipe.data and still.net == recipe.net and still.ba == recipe.ba
