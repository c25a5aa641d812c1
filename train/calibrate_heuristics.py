"""Calibrate the heuristics' confidence bounds to this network's confidence scale.

    .venv/bin/python train/calibrate_heuristics.py [--weights W.eqx] [--bank runs/bank96] [--pairs 96]

The paper's bounds (0.04 / 0.1) are on DROID-SLAM's confidence; jaxloc's network has its
own scale (a calibrated probability of "block EPE < 1 px"). This measures the VO's
per-frame confidence — the mean over pixels after one update from a near-correct
prediction, as in tracking — on held-out clips of the training bank (never the
evaluation sequences) per weather preset, and prints the bounds that play the paper's
roles: `confidence_high` = the 10th percentile of clear pairs (a frame matched as well
as a clear one keeps the default threshold), `confidence_low` = 0.4 × that (the paper's
0.04 / 0.1 ratio: only a collapse of the confidence enters the low-confidence mode).
The last line is one JSON object.

Measured with the shipped weights the presets barely separate on these pairs (weather
is applied per pair, one update from a near-correct start): the confidence the VO sees
drops mostly with the distance to the keyframe and where tracking is lost.
"""

from __future__ import annotations

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc import net as jn
from jaxloc.cli import Parser, script
from jaxloc.net import warm_start
from jaxloc.synth import ClipBank


@script
def main(argv: list[str] | None = None) -> None:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default=None, help="default: the shipped weights")
    ap.add_argument("--bank", default="runs/bank96")
    ap.add_argument("--val-clips", type=int, default=40, help="the bank's held-out tail (as in train_bank.yaml)")
    ap.add_argument("--pairs", type=int, default=96)
    a = ap.parse_args(argv)
    model, _ = jn.load_weights(a.weights) if a.weights else jn.load_default()
    n = len(ClipBank(a.bank).files)
    bank = ClipBank(a.bank, indices=range(n - a.val_clips, n))

    @jax.jit
    def conf_after_one(i1, i2, init8):
        fm = model.encode_features(jnp.concatenate([i1, i2]))
        net, ctx = model.encode_context(i1)
        pyr = model.corr_pyramid(fm[: i1.shape[0]], fm[i1.shape[0] :])
        h, w = fm.shape[-2:]
        c0 = jn.coords_grid(h, w)[None]
        return jn.run_updates(model, pyr, net, ctx, c0 + init8, 1).confidence[-1].mean((1, 2))

    out = {}
    for preset in ("clear", "light_rain", "heavy_rain", "night_rain"):
        rng = np.random.default_rng([77, len(preset)])
        vals = []
        for _ in range(a.pairs // 8):
            ps = [bank.pair(rng, "motion", preset, 4) for _ in range(8)]
            flow = np.stack([p.flow for p in ps])
            valid = np.stack([p.valid for p in ps])
            init = warm_start(rng, flow, valid, 1.0, (0.9, 1.1))
            c = conf_after_one(jnp.asarray(np.stack([p.image1 for p in ps])), jnp.asarray(np.stack([p.image2 for p in ps])), jnp.asarray(init))
            vals.append(np.asarray(c))
        v = np.concatenate(vals)
        out[preset] = {q: float(np.percentile(v, q)) for q in (10, 25, 50, 75)}
        print(preset, " ".join(f"p{q}={x:.3f}" for q, x in out[preset].items()))
    high = round(out["clear"][10], 3)
    res = {"confidence_high": high, "confidence_low": round(0.4 * high, 3), "percentiles": out}
    print(json.dumps(res))


if __name__ == "__main__":
    sys.exit(main())
