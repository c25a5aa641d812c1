"""The persistent XLA compilation cache: a second run of the same config compiles nothing.

A jaxloc step is one large XLA program per config and input shape (the window BA, the
update operator unrolled ``update_iters`` times); on two CPU cores XLA compiles it in
10–50 s, more than many runs take. JAX can keep compiled executables on disk, keyed by
the lowered program, the compile options, the backend and the JAX version, so a
changed config or a changed jaxloc that lowers differently misses the cache and
compiles afresh; nothing stale is ever loaded. What a hit still costs is tracing and
lowering the step (the key is computed from the lowered program).

The cache is on for every ``jaxloc`` command that compiles, under
``$JAXLOC_CACHE_DIR/xla`` (default ``~/.cache/jaxloc/xla``), bounded in size with a file
lock, so concurrent processes (``jaxloc eval`` workers, a sweep beside a run) share it
safely. ``JAXLOC_COMPILE_CACHE=0`` turns it off; a ``JAX_COMPILATION_CACHE_DIR`` already
set in the environment wins over the default folder.
"""

from __future__ import annotations

import os
import pathlib

__all__ = ["enable_compile_cache", "default_cache_dir"]

# executables that took less than this to compile are not written: the step's
# programs take seconds, the many small helpers (a reduction, a slice) milliseconds, and
# writing those costs more file-system time than it saves
_MIN_COMPILE_S = 0.5
# 2 GiB: one config's step at 96×320 is ~5–20 MB of executable; a bound makes JAX
# evict least-recently-used entries and, with it, take a file lock around reads and writes
_MAX_BYTES = 2 << 30


def default_cache_dir() -> pathlib.Path:
    """``$JAXLOC_CACHE_DIR/xla``, or ``~/.cache/jaxloc/xla``."""
    root = os.environ.get("JAXLOC_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "jaxloc")
    return pathlib.Path(root) / "xla"


def enable_compile_cache(path: str | os.PathLike | None = None) -> pathlib.Path | None:
    """Turn JAX's persistent compilation cache on (idempotent); returns its folder, or
    None when ``JAXLOC_COMPILE_CACHE=0`` or the folder cannot be created (the cache is a
    speed-up, never a reason for a run to fail)."""
    if os.environ.get("JAXLOC_COMPILE_CACHE", "1").strip().lower() in ("0", "false", "off", "no"):
        return None
    import jax

    folder = pathlib.Path(path or os.environ.get("JAX_COMPILATION_CACHE_DIR") or default_cache_dir())
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", _MIN_COMPILE_S)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    jax.config.update("jax_compilation_cache_max_size", _MAX_BYTES)
    return folder
