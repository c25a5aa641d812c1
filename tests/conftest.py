"""Shared test fixtures: paths to ../shared/data, x64 helper, seeded RNG."""

from __future__ import annotations

import os
import pathlib

import numpy as np
import pytest

from jaxloc.compile_cache import MAX_CACHE_BYTES, set_aot_dir  # imports no JAX: the variables below are set first

os.environ.setdefault("JAX_PLATFORMS", "cpu")

ROOT = pathlib.Path(__file__).resolve().parents[1]
# One persistent XLA cache for the whole session, its worker processes and the `jaxloc`
# subprocesses the tests start (set before JAX is imported, so every compile sees it):
# many test files compile the same oracle step, and each compile is 10-40 s on 2 cores.
# A cache entry is keyed by the lowered program, so a hit is the same executable.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(ROOT / ".cache" / "jax-tests"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(MAX_CACHE_BYTES))  # bounded: reads and writes take a file lock
# Most tests compile a program and run it a few times, so LLVM's optimisation of the
# generated code costs more than it saves. Without it (the HLO passes, fusion
# included, still run), measured alone on 2 cores with an empty cache:
# tests/test_ba_prior.py 125 s instead of 211, tests/test_reliability_kitti.py (two
# 51-frame KITTI runs) 163 s instead of 132; the KITTI trajectory still matches its
# fixture (tests/fixtures/kitti_clip_mds.tum, 1e-3 m). XLA:CPU's older loop emitters
# for fusions (`xla_cpu_use_fusion_emitters=false`) compile faster again: with both, on
# clean clones of the 2-core machine, the tests' seconds summed over both workers are
# 1756 instead of 2747 (tests/test_ba_prior.py 85 s instead of 176),
# and tests/test_reliability_kitti.py alone 138 s instead of 167. The emitters fuse a
# program's loops differently, so two different programs that compute the same value
# in the same order may round it differently (tests/test_ba_solve.py's step-budget test
# runs its bitwise checks in a child process without this flag).
# Benchmarks (eval/bench_*.py) and every `jaxloc` command outside the tests keep XLA's
# defaults.
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false")
SHARED_DATA = ROOT.parent / "shared" / "data"

# `make test` hands whole files to its workers (xdist `loadfile`), each taking the next file
# in collection order when it is done: the longest files first, so the run does not end
# with one worker on a long file while the others wait (longest-processing-time-first).
# Order by seconds per file in a `pytest --durations=0` run on 2 cores; files not listed
# run after these, in their usual order.
_LONGEST_FIRST = (
    "test_reliability_kitti.py", "test_route_faults.py", "test_reliability.py", "test_slam.py", "test_ba_loss.py",
    "test_eval.py", "test_ba_prior.py", "test_slam_cli.py", "test_classical.py", "test_train.py", "test_net.py",
    "test_repeats.py", "test_photo.py", "test_data_rosbag.py", "test_synth_osm.py", "test_sweep.py",
    "test_synth_sampler.py", "test_ba_solve.py", "test_grp_anticipation.py", "test_ba_reference.py",
    "test_route_online.py", "test_synth.py", "test_real_bank.py", "test_geometry.py",
)  # fmt: skip


def pytest_configure(config):
    # the traced steps kept beside the XLA cache (jaxloc/aot.py), as `jaxloc` commands
    # keep them: each worker and each `jaxloc` subprocess traces a config's step once
    set_aot_dir(pathlib.Path(os.environ["JAX_COMPILATION_CACHE_DIR"] + "-aot"))


def pytest_collection_modifyitems(session, config, items):
    rank = {name: k for k, name in enumerate(_LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: a file's tests keep their order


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
    seed = sum(map(ord, request.node.nodeid)) % (2**31)  # stable across runs (hash() is salted)
    print(f"seed={seed}")
    return np.random.default_rng(seed)


# --------------------------------------------------------------------------- a crashed worker
# Three workers have died under `make test` on the 2-core machine with no failing
# assertion: two aborted inside XLA, one while serializing an executable for the
# persistent cache (`jax/_src/compilation_cache.py`, `executable.serialize()`), one while
# compiling (`backend_compile_and_load`); one was interrupted by its own channel to the
# controller (execnet's SIGINT after its reader ended). None came back when the same
# file ran alone. xdist requeues a crashed worker's unfinished file,
# the crashed test included, on a fresh worker, but has already counted the test as
# failed; here the first crash of a test is reported as "crashed, rerun" (shown in the
# summary with the worker's message) and its rerun decides; a second crash fails.
_crashes: dict[str, int] = {}
_terminal = None


@pytest.hookimpl(trylast=True)
def pytest_sessionstart(session):
    global _terminal
    _terminal = session.config.pluginmanager.get_plugin("terminalreporter")


@pytest.hookimpl(optionalhook=True)
def pytest_handlecrashitem(crashitem, report, sched):
    from xdist.scheduler import LoadScopeScheduling  # LoadFileScheduling's base: requeues the crashed file

    _crashes[crashitem] = _crashes.get(crashitem, 0) + 1
    if _crashes[crashitem] == 1 and isinstance(sched, LoadScopeScheduling):
        report.outcome = "rerun"
        if _terminal is not None:
            _terminal.write_line(f"\n{report.longrepr}: the first crash of this test, so it runs again on a new worker", yellow=True)


def pytest_report_teststatus(report, config):
    if report.outcome == "rerun":
        return "rerun", "R", ("CRASHED, RERUN", {"yellow": True})
