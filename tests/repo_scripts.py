"""Load the repository's eval/ and train/ scripts as modules (they are not a package)."""

from __future__ import annotations

import importlib.util
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]


def load_script(rel: str):
    """The module of the script at `rel` (e.g. ``"eval/bench_pipeline.py"``), executed afresh."""
    spec = importlib.util.spec_from_file_location(pathlib.Path(rel).stem, ROOT / rel)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
