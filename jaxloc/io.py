"""Atomic file output (results are never left half-written) and the output-folder check."""

from __future__ import annotations

import os
import pathlib
import tempfile
from collections.abc import Callable
from typing import IO

__all__ = ["atomic_write_text", "atomic_write_bytes", "atomic_writer", "check_output_dir"]


def _read_umask() -> int:
    # Read once at import, before any thread of the process can create files: setting the
    # umask to read it is process-wide.
    old = os.umask(0o022)
    os.umask(old)
    return old


# What ``open(path, "w")`` would give a new file (0o644 under the usual umask 022).
_NEW_FILE_MODE = 0o666 & ~_read_umask()


def atomic_writer(path: str | os.PathLike, write: Callable[[IO], None], mode: str = "w") -> None:
    """Call ``write(f)`` on a temporary file next to ``path``, then rename it into place.

    The file gets the permissions a plain ``open`` would give it: those of the file it
    replaces, else ``0o666`` less the umask (the temporary file starts at ``0o600``).
    """
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    try:
        perms = os.stat(path).st_mode & 0o7777
    except OSError:
        perms = _NEW_FILE_MODE
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.basename(path), dir=d)
    try:
        os.fchmod(fd, perms)
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if "b" not in mode else {})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_writer(path, lambda f: f.write(text), "w")


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    atomic_writer(path, lambda f: f.write(data), "wb")


def check_output_dir(path: str | os.PathLike, *, reuse: bool, flags: str = "--overwrite", leftovers: tuple[str, ...] = ()) -> None:
    """Raise :class:`jaxloc.errors.JaxlocError` unless ``path`` can take a run's outputs.

    Called before any computation, so that a bad ``--out`` fails in a second, not after
    the run: ``path`` (or the first of its ancestors that exists) must be a directory the
    process can create files in — probed by creating one, since ``os.access`` says yes to
    root on a read-only mount —, and, unless `reuse`, ``path`` must be empty or absent.
    Temporary files (``.tmp-*``, left by a killed process) and the names in `leftovers`
    (what an interrupted run leaves, e.g. ``trajectory.tum.partial``) do not count.
    `flags` names the options that allow reuse, for the message ("" where nothing does).
    """
    from jaxloc.errors import JaxlocError

    p = pathlib.Path(path)
    probe = p
    while not probe.exists() and not probe.is_symlink():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        what = "exists and is not a directory" if probe == p else f"{probe} is a file, not a directory"
        raise JaxlocError(p, f"{what} (the output must be a folder)")
    if not probe.exists():
        raise JaxlocError(p, "cannot be created (a dangling symbolic link)")
    if not os.access(probe, os.W_OK | os.X_OK) or not _can_create(probe):
        where = "" if probe == p else f" ({probe} is not writable)"
        raise JaxlocError(p, f"output folder is not writable{where}: permission denied or read-only file system")
    if probe == p and not reuse:
        entries = sorted(e.name for e in p.iterdir() if not e.name.startswith(".tmp-") and e.name not in leftovers)
        if entries:
            shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
            advice = f"pass {flags} to write into it" if flags else "choose another folder"
            raise JaxlocError(p, f"output folder is not empty ({len(entries)} entries: {shown}); {advice}")


def _can_create(d: pathlib.Path) -> bool:
    try:
        fd, tmp = tempfile.mkstemp(prefix=".tmp-probe-", dir=d)
    except OSError:
        return False
    os.close(fd)
    os.unlink(tmp)
    return True
