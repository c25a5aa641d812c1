"""Copy a run's best weights into jaxloc/net/weights/<name>.eqx with metadata and eval metrics.

    .venv/bin/python train/ship_weights.py runs/small [--name small] [--quick]
    .venv/bin/python train/ship_weights.py --metrics-only [--name small]

Runs eval/eval_flow.py on the weights and stores its JSON under ``metrics.eval_flow``
in ``<name>.json`` (next to the training config, steps, seed, the training command).
``--metrics-only`` re-evaluates the weights already shipped and rewrites only their
``metrics.eval_flow`` (the .eqx bytes stay the same, so eval fingerprints still match).
"""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys
import tempfile

from jaxloc import net as jn
from jaxloc.cli import Parser, script

ROOT = pathlib.Path(__file__).resolve().parents[1]


@script
def main(argv: list[str] | None = None) -> int:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("run", nargs="?", help="run directory with best.eqx")
    ap.add_argument("--metrics-only", action="store_true", help="re-evaluate the shipped weights, update their metrics only")
    ap.add_argument("--name", default=jn.DEFAULT_WEIGHTS)
    ap.add_argument("--quick", action="store_true", help="quick evaluation")
    ap.add_argument("--lineage", action="append", default=[], help="how the run's --init-from weights were made (repeatable, oldest first)")
    args = ap.parse_args(argv)
    if (args.run is None) != args.metrics_only:
        ap.error("give a run directory, or --metrics-only for the shipped weights")
    dest = jn.default_weights_path(args.name)
    src = dest if args.metrics_only else pathlib.Path(args.run) / "best.eqx"
    model, meta = jn.load_weights(src)
    ev = _eval_flow(src, args.quick)
    meta.pop("net", None)
    meta.pop("format", None)
    by = "python train/ship_weights.py " + " ".join(argv or sys.argv[1:])
    if args.metrics_only:
        meta.setdefault("metrics", {})["eval_flow"] = ev
        meta["metrics_by"] = by
    else:
        meta["metrics"] = {"validation": meta.get("metrics", {}), "eval_flow": ev}
        if args.lineage:
            meta["lineage"] = args.lineage
        meta["shipped_by"] = by
    jn.save_weights(dest, model, meta)
    print(f"wrote {dest} ({dest.stat().st_size / 1e6:.1f} MB) and {jn.metadata_path(dest)}")
    print(json.dumps(ev))
    return 0


def _eval_flow(weights: pathlib.Path, quick: bool) -> dict:
    with tempfile.TemporaryDirectory() as d:
        out = pathlib.Path(d) / "eval.json"
        w = weights.resolve()
        w = w.relative_to(ROOT) if w.is_relative_to(ROOT) else w  # a path that means something on another checkout
        cmd = [sys.executable, str(ROOT / "eval" / "eval_flow.py"), "--weights", str(w), "--out", str(out)]
        subprocess.run(cmd + (["--quick"] if quick else []), check=True, cwd=ROOT)
        return json.loads(out.read_text())


if __name__ == "__main__":
    sys.exit(main())
