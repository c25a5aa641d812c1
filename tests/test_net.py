"""Correspondence network: correlation lookup vs NumPy, shapes, gradients, weights I/O."""

from __future__ import annotations

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloc import net as jn
from jaxloc.cli.main import main
from jaxloc.errors import JaxlocError

TINY = jn.NetConfig(
    encoder_dims=(8, 8, 12), feature_dim=16, hidden_dim=16, context_dim=8, corr_levels=3, corr_radius=2, motion_dim=16, head_dim=8
)


@pytest.fixture(scope="module")
def tiny_model() -> jn.CorrespondenceNet:
    return jn.CorrespondenceNet(TINY, jax.random.PRNGKey(3))


def _np_pool(x):
    """Reference ceil-mode 2×2 average pooling (partial windows averaged)."""
    H, W = x.shape[-2:]
    out = np.zeros(x.shape[:-2] + ((H + 1) // 2, (W + 1) // 2))
    for i in range(out.shape[-2]):
        for j in range(out.shape[-1]):
            out[..., i, j] = x[..., 2 * i : 2 * i + 2, 2 * j : 2 * j + 2].mean(axis=(-1, -2))
    return out


def _np_bilinear(f, x, y):
    """Bilinear sample of a (D, h, w) map at (x, y), zero outside."""
    D, h, w = f.shape
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    out = np.zeros(D)
    for yi, wy in ((y0, 1 - (y - y0)), (y0 + 1, y - y0)):
        for xi, wx in ((x0, 1 - (x - x0)), (x0 + 1, x - x0)):
            if 0 <= xi < w and 0 <= yi < h:
                out += wx * wy * f[:, yi, xi]
    return out


def test_corr_lookup_matches_direct_numpy(rng):
    # Reference: correlation of f1(p) with the *pooled target features* sampled at the
    # window position (pooling commutes with the dot product) — computed independently.
    with jax.enable_x64(True):
        E, D, h, w, levels, r = 2, 5, 5, 7, 3, 2
        f1 = rng.normal(size=(E, D, h, w))
        f2 = rng.normal(size=(E, D, h, w))
        coords = rng.uniform(-2.0, 8.0, size=(E, h, w, 2))
        pyr = jn.corr_pyramid(jnp.asarray(f1), jnp.asarray(f2), levels, r)
        got = np.asarray(jn.corr_lookup(pyr, jnp.asarray(coords)))
        assert got.shape == (E, levels * (2 * r + 1) ** 2, h, w)
        assert [lv.shape[-2:] for lv in pyr.levels] == [(5, 7), (3, 4), (2, 2)]
        ref = np.zeros_like(got)
        for e in range(E):
            g = f2[e]
            for lvl in range(levels):
                for y in range(h):
                    for x in range(w):
                        cx, cy = (coords[e, y, x] + 0.5) / 2**lvl - 0.5
                        for iy, dy in enumerate(range(-r, r + 1)):
                            for ix, dx in enumerate(range(-r, r + 1)):
                                ch = lvl * (2 * r + 1) ** 2 + iy * (2 * r + 1) + ix
                                ref[e, ch, y, x] = f1[e, :, y, x] @ _np_bilinear(g, cx + dx, cy + dy) / np.sqrt(D)
                g = _np_pool(g)
        np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10)


def test_shapes_odd_feature_sizes(tiny_model):
    H, W = 40, 56  # 1/8 map is 5 x 7 (odd)
    imgs = jnp.linspace(0, 1, 3 * H * W).reshape(3, H, W)
    fmap, net, inp = jn.encode(tiny_model, imgs)
    # the context enters as its share of the three gates: 3 x hidden_dim channels
    assert fmap.shape == (3, 16, 5, 7) and net.shape == (3, 16, 5, 7) and inp.shape == (3, 48, 5, 7)
    ii, jj = jnp.array([0, 0, 1]), jnp.array([1, 2, 2])
    pyr = tiny_model.corr_pyramid(fmap[ii], fmap[jj])
    c0 = jnp.broadcast_to(jn.coords_grid(5, 7), (3, 5, 7, 2))
    it = jn.run_updates(tiny_model, pyr, net[ii], inp[ii], c0, 2, ii=ii, trace=True)
    assert it.targets.shape == (2, 3, 5, 7, 2) and it.confidence.shape == (2, 3, 5, 7)
    assert it.upmask.shape == (2, 3, 576, 5, 7) and it.eta.shape == (3, 5, 7)
    assert float(it.confidence.min()) > 0 and float(it.confidence.max()) < 1 and float(it.eta.min()) > 0
    # edges 0 and 1 share source frame 0, so the aggregated damping is shared
    np.testing.assert_allclose(it.eta[0], it.eta[1], rtol=1e-6)
    assert not np.allclose(it.eta[0], it.eta[2])
    flow, conf, flow8 = jn.predict_flow(tiny_model, imgs[:2], imgs[1:], 2)
    assert flow.shape == (2, H, W, 2) and conf.shape == (2, 5, 7) and flow8.shape == (2, 5, 7, 2)
    mf, mc = jn.motion_filter_flow(tiny_model, fmap[0], fmap[1], net[0], inp[0])
    pyr1 = tiny_model.corr_pyramid(fmap[:1], fmap[1:2])
    out = tiny_model.update_step(pyr1, net[:1], inp[:1], c0[0], c0[:1])
    np.testing.assert_allclose(mf, jnp.linalg.norm(out.delta, axis=-1).mean(), rtol=1e-5)
    np.testing.assert_allclose(mc, out.confidence.mean(), rtol=1e-5)


def _textbook_gru(gru, h, x, c):
    """The ConvGRU on [h, x, c] with each gate's whole convolution (equinox's own Conv2d
    on the concatenation): the reference for the step with the context term."""
    hxc = jnp.concatenate([h, x, c])
    z, r = jax.nn.sigmoid(gru.convz(hxc)), jax.nn.sigmoid(gru.convr(hxc))
    return (1 - z) * h + z * jnp.tanh(gru.convq(jnp.concatenate([r * h, x, c])))


def test_gru_with_the_context_term_is_the_gru_on_the_concatenated_input(tiny_model, rng):
    # Reference: the textbook ConvGRU on [h, x, c] with each gate's whole convolution
    # (equinox's own Conv2d on the concatenation), against the step that adds the
    # context's share computed once by ConvGRU.context.
    gru = tiny_model.update.gru
    hd, ni, nc = 16, 16, 8
    h = jnp.asarray(rng.normal(size=(hd, 5, 7)), jnp.float32)
    x = jnp.asarray(rng.normal(size=(ni, 5, 7)), jnp.float32)
    c = jnp.asarray(rng.normal(size=(nc, 5, 7)), jnp.float32)
    ref = _textbook_gru(gru, h, x, c)
    ctx = gru.context(c)
    assert ctx.shape == (3 * hd, 5, 7)
    np.testing.assert_allclose(ctx[:hd], gru.convz(jnp.concatenate([0 * h, 0 * x, c])), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(gru(h, x, ctx), ref, rtol=1e-5, atol=1e-5)
    # and the encoder hands out exactly that term for the context features
    img = jnp.linspace(0, 1, 40 * 56).reshape(1, 40, 56)
    _, ctx_img = tiny_model.encode_context(img)
    feat = jax.nn.relu(tiny_model.cnet(img[0])[hd:])
    np.testing.assert_allclose(ctx_img[0], gru.context(feat), rtol=1e-6, atol=1e-6)


def test_the_context_term_takes_its_convolutions_out_of_every_update(tiny_model, rng):
    # XLA's cost analysis of one GRU step on E edges, the textbook one on [h, x, c]
    # against the one with the context term: the difference is the context channels'
    # share of the three gates, 2 flops per multiply-add, over the kernel taps that fall
    # inside the 5 x 7 map ('same' padding: 13 x 19 of the 15 x 21 row/column taps).
    gru = tiny_model.update.gru
    E, hd, ni, nc, h, w = 3, 16, 16, 8, 5, 7
    H, X, C = (jnp.asarray(rng.normal(size=(E, n, h, w)), jnp.float32) for n in (hd, ni, nc))

    def textbook(gru, H, X, C):
        return jax.vmap(lambda h, x, c: _textbook_gru(gru, h, x, c))(H, X, C)

    def flops(f, *args):
        cost = jax.jit(f).lower(*args).compile().cost_analysis()
        return (cost[0] if isinstance(cost, list) else cost)["flops"]

    ctx = jax.vmap(gru.context)(C)
    inside = lambda n: sum(min(k, 1) + 1 + min(n - 1 - k, 1) for k in range(n))  # noqa: E731
    taps = inside(h) * inside(w)
    assert taps == 13 * 19
    saved = flops(textbook, gru, H, X, C) - flops(lambda g, a, b, c: jax.vmap(g)(a, b, c), gru, H, X, ctx)
    assert saved == 3 * 2 * nc * hd * taps * E
    np.testing.assert_allclose(jax.vmap(gru)(H, X, ctx), textbook(gru, H, X, C), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("shape", [(44, 56), (40, 60), (4, 64)])
def test_size_not_divisible_by_8_is_an_error(tiny_model, shape):
    with pytest.raises(JaxlocError, match="not divisible by 8"):
        tiny_model.encode_features(jnp.zeros((1,) + shape))


def test_upsample_constant_and_linear_flow(rng):
    # softmax weights sum to one: a constant coarse flow upsamples to 8x itself exactly
    c = rng.normal(size=2).astype(np.float32)
    flow = jnp.broadcast_to(jnp.asarray(c), (1, 3, 4, 2))
    mask = jnp.asarray(rng.normal(size=(1, 576, 3, 4)).astype(np.float32))
    up = jn.upsample_flow(flow, mask)
    assert up.shape == (1, 24, 32, 2)
    np.testing.assert_allclose(up, np.broadcast_to(8 * c, up.shape), rtol=1e-5)
    # uniform mask averages the 3x3 neighbourhood: interior of a linear field is preserved
    lin = jnp.asarray(np.stack(np.meshgrid(np.arange(6.0), np.arange(5.0)), -1)[None].astype(np.float32))
    up = jn.upsample_flow(lin, jnp.zeros((1, 576, 5, 6)))
    np.testing.assert_allclose(up[0, 8:32, 8:40], 8 * np.repeat(np.repeat(lin[0, 1:4, 1:5], 8, 0), 8, 1), rtol=1e-5)


def test_weights_roundtrip_and_bad_files(tiny_model, tmp_path, capsys):
    p = tmp_path / "w.eqx"
    jn.save_weights(p, tiny_model, {"steps": 7})
    model, meta = jn.load_weights(p)
    assert meta["steps"] == 7 and model.cfg == TINY
    img = jnp.linspace(0, 1, 3 * 40 * 56).reshape(3, 40, 56)  # the shape test's shape: compiled once
    a = jn.encode(tiny_model, img)
    b = jn.encode(model, img)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    # truncated file
    bad = tmp_path / "bad.eqx"
    bad.write_bytes(p.read_bytes()[:500])
    (tmp_path / "bad.json").write_text(jn.metadata_path(p).read_text())
    with pytest.raises(JaxlocError) as e:
        jn.load_weights(bad)
    assert e.value.path == str(bad) and "corrupt" in e.value.problem
    # metadata for a different network
    mis = tmp_path / "mis.eqx"
    mis.write_bytes(p.read_bytes())
    meta = json.loads(jn.metadata_path(p).read_text())
    meta["net"]["hidden_dim"] = 24
    (tmp_path / "mis.json").write_text(json.dumps(meta))
    with pytest.raises(JaxlocError, match="mismatched"):
        jn.load_weights(mis)
    # the CLI names the file in one line and exits 2
    cfg = tmp_path / "t.yaml"
    cfg.write_text("steps: 1\n")
    assert main(["train", "--config", str(cfg), "--out", str(tmp_path / "run"), "--init-from", str(bad), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"jaxloc: error: {bad}:")
    with pytest.raises(JaxlocError, match="not found"):
        jn.load_weights(tmp_path / "missing.eqx")


def test_train_config_errors(tmp_path, capsys):
    cfg = tmp_path / "t.yaml"
    cfg.write_text("stepz: 1\n")
    assert main(["train", "--config", str(cfg), "--out", str(tmp_path / "r")]) == 2
    assert "unknown key" in capsys.readouterr().err
    cfg.write_text("data: {height: 100}\n")
    assert main(["train", "--config", str(cfg), "--out", str(tmp_path / "r")]) == 2
    assert "divisible by 8" in capsys.readouterr().err
    # every --set applies, repeated or several after one (a later --set does not drop an earlier one)
    cfg.write_text("steps: 1\n")
    for sets in (["--set", "data.height=100", "--set", "steps=2"], ["--set", "steps=2", "data.height=100"]):
        assert main(["train", "--config", str(cfg), "--out", str(tmp_path / "r"), *sets]) == 2
        assert "divisible by 8" in capsys.readouterr().err


def test_shipped_weights_load_with_metadata():
    path = jn.default_weights_path()
    if not path.is_file():
        pytest.skip(f"no shipped weights at {path}")
    assert path.stat().st_size <= 20e6
    model, meta = jn.load_default()
    assert model.cfg == jn.NetConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in meta["net"].items()})
    assert meta["steps"] > 0 and "jaxloc train" in meta["command"] and "seed" in meta
    assert np.isfinite(meta["metrics"]["eval_flow"]["synth_clear_epe"])


def test_widened_encoders_compute_the_same_flow_and_learn(tiny_model, rng):
    # The reference is the narrow network itself: embedding it into wider encoder stages
    # must leave every output unchanged, while the new channels still receive gradient.
    wide_cfg = jn.NetConfig(**{**TINY.__dict__, "encoder_dims": (12, 16, 20)})
    wide = jn.widen(tiny_model, jn.CorrespondenceNet(wide_cfg, jax.random.PRNGKey(9)))
    assert wide.cfg == wide_cfg and wide.fnet.blocks[1].conv2.weight.shape == (20, 20, 3, 3)
    n = lambda m: sum(x.size for x in jax.tree.leaves(eqx.filter(m, eqx.is_array)))
    assert n(wide) > n(tiny_model)
    img = jnp.asarray(rng.uniform(size=(2, 40, 56)).astype(np.float32))
    for a, b in zip(jn.encode(tiny_model, img), jn.encode(wide, img)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    fa, ca, _ = jn.predict_flow(tiny_model, img[:1], img[1:], 2)
    fb, cb, _ = jn.predict_flow(wide, img[:1], img[1:], 2)
    np.testing.assert_allclose(fa, fb, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(ca, cb, rtol=1e-4, atol=1e-5)
    # the new stage-3 channels feed the old ones through a zero block; its gradient is not zero
    loss = lambda m: jnp.sum(m.encode_features(img) ** 2)
    g = eqx.filter_grad(loss)(wide)
    assert float(jnp.abs(g.fnet.blocks[2].conv1.weight[:12, 12:]).max()) > 0
    assert float(jnp.abs(wide.fnet.blocks[2].conv1.weight[:12, 12:]).max()) == 0
    # any other change is refused with the reason
    with pytest.raises(ValueError, match="feature_dim"):
        jn.widen(tiny_model, jn.CorrespondenceNet(jn.NetConfig(**{**TINY.__dict__, "feature_dim": 32}), jax.random.PRNGKey(0)))
    with pytest.raises(ValueError, match="only grow"):
        jn.widen(tiny_model, jn.CorrespondenceNet(jn.NetConfig(**{**TINY.__dict__, "encoder_dims": (4, 8, 12)}), jax.random.PRNGKey(0)))
