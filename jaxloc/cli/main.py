"""Entry point of the ``jaxloc`` command.

Each subcommand lives in its own module ``jaxloc.cli._<name>`` exposing
``add_parser(subparsers)`` and ``run(args) -> int``; this file only dispatches. Known
input problems surface as :class:`jaxloc.errors.JaxlocError` and become the one-line
``jaxloc: error: <path>: <problem>`` with exit code 2. Exit code 3: a run whose frames
mostly failed (see ``EXIT_MOSTLY_FAILED``); 130: interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from jaxloc.cli._script import Parser, script
from jaxloc.compile_cache import enable_compile_cache

# Subcommand name -> module. Order is the order of `jaxloc --help`.
_COMMANDS: dict[str, str] = {
    "info": "jaxloc.cli._info",
    "ate": "jaxloc.cli._ate",
    "gt": "jaxloc.cli._gt",
    "synth": "jaxloc.cli._synth",
    "blur": "jaxloc.cli._blur",
    "weather": "jaxloc.cli._weather",
    "train": "jaxloc.cli._train",
    "run": "jaxloc.cli._run",
    "route": "jaxloc.cli._route",
    "eval": "jaxloc.cli._eval",
    "sweep": "jaxloc.cli._sweep",
    "demo": "jaxloc.cli._demo",
}

# `jaxloc run` wrote every output but more than half of the frames failed (bad input or
# tracking lost): the trajectory is mostly the motion model's, not a localization.
EXIT_MOSTLY_FAILED = 3


def _available_commands() -> dict[str, object]:
    modules = {}
    for name, modname in _COMMANDS.items():
        try:
            modules[name] = importlib.import_module(modname)
        except ModuleNotFoundError as e:
            # Only a subcommand whose module is absent is skipped; a broken import inside
            # an existing module is a bug and must surface.
            if e.name != modname:
                raise
    return modules


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, object]]:
    parser = Parser(prog="jaxloc", description="Dense stereo visual SLAM in JAX, localized in rain.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    modules = _available_commands()
    for module in modules.values():
        module.add_parser(sub)
    return parser, modules


@script
def main(argv: Sequence[str] | None = None) -> int:
    parser, modules = build_parser()
    args = parser.parse_args(argv)
    enable_compile_cache()  # a second run of the same config loads its steps, not compiles them
    return modules[args.command].run(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
