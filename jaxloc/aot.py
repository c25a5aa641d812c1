"""Steps traced once per machine: jitted functions whose lowered program is kept on disk.

The persistent XLA cache (:mod:`jaxloc.compile_cache`) saves the backend compile, but
its key is the lowered program, so every process still traces and lowers the step
first: 4–6 s of a second ``jaxloc run`` on two cores, for a program that cannot have
changed. :func:`persistent_jit` also keeps that lowered program, serialised with
``jax.export``, under a key made of everything that determines it:

* the source of every module of the ``jaxloc`` package and the versions of the
  libraries traced into the step (jax, jaxlib, equinox, optimistix, lineax, jaxlie);
* the non-array parts of the arguments (config numbers, shapes, static fields, the
  functions they hold), pickled, and the shape and dtype of every array argument;
* the backend and ``jax_enable_x64``.

A second process with an equal key deserialises the program instead of tracing it; the
XLA cache then supplies the executable. A key that cannot be made (an argument that does
not pickle) or a program that cannot be exported (a host callback, as the classical
source's OpenCV calls) falls back to ``eqx.filter_jit`` for that signature: the cache is
a speed-up, never a reason for a run to fail or to differ. Results are bitwise those of
the plain jitted function (same program, same compiler).

On only while the persistent compilation cache is (:func:`jaxloc.compile_cache.enable_compile_cache`), in the
folder beside it (``~/.cache/jaxloc/xla-aot``), bounded to :data:`MAX_AOT_BYTES` (the
least recently used files removed). The key holds the source on disk, not the objects
in memory: code patched at run time (a monkeypatched jaxloc function inside a step)
needs ``JAXLOC_COMPILE_CACHE=0`` or ``compile_cache.set_aot_dir(None)``.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import os
import pathlib
import pickle
import threading
from collections.abc import Callable

import equinox as eqx
import jax

from jaxloc.compile_cache import aot_dir
from jaxloc.io import atomic_write_bytes

__all__ = ["persistent_jit", "MAX_AOT_BYTES"]

# a step's serialised program is 1–10 MB (the update operator unrolled, the window BA)
MAX_AOT_BYTES = 512 << 20
_LIBRARIES = ("jax", "jaxlib", "equinox", "optimistix", "lineax", "jaxlie", "jaxtyping")

_lock = threading.Lock()


@functools.cache
def _code_digest() -> str:
    """The jaxloc package's source and the traced libraries' versions, hashed once."""
    h = hashlib.sha256()
    root = pathlib.Path(__file__).resolve().parent
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    for lib in _LIBRARIES:
        try:
            h.update(f"{lib}={importlib.metadata.version(lib)}".encode())
        except importlib.metadata.PackageNotFoundError:
            h.update(f"{lib}=none".encode())
    return h.hexdigest()


class _Slot:
    """Stands for an array leaf in a pickled skeleton."""


def _aval(x) -> tuple:
    return (x.shape, x.dtype, getattr(x, "weak_type", False))


class _Persistent:
    def __init__(self, fn: Callable, name: str):
        self._fn = fn
        self._name = name
        self._jit = eqx.filter_jit(fn)
        self._calls: dict = {}  # signature -> callable(*array leaves) -> outputs, or None (fall back)
        functools.update_wrapper(self, fn)

    def __call__(self, *args):
        folder = aot_dir()
        if folder is None:
            return self._jit(*args)
        # one flatten per call (eqx.partition would walk the tree twice more): the step's
        # arguments are ~200 leaves, and this is paid on every frame
        every, tree = jax.tree.flatten(args)
        mask = tuple(map(eqx.is_array, every))
        leaves = [x for x, a in zip(every, mask) if a]
        try:
            sig = (tree, mask, tuple(x for x, a in zip(every, mask) if not a), tuple(map(_aval, leaves)))
            hash(sig)
        except TypeError:
            return self._jit(*args)
        call = self._calls.get(sig, False)
        if call is False:
            call = self._calls[sig] = self._load_or_export(folder, args, leaves)
        if call is None:
            return self._jit(*args)
        return call(leaves)

    def _key(self, args, leaves) -> str | None:
        skeleton = jax.tree.map(lambda x: _Slot() if eqx.is_array(x) else x, args)
        try:
            blob = pickle.dumps(skeleton, protocol=4)
        except Exception:  # a closure or an object that does not pickle: no stable key
            return None
        h = hashlib.sha256()
        for part in (_code_digest(), self._name, jax.default_backend(), str(jax.config.jax_enable_x64), repr([(tuple(a[0]), str(a[1]), bool(a[2])) for a in map(_aval, leaves)])):
            h.update(part.encode())
            h.update(b"\0")
        h.update(blob)
        return h.hexdigest()[:40]

    def _load_or_export(self, folder: pathlib.Path, args, leaves):
        key = self._key(args, leaves)
        if key is None:
            return None
        path = folder / f"{self._name}-{key}.jaxexport"
        refused = path.with_suffix(".noexport")
        if refused.is_file():  # a program that cannot be exported is traced once, not twice
            return None
        exported = out_skel = None
        if path.is_file():
            try:
                with open(path, "rb") as f:
                    out_skel, blob = pickle.load(f)
                exported = jax.export.deserialize(bytearray(blob))
                os.utime(path)  # recently used: kept by the size bound
            except Exception:
                exported = None
        if exported is None:
            dyn, static = eqx.partition(args, eqx.is_array)
            tree = jax.tree.structure(dyn)
            out_box = []

            def flat(*xs):
                out = self._fn(*eqx.combine(jax.tree.unflatten(tree, xs), static))
                out_dyn, out_static = eqx.partition(out, eqx.is_array)
                out_leaves, out_tree = jax.tree.flatten(out_dyn)
                out_box.append((out_tree, out_static))
                return out_leaves

            specs = [jax.ShapeDtypeStruct(x.shape, x.dtype, weak_type=bool(_aval(x)[2])) for x in leaves]
            jitted = jax.jit(flat)
            try:
                exported = jax.export.export(jitted)(*specs)
                blob = exported.serialize()
            except Exception:  # not exportable (a host callback): this process compiles the
                # trace it already has (JAX caches it on `jitted`), later ones the plain jit
                _write(refused, b"")
                run = jitted.lower(*specs).compile()
                out_skel = _skeleton(*out_box[-1])
                return lambda xs: _unflatten(out_skel, run(*xs))
            out_skel = _skeleton(*out_box[-1])
            try:
                _write(path, pickle.dumps((out_skel, blob), protocol=4))
            except Exception:  # an output that does not pickle: used here, not kept
                pass
        # compiled ahead for the exported input types: a jitted `exported.call` retraces
        # (and loads a second executable) when a leaf's weak type or placement changes
        run = jax.jit(exported.call).lower(*exported.in_avals).compile()
        return lambda xs: _unflatten(out_skel, run(*xs))


def _skeleton(out_tree, out_static):
    return eqx.combine(jax.tree.unflatten(out_tree, [_Slot()] * out_tree.num_leaves), out_static)


def _unflatten(skeleton, leaves):
    it = iter(leaves)
    return jax.tree.map(lambda s: next(it) if isinstance(s, _Slot) else s, skeleton)


def _write(path: pathlib.Path, data: bytes) -> None:
    """Atomic write, then the folder trimmed to MAX_AOT_BYTES (oldest first); a folder
    that cannot be written only costs the next process a trace."""
    try:
        with _lock:
            atomic_write_bytes(path, data)
            _trim(path)
    except OSError:
        pass


def _trim(path: pathlib.Path) -> None:
    # not another process's file in the making (jaxloc.io's temporary names start ".tmp-")
    kept = (p for p in path.parent.glob("*.jaxexport") if not p.name.startswith(".tmp-"))
    files = sorted(kept, key=lambda p: p.stat().st_mtime)
    total = sum(p.stat().st_size for p in files)
    for p in files[:-1]:
        if total <= MAX_AOT_BYTES:
            break
        total -= p.stat().st_size
        p.unlink(missing_ok=True)


def persistent_jit(fn: Callable | None = None, *, name: str | None = None):
    """``eqx.filter_jit(fn)`` whose traced program is kept on disk between processes.

    Array leaves of the arguments are the program's inputs; everything else is static,
    as with ``eqx.filter_jit``. `name` (default ``module.qualname`` of `fn`) prefixes the files.
    """
    if fn is None:
        return lambda f: persistent_jit(f, name=name)
    return _Persistent(fn, name or f"{fn.__module__}.{fn.__qualname__}")
