"""The error contract of every jaxloc entry point, for the command and for scripts.

``jaxloc`` and the scripts under ``eval/`` and ``train/`` answer bad input the same way:
one line on stderr, ``jaxloc: error: <path>: <problem>``, and exit code 2, never a
traceback. :class:`Parser` gives argparse's usage errors that form (argparse itself
prints the usage block and the error: two lines), and :func:`script` turns the known
failures raised while a ``main(argv) -> int`` runs into it.
"""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Callable, Sequence

from jaxloc.errors import JaxlocError

__all__ = ["EXIT_INTERRUPTED", "EXIT_USAGE", "Parser", "script"]

EXIT_USAGE = 2
# the shell's code for SIGINT (128 + 2)
EXIT_INTERRUPTED = 130


class Parser(argparse.ArgumentParser):
    """`argparse.ArgumentParser` whose usage errors are the project's one line.

    A missing or malformed argument prints ``jaxloc: error: <message>`` and exits with
    `EXIT_USAGE`; ``--help`` is unchanged.
    """

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(EXIT_USAGE, f"jaxloc: error: {message}\n")


def script(main: Callable[[Sequence[str] | None], int | None]) -> Callable[[Sequence[str] | None], int]:
    """Wrap ``main(argv) -> int | None`` so that known failures become one line and a code.

    - :class:`jaxloc.errors.JaxlocError` → ``jaxloc: error: <path>: <problem>``, `EXIT_USAGE`;
    - an `OSError` that names its file (a disk full or a folder made read-only while the
      program ran, which no check beforehand can foresee) → the same line with the file
      and the system's message, `EXIT_USAGE`; one that names no file is a bug and
      propagates;
    - `KeyboardInterrupt` → ``jaxloc: interrupted``, `EXIT_INTERRUPTED`.

    The wrapped function returns the exit code (``None`` counts as 0), so a script ends
    with ``sys.exit(main())`` and a test calls ``main([...])`` and reads the code.
    """

    @functools.wraps(main)
    def wrapped(argv: Sequence[str] | None = None) -> int:
        try:
            code = main(argv)
        except JaxlocError as e:
            print(f"jaxloc: error: {e}", file=sys.stderr)
            return EXIT_USAGE
        except OSError as e:
            if e.filename is None:
                raise
            print(f"jaxloc: error: {e.filename}: {(e.strerror or str(e)).lower()}", file=sys.stderr)
            return EXIT_USAGE
        except KeyboardInterrupt:
            print("jaxloc: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        return int(code or 0)

    return wrapped
