"""The compile clock and the persistent compilation cache.

The clock's reference is the wall clock: a first call of a fresh jitted function costs
its compile plus one run, a second call only the run, and the clock must read the
first's excess and nothing on the second. The cache's reference is a second process:
it must load what the first wrote (JAX's own cache-hit event) and compute the same.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import pytest

from jaxloc.compile_cache import CompileClock, default_cache_dir


def _program(n: int):
    # an unrolled chain of matmuls: ~0.5-1 s of XLA compile on one core, microseconds to run
    def f(x):
        for k in range(n):
            x = jnp.tanh(x @ x.T + k) * 0.5
        return x

    return jax.jit(f)


@pytest.fixture
def no_persistent_cache():
    # the session's persistent cache (tests/conftest.py) may hold these programs from an
    # earlier session: a hit's wall time is mostly the lookup, which JAX reports no event for
    before = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    yield
    jax.config.update("jax_enable_compilation_cache", before)


def test_the_clock_reads_compiles_not_runs(no_persistent_cache):
    f = _program(60)
    x = jnp.ones((8, 8)) * 0.1
    t = time.perf_counter()
    with CompileClock() as first:
        jax.block_until_ready(f(x))
    wall_first = time.perf_counter() - t
    t = time.perf_counter()
    with CompileClock() as second:
        jax.block_until_ready(f(x))
    wall_second = time.perf_counter() - t
    print(f"first call {wall_first:.3f} s, clock {first.seconds:.3f} s; second {wall_second:.4f} s, clock {second.seconds:.4f} s")
    assert 0.5 * (wall_first - wall_second) < first.seconds <= wall_first
    assert second.seconds == 0.0
    with CompileClock() as outer, CompileClock() as inner:  # clocks may nest
        jax.block_until_ready(_program(30)(x))
    assert outer.seconds == inner.seconds > 0.0


_CHILD = """
import json, sys
import jax, jax.numpy as jnp
from jaxloc.compile_cache import enable_compile_cache
hits = []
jax.monitoring.register_event_listener(lambda e, **kw: hits.append(e) if e == "/jax/compilation_cache/cache_hits" else None)
folder = enable_compile_cache()
def f(x):
    for k in range(40):
        x = jnp.tanh(x @ x.T + k) * 0.5
    return x
y = jax.jit(f)(jnp.ones((8, 8)) * 0.1)
print(json.dumps({"folder": str(folder), "hits": len(hits), "y": float(y.sum())}))
"""


def _child(env) -> dict:
    out = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_a_second_process_loads_what_the_first_compiled(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE") and k != "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"}
    env["JAXLOC_CACHE_DIR"] = str(tmp_path / "cache")
    a, b = _child(env), _child(env)
    assert a["folder"] == b["folder"] == str(tmp_path / "cache" / "xla")
    assert a["hits"] == 0 and b["hits"] >= 1
    assert b["y"] == a["y"]  # the loaded executable computes the same, bitwise
    assert any(p.name.endswith("-cache") for p in (tmp_path / "cache" / "xla").iterdir())
    # switched off, nothing is written or read
    off = _child(dict(env, JAXLOC_CACHE_DIR=str(tmp_path / "other"), JAXLOC_COMPILE_CACHE="0"))
    assert off["folder"] == "None" and off["hits"] == 0 and not (tmp_path / "other").exists()


def test_the_default_folder(monkeypatch, tmp_path):
    monkeypatch.setenv("JAXLOC_CACHE_DIR", str(tmp_path))
    assert default_cache_dir() == tmp_path / "xla"
    monkeypatch.delenv("JAXLOC_CACHE_DIR")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_cache_dir() == tmp_path / "home" / ".cache" / "jaxloc" / "xla"
