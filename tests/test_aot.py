"""Steps traced once per machine (jaxloc/aot.py).

References: the plain ``eqx.filter_jit`` of the same function (outputs equal bitwise,
the same pytree back), and a Python counter in the function's body (it runs only when
the function is traced), so "a second process traces nothing" is counted, not timed.
A second process is stood in for by a second wrapper with an empty in-memory table; a
real one is the `jaxloc run` of tests/test_compile_cache.py.
"""

from __future__ import annotations

import pathlib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloc import compile_cache
from jaxloc.aot import persistent_jit

TRACES: list[str] = []


class Params(eqx.Module):
    gain: jax.Array
    offset: float  # not an array: part of the program
    name: str = eqx.field(static=True)


class Out(eqx.Module):
    y: jax.Array
    total: jax.Array
    label: str = eqx.field(static=True)


def _body(p: Params, x, n: int):
    TRACES.append(p.name)
    for k in range(n):
        x = jnp.tanh(x @ x.T * p.gain + p.offset + k)
    return Out(y=x, total=x.sum(), label=p.name), None


def _callback_body(x):
    TRACES.append("callback")
    return jax.pure_callback(lambda a: np.asarray(a) * 2.0, jax.ShapeDtypeStruct(x.shape, x.dtype), x)


@pytest.fixture
def folder(tmp_path):
    before = compile_cache.aot_dir()
    compile_cache.set_aot_dir(tmp_path / "aot")
    TRACES.clear()
    yield tmp_path / "aot"
    compile_cache.set_aot_dir(before)


def _files(folder: pathlib.Path, suffix=".jaxexport"):
    return sorted(p.name for p in folder.glob(f"*{suffix}")) if folder.is_dir() else []


def _same(a: Out, b: Out):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for u, v in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))


def test_a_second_process_loads_the_program_and_computes_the_same_bits(folder):
    p = Params(gain=jnp.asarray(0.3), offset=0.1, name="a")
    x = jnp.linspace(-1.0, 1.0, 12, dtype=jnp.float32).reshape(3, 4)
    ref, _ = eqx.filter_jit(_body)(p, x, 5)
    TRACES.clear()

    first, none = persistent_jit(_body, name="body")(p, x, 5)
    assert TRACES == ["a"] and none is None  # traced once: exported, then compiled from the export
    assert len(_files(folder)) == 1
    _same(first, ref)
    assert first.label == "a"

    second, _ = persistent_jit(_body, name="body")(p, x, 5)  # a fresh process's empty table
    assert TRACES == ["a"]  # loaded from disk, not traced
    _same(second, ref)

    # new array values: the same program; a new float, static field, shape or count: a new one
    again = persistent_jit(_body, name="body")
    _same(again(Params(jnp.asarray(0.7), 0.1, "a"), x, 5)[0], eqx.filter_jit(_body)(Params(jnp.asarray(0.7), 0.1, "a"), x, 5)[0])
    cases = ((Params(jnp.asarray(0.3), 0.2, "a"), x, 5), (Params(jnp.asarray(0.3), 0.1, "b"), x, 5), (p, x[:2], 5), (p, x, 4))
    refs = [eqx.filter_jit(_body)(*args)[0] for args in cases]
    TRACES.clear()
    for args, r in zip(cases, refs):
        _same(again(*args)[0], r)
    assert len(TRACES) == 4 and len(_files(folder)) == 5  # each new signature traced once


def test_what_cannot_be_exported_or_keyed_falls_back_to_the_plain_jit(folder, monkeypatch):
    x = jnp.arange(6.0, dtype=jnp.float32)
    # a host callback has no serialisable program: marked, and the trace of the attempt compiled
    y = persistent_jit(_callback_body, name="cb")(x)
    np.testing.assert_array_equal(np.asarray(y), np.asarray(x) * 2.0)
    assert _files(folder) == [] and len(_files(folder, ".noexport")) == 1
    assert TRACES == ["callback"]
    tries = []
    monkeypatch.setattr(jax.export, "export", lambda *a, **k: tries.append(a))
    y = persistent_jit(_callback_body, name="cb")(x)  # the next process does not try again
    np.testing.assert_array_equal(np.asarray(y), np.asarray(x) * 2.0)
    assert tries == []

    # a static argument that does not pickle (a closure) has no stable key: plain jit, no file
    offset = 0.5
    p = Params(gain=jnp.asarray(0.3), offset=0.1, name="c")
    y = persistent_jit(lambda p, f, x: f(x) * p.gain, name="closure")(p, lambda v: v + offset, x)
    np.testing.assert_allclose(np.asarray(y), (np.arange(6.0) + 0.5) * 0.3, rtol=1e-6)
    assert not any("closure" in n for n in _files(folder))


def test_a_damaged_file_is_replaced_and_off_means_the_plain_jit(folder):
    p = Params(gain=jnp.asarray(0.3), offset=0.1, name="d")
    x = jnp.ones((2, 2), jnp.float32) * 0.2
    ref, _ = eqx.filter_jit(_body)(p, x, 3)
    persistent_jit(_body, name="body")(p, x, 3)
    (path,) = folder.glob("*.jaxexport")
    path.write_bytes(b"not a program")
    TRACES.clear()
    out, _ = persistent_jit(_body, name="body")(p, x, 3)
    assert TRACES == ["d"]  # traced afresh and written again
    _same(out, ref)
    assert path.stat().st_size > 100

    compile_cache.set_aot_dir(None)  # off: eqx.filter_jit, traced once per process, nothing written
    TRACES.clear()
    f = persistent_jit(_body, name="body")
    x3 = jnp.ones((3, 3), jnp.float32) * 0.2
    out, _ = f(p, x3, 3)
    f(p, x3, 3)
    assert TRACES == ["d"] and len(_files(folder)) == 1
    np.testing.assert_allclose(np.asarray(out.y), np.asarray(_body(p, x3, 3)[0].y), rtol=1e-5)
