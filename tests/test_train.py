"""Training: procedural pairs carry exact flow; a few steps on a fixed seed reduce the loss."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import jax.numpy as jnp
import pytest

from jaxloc import net as jn

from test_net import TINY


@pytest.mark.parametrize("kind", jn.KINDS)
def test_pairs_flow_warps_image2_onto_image1(kind):
    seed = 5
    print(f"seed={seed}")
    p = jn.sample_pair(np.random.default_rng(seed), 64, 160, kind, "clear")
    assert p.image1.shape == (64, 160) and p.flow.shape == (64, 160, 2) and p.valid.mean() > 0.5
    h, w = p.image1.shape
    yy, xx = np.mgrid[:h, :w].astype(np.float32)
    back = cv2.remap(p.image2, xx + p.flow[..., 0], yy + p.flow[..., 1], cv2.INTER_LINEAR)
    v = p.valid
    # photometric gain/gamma differ between frames, so compare by correlation
    r = np.corrcoef(back[v], p.image1[v])[0, 1]
    assert r > 0.97, r
    # and the flow is not trivially zero
    assert np.abs(p.flow[v]).mean() > 0.5
    if kind == "stereo":
        assert np.all(p.flow[..., 1] == 0) and np.all(p.flow[..., 0] < 0)
    # without the flow the images disagree much more
    assert np.corrcoef(p.image2[v], p.image1[v])[0, 1] < r - 0.05


def test_block_labels_against_loops(rng):
    epe = rng.uniform(0, 2, (1, 16, 24)).astype(np.float32)
    valid = rng.uniform(size=(1, 16, 24)) < 0.7
    lab, mean = jn.block_labels(jnp.asarray(epe), jnp.asarray(valid))
    for by in range(2):
        for bx in range(3):
            e = epe[0, 8 * by : 8 * by + 8, 8 * bx : 8 * bx + 8]
            v = valid[0, 8 * by : 8 * by + 8, 8 * bx : 8 * bx + 8]
            np.testing.assert_allclose(mean[0, by, bx], e[v].mean(), rtol=1e-5)
            assert lab[0, by, bx] == float(v.sum() >= 32 and e[v].mean() < 1.0)


def test_few_steps_reduce_the_loss_with_finite_nonzero_gradients():
    # weight_decay=0: a parameter moves in the first AdamW steps iff its gradient is non-zero,
    # so the first step also checks that gradients reach every part through the update.
    cfg = jn.TrainConfig(
        seed=1, steps=20, batch=2, iters=2, lr=2e-3, warmup=1, weight_decay=0.0, net=TINY,
        data=jn.DataConfig(height=32, width=64, max_disparity=8.0, max_motion=6.0, max_objects=1),
    )
    print(f"seed={cfg.seed}")
    import equinox as eqx
    import jax

    model = jn.CorrespondenceNet(cfg.net, jax.random.PRNGKey(cfg.seed))
    optim = jn.make_optimizer(cfg)
    opt_state = optim.init(eqx.filter(model, eqx.is_array))
    step = jn.make_train_step(cfg, optim)
    b = jn.make_batch(cfg, 0)
    np.testing.assert_array_equal(b["image1"], jn.make_batch(cfg, 0)["image1"])  # deterministic
    batch = jn.Batch(**{k: jnp.asarray(v) for k, v in b.items()})
    losses = []
    model0 = model
    for k in range(12):
        model, opt_state, m = step(model, opt_state, batch)
        losses.append(float(m["loss"]))
        assert np.isfinite(m["grad_norm"]) and float(m["grad_norm"]) > 0
        if k == 1:  # the warm-up schedule starts at lr 0: compare after the second step
            parts = lambda mm: {
                "gru": mm.update.gru, "delta": mm.update.delta_head, "conf": mm.update.conf_head,
                "mask": mm.update.mask_head, "motion": mm.update.motion, "fnet": mm.fnet, "cnet": mm.cnet,
            }
            for name, (a, b) in {n: (parts(model0)[n], parts(model)[n]) for n in parts(model)}.items():
                la = jax.tree.leaves(eqx.filter(a, eqx.is_array))
                lb = jax.tree.leaves(eqx.filter(b, eqx.is_array))
                assert all(np.isfinite(np.asarray(x)).all() for x in lb), name
                assert any(not np.array_equal(x, y) for x, y in zip(la, lb)), f"no gradient reached {name}"
    print(losses)
    assert np.mean(losses[-3:]) < 0.8 * np.mean(losses[:3])
    # A batch whose loss is not finite (one NaN pixel) is skipped: weights and Adam state stay
    # bitwise as they were, and the next finite batch trains as before.
    assert float(m["skipped"]) == 0
    bad = eqx.tree_at(lambda x: x.image1, batch, batch.image1.at[0, 5, 7].set(jnp.nan))
    model2, opt_state2, m2 = step(model, opt_state, bad)
    assert not np.isfinite(float(m2["loss"])) and float(m2["skipped"]) == 1
    for x, y in zip(jax.tree.leaves((eqx.filter(model, eqx.is_array), opt_state)), jax.tree.leaves((eqx.filter(model2, eqx.is_array), opt_state2))):
        np.testing.assert_array_equal(x, y)
    model3, _, m3 = step(model2, opt_state2, batch)
    assert float(m3["skipped"]) == 0 and np.isfinite(float(m3["loss"]))
    assert any(not np.array_equal(x, y) for x, y in zip(jax.tree.leaves(eqx.filter(model2, eqx.is_array)), jax.tree.leaves(eqx.filter(model3, eqx.is_array))))


def test_bank_batches_and_warm_starts(tmp_path):
    from jaxloc import synth

    root = synth.render_bank(tmp_path / "bank", 3, seed=2, height=48, width=160, n_frames=4, cities=1, progress=False)
    d = jn.DataConfig(source="bank", bank=str(root), bank_val_clips=1, synth_fraction=1.0, warm_fraction=1.0, height=48, width=160)
    cfg = jn.TrainConfig(seed=3, batch=4, net=TINY, data=d)
    b = jn.make_batch(cfg, 0)
    np.testing.assert_array_equal(b["flow"], jn.make_batch(cfg, 0)["flow"])  # deterministic in (seed, step)
    assert b["image1"].shape == (4, 48, 160) and b["init_flow8"].shape == (4, 6, 20, 2)
    # every pair warm-started: init = s * (valid block-mean GT / 8) + shift + N(0, 0.25),
    # s in warm_scale -- recovered by least squares from the pair's blocks
    fitted = 0
    for k in range(4):
        v = b["valid"][k].reshape(6, 8, 20, 8)
        n = v.sum((1, 3))
        keep = n > 0
        blk = (b["flow"][k] * b["valid"][k][..., None]).reshape(6, 8, 20, 8, 2).sum((1, 3)) / np.maximum(n, 1)[..., None] / 8
        x, y = blk[keep], b["init_flow8"][k][keep]
        if np.ptp(x) < 0.5:
            continue
        A = np.zeros((2 * len(x), 3))
        A[:, 0] = x.ravel()
        A[0::2, 1] = 1.0
        A[1::2, 2] = 1.0
        coef, *_ = np.linalg.lstsq(A, y.ravel(), rcond=None)
        resid = y.ravel() - A @ coef
        print(f"pair {k}: scale {coef[0]:.2f}, shift {coef[1]:+.2f} {coef[2]:+.2f}, residual std {resid.std():.2f}")
        assert d.warm_scale[0] - 0.15 <= coef[0] <= d.warm_scale[1] + 0.15
        assert 0.15 < resid.std() < 0.35
        fitted += 1
    assert fitted >= 1
    val = jn.validation_pairs(d, 2, "clear")  # from the held-out clip
    assert len(val) == 2 and val[0].flow.shape == (48, 160, 2)


def test_near_starts_sit_at_the_ground_truth_and_leave_the_wide_ones_unchanged():
    """Near starts: the block-mean ground truth scaled within 1 ∓ near_scale plus
    N(0, near_sigma) per block, recovered by least squares; with no near starts the
    draws are the wide starts' own (an independent re-implementation)."""
    rng0 = np.random.default_rng(4)
    B, H, W = 6, 48, 160
    flow = np.repeat(np.repeat(rng0.uniform(-3, 3, (B, H // 8, W // 8, 2)), 8, 1), 8, 2).astype(np.float32) * 8
    valid = np.ones((B, H, W), bool)
    blk = flow[:, ::8, ::8] / 8
    init = jn.warm_start(np.random.default_rng(1), flow, valid, 0.0, (0.3, 1.9), (1.0, 0.1, 0.05))
    for k in range(B):
        x, y = blk[k].ravel(), init[k].ravel()
        s = float(x @ y / (x @ x))
        assert 0.9 - 0.01 <= s <= 1.1 + 0.01
        assert 0.04 < (y - s * x).std() < 0.06
    rng = np.random.default_rng(2)
    want = np.zeros_like(init)
    for k in range(B):
        if rng.uniform() >= 0.5:
            continue
        want[k] = blk[k] * rng.uniform(0.3, 1.9) + rng.normal(0, 0.5, 2) + rng.normal(0, 0.25, blk[k].shape)
    got = jn.warm_start(np.random.default_rng(2), flow, valid, 0.5, (0.3, 1.9))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    assert np.any(got != 0) and np.any(np.all(got == 0, axis=(1, 2, 3)))
    # both kinds in one batch: a pair is zero, wide or near by one uniform draw
    mixed = jn.warm_start(np.random.default_rng(3), flow, valid, 0.4, (0.3, 1.9), (0.4, 0.1, 0.05))
    assert mixed.shape == init.shape
    with pytest.raises(ValueError, match="near_fraction"):
        jn.DataConfig(warm_fraction=0.7, near_fraction=0.5)


def test_resume_accepts_fields_added_since_at_their_defaults_and_refuses_changes(tmp_path):
    """A run resumes when its checkpoint's config lacks a field that was added later (read
    back, it takes the default: the same config), and refuses a changed value."""
    import json

    from jaxloc.errors import JaxlocError

    cfg = jn.TrainConfig(seed=1, steps=2, batch=1, iters=1, warmup=1, val_every=1000, val_pairs=1, net=TINY,
                         data=jn.DataConfig(height=32, width=64, max_disparity=8.0, max_motion=6.0, max_objects=1))  # fmt: skip
    jn.train(cfg, tmp_path / "r", progress=False)
    ck = tmp_path / "r" / "checkpoint.json"
    saved = json.loads(ck.read_text())
    del saved["config"]["ba"]["photo_weights"]  # as written before the field existed
    ck.write_text(json.dumps(saved))
    more = dataclasses.replace(cfg, steps=3)
    with pytest.raises(JaxlocError, match="different config"):
        jn.train(more, tmp_path / "r", resume=True, progress=False)
    saved["config"]["steps"] = 3
    ck.write_text(json.dumps(saved))
    assert jn.train(more, tmp_path / "r", resume=True, progress=False) is not None
    with pytest.raises(JaxlocError, match="different config"):
        jn.train(dataclasses.replace(more, lr=1.0), tmp_path / "r", resume=True, progress=False)
