"""`jaxloc train --config configs/train_small.yaml --out runs/NAME [--resume]`: train the correspondence network."""

from __future__ import annotations

import argparse
import shlex
import sys

from jaxloc.config import load_config

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("train", help="train the correspondence network on synthetic rain")
    p.add_argument("--config", required=True, help="training config YAML (configs/train_*.yaml)")
    p.add_argument("--out", required=True, help="run directory (checkpoints, log.jsonl, loss.png, best.eqx)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.eqx")
    p.add_argument("--init-from", default=None, help="start from these weights (.eqx) instead of random init")
    p.add_argument("--max-minutes", type=float, default=None, help="stop (after a checkpoint) after this long")
    p.add_argument("--set", action="extend", nargs="+", default=[], metavar="KEY=VALUE", help="config overrides, e.g. --set steps=100 data.batch=4 (repeatable: every --set applies)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from jaxloc.net import TrainConfig, train

    cfg = load_config(TrainConfig, args.config, args.set)
    command = "jaxloc " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv else ""
    res = train(
        cfg,
        args.out,
        resume=args.resume,
        init_from=args.init_from,
        command=command,
        progress=not args.no_progress,
        max_seconds=None if args.max_minutes is None else 60.0 * args.max_minutes,
    )
    print(f"trained to step {res['step']}; best validation at step {res['best'].get('step')}: {args.out}/best.eqx")
    return 0
