"""Render the training clip bank of the rain-city renderer (resumable).

    .venv/bin/python train/render_bank.py runs/bank96 --clips 400 --seed 1 --height 96 --width 320

Clips are clear; training applies the weather presets per pair (jaxloc.synth.ClipBank).
"""

from __future__ import annotations

import sys

from jaxloc.cli import Parser, script
from jaxloc.synth import render_bank


@script
def main(argv: list[str] | None = None) -> None:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--clips", type=int, default=400)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--cities", type=int, default=8)
    a = ap.parse_args(argv)
    render_bank(a.out, a.clips, a.seed, a.height, a.width, a.frames, cities=a.cities)


if __name__ == "__main__":
    sys.exit(main())
