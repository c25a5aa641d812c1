"""The ``jaxloc`` command (see ``jaxloc.cli.main``) and the error contract its scripts share.

Scripts under ``eval/`` and ``train/`` build their argument parser with :class:`Parser`
and wrap their ``main(argv)`` in :func:`script`, so that bad input answers as the
command does: one line, ``jaxloc: error: <path>: <problem>``, exit code 2.
"""

from jaxloc.cli._script import EXIT_INTERRUPTED, EXIT_USAGE, Parser, script

__all__ = ["EXIT_INTERRUPTED", "EXIT_USAGE", "Parser", "script"]
