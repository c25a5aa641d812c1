"""The persistent XLA compilation cache: a second run of the same config compiles nothing.

A jaxloc step is one large XLA program per config and input shape (the window BA, the
update operator unrolled ``update_iters`` times); on two CPU cores XLA compiles it in
10–50 s, more than many runs take. JAX can keep compiled executables on disk, keyed by
the lowered program, the compile options, the backend and the JAX version, so a
changed config or a changed jaxloc that lowers differently misses the cache and
compiles afresh; nothing stale is ever loaded. What a hit still costs is tracing and
lowering the step (the key is computed from the lowered program); the VO's steps are
therefore also kept traced (:func:`jaxloc.aot.persistent_jit`, in the sibling folder
``xla-aot``), so a second run loads both.

The cache is on for every ``jaxloc`` command that compiles, under
``$JAXLOC_CACHE_DIR/xla`` (default ``~/.cache/jaxloc/xla``), bounded in size with a file
lock, so concurrent processes (``jaxloc eval`` workers, a sweep beside a run) share it
safely. ``JAXLOC_COMPILE_CACHE=0`` turns it off; JAX's own ``JAX_COMPILATION_CACHE_DIR``,
``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS`` and ``JAX_COMPILATION_CACHE_MAX_SIZE``,
where set, win over the defaults here.
"""

from __future__ import annotations

import os
import pathlib
import threading

__all__ = ["enable_compile_cache", "default_cache_dir", "CompileClock", "MAX_CACHE_BYTES", "aot_dir", "set_aot_dir"]

# every executable is written, the small ones too: a run of configs/mds.yaml on
# kitti_clip compiles 2 large programs and ~90 small ones (eager array ops on the host
# side); read back, the small ones cost 3.0 s instead of 5.8 s of compiling
_MIN_COMPILE_S = 0.0
# 2 GiB: one config's step at 96×320 is ~5–20 MB of executable; a bound makes JAX
# evict least-recently-used entries and, with it, take a file lock around reads and writes
MAX_CACHE_BYTES = 2 << 30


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
    # JAX's own variables, where set, win (the test session writes only programs over
    # 0.5 s: it compiles thousands of small ones, and every write under the size bound
    # scans the folder)
    env = os.environ.get
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(env("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS") or _MIN_COMPILE_S))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", int(env("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES") or 0))
    jax.config.update("jax_compilation_cache_max_size", int(env("JAX_COMPILATION_CACHE_MAX_SIZE") or MAX_CACHE_BYTES))
    set_aot_dir(folder.with_name(folder.name + "-aot"))  # the traced steps beside their executables
    return folder


_aot_dir: pathlib.Path | None = None


def set_aot_dir(path: str | os.PathLike | None) -> None:
    """Where :func:`jaxloc.aot.persistent_jit` keeps traced programs (None: off, the
    plain ``eqx.filter_jit``). :func:`enable_compile_cache` sets it beside the XLA cache."""
    global _aot_dir
    _aot_dir = None if path is None else pathlib.Path(path)


def aot_dir() -> pathlib.Path | None:
    return _aot_dir


# JAX reports each program's tracing, lowering and backend compile (or cache load)
# through jax.monitoring; these three add up to what a first call costs beyond running
_COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)
_open: list[CompileClock] = []
_lock = threading.Lock()
_registered = False


def _listener(event: str, duration: float, **_) -> None:
    if event in _COMPILE_EVENTS:
        with _lock:
            for clock in _open:
                clock.seconds += duration


class CompileClock:
    """Seconds this process spends tracing, lowering and compiling XLA programs (or
    loading them from the cache) while the clock is open: the compile time of a run,
    measured rather than estimated from the first chunk's excess.

        with CompileClock() as clock:
            ...
        clock.seconds
    """

    def __init__(self):
        self.seconds = 0.0

    def __enter__(self) -> CompileClock:
        global _registered
        import jax

        with _lock:
            if not _registered:
                jax.monitoring.register_event_duration_secs_listener(_listener)
                _registered = True
            _open.append(self)
        return self

    def __exit__(self, *exc) -> None:
        with _lock:
            _open.remove(self)
