"""Flow and confidence metrics of the correspondence network.

    .venv/bin/python eval/eval_flow.py [--weights jaxloc/net/weights/small.eqx] [--quick] [--out FILE.json]

The last line printed is one JSON object:

- `synth_clear_epe`, `synth_heavy_rain_epe`: mean end-point error (px, full working
  resolution 96×320) on held-out rain-city pairs: clips of a clip sampler with a seed no
  training run uses (rendered once into ``$JAXLOC_CACHE/eval_flow_bank``), half stereo,
  half temporal (1–8 frames apart), moving vehicles on; valid (visible) pixels only.
  `proc_clear_epe`, `proc_heavy_rain_epe`: the same on procedural layered pairs.
- `middlebury_epe`: the real Motorcycle pair (../shared/data/middlebury_motorcycle) at
  half resolution, cropped to a multiple of 8: left→right flow vs (−disparity, 0) on
  pixels with a finite ground-truth disparity.
- `conf_auroc`: AUROC of the 1/8-resolution confidence for "block flow error < 1 px"
  over the held-out clear + heavy-rain city pairs (blocks at least half valid).
- `conf_clear`, `conf_heavy_rain`: mean confidence (all pixels).
- `ba_pose_clear_m`, `ba_pose_heavy_rain_m`: mean relative-translation error (m) of the
  temporal edges of held-out 4-frame windows of those clips after the network's
  iterations, each followed by differentiable BA (as trained by ``configs/train_ba.yaml``:
  3 × (update, 2 Gauss–Newton steps)), started from the training perturbation (wrong
  speed ×U(0.6, 1.4), 0.1 m, 0.01 rad); `ba_pose_start_m` is the start's error and
  `ba_speed_ratio_*` the ratio of the summed estimated to true edge lengths over all
  windows (1 = no speed bias).
- `ms_per_update`: one update iteration, one edge, 24×80 feature map, this CPU, after
  compilation (median of repeats), plus `compile_s` of that function.
"""

from __future__ import annotations

import json
import pathlib
import sys
import time

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import rankdata

from jaxloc import net as jn
from jaxloc.cli import Parser, script

ROOT = pathlib.Path(__file__).resolve().parents[1]
MIDDLEBURY = ROOT.parent / "shared" / "data" / "middlebury_motorcycle"
SEED = 20_000  # held out: training uses default_rng([seed, step]), validation 10_000


def auroc(score: np.ndarray, label: np.ndarray) -> float:
    """Area under the ROC curve (Mann–Whitney U with tie-averaged ranks)."""
    pos = label.astype(bool)
    n1, n0 = pos.sum(), (~pos).sum()
    if n1 == 0 or n0 == 0:
        return float("nan")
    r = rankdata(score)
    return float((r[pos].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


CITY_SEED = 20_000  # clip-sampler seed of the held-out city pairs (the training bank uses 1)


def city_bank(n_clips: int, height: int, width: int):
    """The held-out clip bank (rendered on first use into the cache)."""
    import os

    from jaxloc.synth import ClipBank, render_bank

    cache = pathlib.Path(os.environ.get("JAXLOC_CACHE", pathlib.Path.home() / ".cache" / "jaxloc"))
    root = cache / f"eval_flow_bank_{CITY_SEED}_{height}x{width}"
    render_bank(root, n_clips, CITY_SEED, height, width, n_frames=8, cities=4, progress=sys.stderr.isatty())
    return ClipBank(root, indices=range(n_clips))


def city_pairs(n_clips: int, height: int, width: int):
    """Draw function of held-out city pairs ``(rng, kind, preset) -> pair``."""
    bank = city_bank(n_clips, height, width)
    return lambda rng, kind, preset: bank.pair(rng, kind, preset, 8)


def ba_metrics(model, bank, n: int, chunk: int = 4) -> dict[str, float]:
    """Relative-pose error and speed ratio after the network + BA on `n` held-out
    windows per preset (the defaults of :class:`jaxloc.net.BALossConfig`)."""
    import equinox as eqx

    from jaxloc.net import Windows, ba_losses

    b = jn.BALossConfig()
    run = eqx.filter_jit(lambda model, win: ba_losses(model, win, n_frames_radius=b.radius, n_iters=b.iters, ba_iters=b.ba_iters)[1])
    out: dict[str, float] = {}
    start = []
    for k, preset in enumerate(("clear", "heavy_rain")):
        rng = np.random.default_rng([SEED, 3, k])
        ms = []
        for a in range(0, n, chunk):
            w = jn.bank_windows(bank, rng, min(chunk, n - a), b, (preset,))
            ms.append({key: float(v) for key, v in run(model, Windows(**{f: jnp.asarray(x) for f, x in w.items()})).items()})
        out[f"ba_pose_{preset}_m"] = float(np.mean([m["ba_pose_t"] for m in ms]))
        out[f"ba_speed_ratio_{preset}"] = float(np.sum([m["ba_length"] for m in ms]) / np.sum([m["ba_length_gt"] for m in ms]))
        start += [m["ba_pose_t0"] for m in ms]
    out["ba_pose_start_m"] = float(np.mean(start))
    return out


def synth_metrics(model, n: int, iters: int, height: int = 96, width: int = 320, chunk: int = 8, draw=None, prefix: str = "synth"):
    """EPE / px1 / mean confidence per preset and the confidence AUROC on `n` pairs per
    preset: `draw(rng, kind, preset)` (default: procedural pairs)."""
    out, scores, labels = {}, [], []
    if draw is None:
        draw = lambda rng, kind, preset: jn.sample_pair(rng, height, width, kind, preset)  # noqa: E731
    for preset in ("clear", "heavy_rain"):
        epes, confs = [], []
        for c0 in range(0, n, chunk):
            pairs = []
            for i in range(c0, min(n, c0 + chunk)):
                rng = np.random.default_rng([SEED, jn.PRESETS.index(preset), i])
                pairs.append(draw(rng, jn.KINDS[i % 2], preset))
            i1 = jnp.asarray(np.stack([p.image1 for p in pairs]))
            i2 = jnp.asarray(np.stack([p.image2 for p in pairs]))
            flow, conf, _ = jn.predict_flow(model, i1, i2, iters)
            gt = np.stack([p.flow for p in pairs])
            v = np.stack([p.valid for p in pairs])
            epe = np.linalg.norm(np.asarray(flow) - gt, axis=-1)
            epes.append(epe[v])
            confs.append(np.asarray(conf).ravel())
            lab, _ = jn.block_labels(jnp.asarray(epe), jnp.asarray(v))
            frac = v.reshape(len(pairs), height // 8, 8, width // 8, 8).mean((2, 4))
            keep = frac >= 0.5
            scores.append(np.asarray(conf)[keep])
            labels.append(np.asarray(lab)[keep])
        e = np.concatenate(epes)
        out[f"{prefix}_{preset}_epe"] = float(e.mean())
        out[f"{prefix}_{preset}_px1"] = float((e < 1).mean())
        out[f"{'conf' if prefix == 'synth' else prefix + '_conf'}_{preset}"] = float(np.concatenate(confs).mean())
    out["conf_auroc" if prefix == "synth" else f"{prefix}_conf_auroc"] = auroc(np.concatenate(scores), np.concatenate(labels))
    return out


def middlebury_epe(model, iters: int) -> float | None:
    if not MIDDLEBURY.is_dir():
        print(f"middlebury data not found at {MIDDLEBURY}", file=sys.stderr)
        return None
    L = cv2.imread(str(MIDDLEBURY / "motorcycle_left.png"), cv2.IMREAD_GRAYSCALE)
    R = cv2.imread(str(MIDDLEBURY / "motorcycle_right.png"), cv2.IMREAD_GRAYSCALE)
    disp = np.load(MIDDLEBURY / "motorcycle_disp.npz")["arr_0"]
    h, w = L.shape[0] // 2, L.shape[1] // 2
    L = cv2.resize(L, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    R = cv2.resize(R, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    # Subsample the disparity (no averaging across inf = invalid), scale to half-res px.
    d = 0.5 * disp[: 2 * h : 2, : 2 * w : 2]
    H8, W8 = h // 8 * 8, w // 8 * 8
    L, R, d = L[:H8, :W8], R[:H8, :W8], d[:H8, :W8]
    flow, _, _ = jn.predict_flow(model, jnp.asarray(L)[None], jnp.asarray(R)[None], iters)
    flow = np.asarray(flow[0])
    v = np.isfinite(d)
    gt = np.stack([-np.where(v, d, 0), np.zeros_like(d)], -1)
    return float(np.linalg.norm(flow - gt, axis=-1)[v].mean())


def ms_per_update(model, repeats: int) -> tuple[float, float]:
    h, w = 24, 80
    cfg = model.cfg
    key = jax.random.PRNGKey(0)
    k1, k2, k3 = jax.random.split(key, 3)
    f1 = jax.random.normal(k1, (1, cfg.feature_dim, h, w))
    f2 = jax.random.normal(k2, (1, cfg.feature_dim, h, w))
    net = jnp.tanh(jax.random.normal(k3, (1, cfg.hidden_dim, h, w)))
    ctx = jax.vmap(model.update.context)(jnp.zeros((1, cfg.context_dim, h, w)))
    pyr = model.corr_pyramid(f1, f2)
    c0 = jn.coords_grid(h, w)

    import equinox as eqx

    step = eqx.filter_jit(lambda m, p, n, i, c: m.update_step(p, n, i, c, c[None] + 0.3))
    t = time.perf_counter()
    jax.block_until_ready(step(model, pyr, net, ctx, c0))
    compile_s = time.perf_counter() - t
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(step(model, pyr, net, ctx, c0))
        ts.append(time.perf_counter() - t)
    return 1000.0 * float(np.median(ts)), compile_s


@script
def main(argv: list[str] | None = None) -> int:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default=str(jn.default_weights_path()))
    ap.add_argument("--quick", action="store_true", help="fewer pairs (16 per preset); < 1 min")
    ap.add_argument("--iters", type=int, default=None, help="update iterations (default: 2 x training iterations)")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    model, meta = jn.load_weights(args.weights)
    iters = args.iters or 2 * int(meta.get("train_config", {}).get("iters", 4))
    t0 = time.time()
    res = {"weights": str(args.weights), "steps": meta.get("steps"), "iters": iters, "quick": args.quick}
    n = 16 if args.quick else 64
    n_clips = 8 if args.quick else 32
    res.update(synth_metrics(model, n, iters, draw=city_pairs(n_clips, 96, 320)))
    res.update(ba_metrics(model, city_bank(n_clips, 96, 320), 8 if args.quick else 32))
    res.update(synth_metrics(model, n, iters, prefix="proc"))
    res["middlebury_epe"] = middlebury_epe(model, iters)
    res["ms_per_update"], res["update_compile_s"] = ms_per_update(model, 10 if args.quick else 50)
    res["device"] = str(jax.devices()[0])
    res["jax"] = jax.__version__
    res["wall_s"] = round(time.time() - t0, 1)
    line = json.dumps(res)
    if args.out:
        from jaxloc.io import atomic_write_text

        atomic_write_text(args.out, line + "\n")
    print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
