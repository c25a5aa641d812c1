"""Losses through BA (DROID's pose / residual / flow): edge graph, induced coordinates
against jaxloc.geometry and the stereo closed form, the geodesic against a known pose
error, BA from the perturbed start converging on exact targets, bank windows, and a
training step with the BA loss on."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest

from jaxloc import ba
from jaxloc import net as jn
from jaxloc.geometry import Pinhole, induced_flow, pixel_grid
from jaxloc.net._ba_loss import _geodesic, _induced, perturb_poses, pool_invdepth, window_graph

from test_net import TINY


def _poses(rng, n):
    """A forward drive with small yaw and noise, T_world_cam (camera z forward)."""
    out = []
    for k in range(n):
        R = jaxlie.SO3.from_rpy_radians(*rng.normal(0, 0.02, 2), 0.03 * k)
        t = np.array([0.05 * k, 0.01 * k, 0.8 * k]) + rng.normal(0, 0.02, 3)
        out.append(jaxlie.SE3.from_rotation_and_translation(R, jnp.asarray(t, jnp.float32)).wxyz_xyz)
    return jaxlie.SE3(jnp.stack(out))


def test_window_graph():
    ii, jj, st = window_graph(3, 1)
    pairs = list(zip(ii.tolist(), jj.tolist(), st.tolist()))
    assert pairs == [(0, 1, False), (1, 0, False), (1, 2, False), (2, 1, False), (0, 0, True), (1, 1, True), (2, 2, True)]
    ii, jj, st = window_graph(4, 2)
    assert (~st).sum() == 10 and st.sum() == 4 and np.all(np.abs(ii - jj)[~st] <= 2)


def test_induced_coordinates_against_geometry_and_stereo_closed_form():
    rng = np.random.default_rng(0)
    cam = Pinhole(40.0, 40.0, 19.5, 5.5)
    T = _poses(rng, 3)
    rho = jnp.asarray(rng.uniform(0.02, 0.3, (3, 12, 40)), jnp.float32)
    ii, jj, st = (jnp.asarray(a) for a in window_graph(3, 2))
    uv = _induced(cam, jnp.float32(0.5), T, rho, ii, jj, st)
    grid = pixel_grid(12, 40)
    for e in range(len(ii)):
        i, j = int(ii[e]), int(jj[e])
        if bool(st[e]):  # right camera at +b: same row, u - fx b ρ
            ref = np.stack([np.asarray(grid[..., 0] - 40.0 * 0.5 * rho[i]), np.asarray(grid[..., 1])], -1)
        else:
            Ti, Tj = (jax.tree.map(lambda x, k=k: x[k], T) for k in (i, j))
            flow, _ = induced_flow(cam, Ti, Tj, rho[i])
            ref = np.asarray(grid + flow)
        np.testing.assert_allclose(np.asarray(uv[e]), ref, atol=2e-4)


def test_geodesic_of_a_known_translation_error():
    rng = np.random.default_rng(1)
    T_gt = _poses(rng, 3)
    delta = jaxlie.SE3.from_translation(jnp.array([0.3, 0.0, -0.4]))  # 0.5 m, in camera 1's frame
    est = jaxlie.SE3(T_gt.wxyz_xyz.at[1].set((jax.tree.map(lambda x: x[1], T_gt) @ delta).wxyz_xyz))
    ii, jj, st = window_graph(3, 2)
    dt, dr = _geodesic(T_gt, est, jnp.asarray(ii), jnp.asarray(jj))
    touches = (ii == 1) | (jj == 1)
    np.testing.assert_allclose(np.asarray(dt)[touches & ~st], 0.5, atol=1e-4)
    np.testing.assert_allclose(np.asarray(dt)[~touches], 0.0, atol=1e-4)
    np.testing.assert_allclose(np.asarray(dr), 0.0, atol=1e-4)


def test_pool_invdepth_against_loops():
    rng = np.random.default_rng(2)
    inv = rng.uniform(0.01, 1.0, (2, 16, 24)).astype(np.float32)
    valid = rng.uniform(size=inv.shape) < 0.7
    valid[0, :8, :8] = False  # an empty block
    static = np.ones_like(valid)
    static[1, 8:, 16:] = False
    static[1, 9, 17] = False
    mean, mask = pool_invdepth(inv, valid, static)
    for f in range(2):
        for by in range(2):
            for bx in range(3):
                sl = np.s_[f, 8 * by : 8 * by + 8, 8 * bx : 8 * bx + 8]
                v = valid[sl]
                ref = inv[sl][v].mean() if v.any() else 0.0
                np.testing.assert_allclose(mean[f, by, bx], ref, rtol=1e-5)
                assert mask[f, by, bx] == float(v.sum() >= 32 and static[sl].all())
    assert mask[0, 0, 0] == 0 and mask[1, 1, 2] == 0


def test_perturb_poses():
    rng = np.random.default_rng(3)
    T_gt = np.asarray(_poses(rng, 4).wxyz_xyz)
    same = perturb_poses(rng, T_gt, 0.0, 0.0, scale=(1.0, 1.0))
    np.testing.assert_allclose(same, T_gt, atol=1e-5)
    p = perturb_poses(rng, T_gt, 0.0, 0.0, scale=(1.5, 1.5))
    np.testing.assert_array_equal(p[0], T_gt[0])  # the gauge
    d_gt = np.linalg.norm(T_gt[1:, 4:] - T_gt[0, 4:], axis=1)
    d_p = np.linalg.norm(p[1:, 4:] - T_gt[0, 4:], axis=1)
    np.testing.assert_allclose(d_p, 1.5 * d_gt, rtol=1e-4)  # a 1.5x wrong speed


def test_ba_from_the_perturbed_start_recovers_the_poses_on_exact_targets():
    # Targets induced by the truth, full weight: BA from the training start must find the
    # truth — checks that the induced coordinates, the stereo edge and the 1/8 camera of
    # the loss are the BA's own model.
    rng = np.random.default_rng(4)
    cam = Pinhole(40.0, 40.0, 19.5, 5.5)
    T_gt = _poses(rng, 4)
    rho = jnp.asarray(rng.uniform(0.05, 0.3, (4, 12, 40)), jnp.float32)
    ii, jj, st = (jnp.asarray(a) for a in window_graph(4, 2))
    b = jnp.float32(0.5)
    target = _induced(cam, b, T_gt, rho, ii, jj, st)
    T0 = jaxlie.SE3(jnp.asarray(perturb_poses(rng, np.asarray(T_gt.wxyz_xyz), 0.1, 0.01)))
    e0, _ = _geodesic(T_gt, T0, ii, jj)
    res = ba.gauss_newton(ba.make_problem(T0, rho, cam, b, ii, jj, st, target, jnp.ones(target.shape), jnp.full(rho.shape, 1e-3)), num_iters=6)
    e1, r1 = _geodesic(T_gt, res.poses, ii, jj)
    print(float(e0[~st].mean()), float(e1[~st].mean()))
    assert float(e0[~st].mean()) > 0.05
    assert float(e1[~st].mean()) < 1e-3 and float(r1[~st].mean()) < 1e-4


@pytest.fixture(scope="module")
def bank_cfg(tmp_path_factory):
    from jaxloc import synth

    root = synth.render_bank(tmp_path_factory.mktemp("bank") / "b", 3, seed=2, height=48, width=160, n_frames=4, cities=1, progress=False)
    d = jn.DataConfig(source="bank", bank=str(root), bank_val_clips=1, synth_fraction=1.0, height=48, width=160)
    return jn.TrainConfig(seed=3, batch=2, iters=2, lr=2e-3, warmup=1, weight_decay=0.0, net=TINY, data=d,
                          ba=jn.BALossConfig(weight=1.0, frames=3, radius=1, iters=2, ba_iters=2, val_windows=2))  # fmt: skip


def test_bank_windows(bank_cfg):
    from jaxloc.synth import ClipBank

    b = jn.make_batch(bank_cfg, 0)
    w = b["windows"]
    np.testing.assert_array_equal(w["left"], jn.make_batch(bank_cfg, 0)["windows"]["left"])  # deterministic
    assert w["left"].shape == (1, 3, 48, 160) and w["invdepth8"].shape == (1, 3, 6, 20) and w["T_gt"].shape == (1, 3, 7)
    np.testing.assert_array_equal(w["T_init"][:, 0], w["T_gt"][:, 0])
    assert np.all(w["mask8"].sum((1, 2, 3)) > 0)
    # a window's frames are evenly spaced frames of one clip, its poses theirs
    bank = ClipBank(bank_cfg.data.bank)
    win = bank.window(np.random.default_rng(5), 3, "clear")
    found = False
    for k in range(len(bank)):
        c = bank.clip(k)
        for s in range(c["images"].shape[0] - 2):
            for stride in (1, 2):
                idx = s + stride * np.arange(3)
                if idx[-1] < c["images"].shape[0] and np.array_equal(c["images"][idx, 0], win.left):
                    T = np.asarray(jaxlie.SE3(jnp.asarray(win.T_world_cam)).as_matrix())
                    np.testing.assert_allclose(T, c["T_world_cam"][idx], atol=1e-5)
                    np.testing.assert_array_equal(win.static, c["dynamic_id"][idx] < 0)
                    found = True
    assert found
    # the label-free losses compare the frames before the weather: the same draw in rain
    # and in clear weather has the same clear frames, and different inputs
    rain, clear = bank.window(np.random.default_rng(5), 3, "heavy_rain"), bank.window(np.random.default_rng(5), 3, "clear")
    np.testing.assert_array_equal(rain.left_clear, clear.left)
    np.testing.assert_array_equal(rain.right_clear, clear.right)
    assert np.abs(rain.left - clear.left).mean() > 0.01
    np.testing.assert_array_equal(w["photo_left"].shape, w["left"].shape)


def test_training_with_the_ba_loss(bank_cfg):
    # The damping head (agg1/agg2) is read by the BA only: with weight_decay 0 it moves in
    # the first AdamW steps iff gradients flow through the Gauss-Newton solves.
    cfg = bank_cfg
    model0 = model = jn.CorrespondenceNet(cfg.net, jax.random.PRNGKey(0))
    optim = jn.make_optimizer(cfg)
    opt_state = optim.init(eqx.filter(model, eqx.is_array))
    step = jn.make_train_step(cfg, optim)
    from jaxloc.net._train import _to_batch

    batch, windows = _to_batch(jn.make_batch(cfg, 0))
    losses = []
    for k in range(10):
        model, opt_state, m = step(model, opt_state, batch, windows)
        losses.append(float(m["ba_loss"]))
        assert np.isfinite(float(m["loss"])) and np.isfinite(float(m["grad_norm"]))
        assert float(m["ba_pose_t0"]) > 0 and np.isfinite(float(m["ba_pose_t"])) and float(m["ba_length_gt"]) > 0
        if k == 1:  # lr is 0 at the first warm-up step
            for name in ("agg1", "agg2", "delta_head", "conf_head"):
                a = jax.tree.leaves(eqx.filter(getattr(model0.update, name), eqx.is_array))
                b = jax.tree.leaves(eqx.filter(getattr(model.update, name), eqx.is_array))
                assert all(np.isfinite(np.asarray(x)).all() for x in b), name
                assert any(not np.array_equal(x, y) for x, y in zip(a, b)), f"no gradient reached {name}"
    print(losses)
    assert np.mean(losses[-3:]) < np.mean(losses[:3])
