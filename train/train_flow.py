"""Train the correspondence network (thin wrapper; the logic is jaxloc.net.train).

    .venv/bin/python train/train_flow.py --config configs/train_small.yaml --out runs/small [--resume]

Same arguments as ``jaxloc train``.
"""

from __future__ import annotations

import sys

from jaxloc.cli.main import main

if __name__ == "__main__":
    sys.exit(main(["train", *sys.argv[1:]]))
