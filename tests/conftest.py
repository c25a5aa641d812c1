"""Shared test fixtures: paths to ../shared/data, x64 helper, seeded RNG."""

from __future__ import annotations

import os
import pathlib

import numpy as np
import pytest

os.environ.setdefault("JAX_PLATFORMS", "cpu")

ROOT = pathlib.Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"


@pytest.fixture
def shared_data() -> pathlib.Path:
    """../shared/data, or skip (with the reason) when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="module")
def x64():
    """64-bit JAX for a whole test module (dense references at 1e-9)."""
    import jax

    with jax.enable_x64(True):
        yield


@pytest.fixture
def rng(request) -> np.random.Generator:
    """A NumPy generator seeded from the test's name (printed on failure)."""
    seed = abs(hash(request.node.nodeid)) % (2**31)
    seed = sum(map(ord, request.node.nodeid)) % (2**31)  # stable across runs (hash() is salted)
    print(f"seed={seed}")
    return np.random.default_rng(seed)
