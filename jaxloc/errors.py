"""The one exception type the command line turns into a one-line error.

Every known problem with user input (a missing calibration, a corrupt image, a route
that does not start near the vehicle, ...) is raised as :class:`JaxlocError` naming the
offending file, so that ``jaxloc`` can print ``jaxloc: error: <path>: <problem>`` and exit
with code 2 instead of a traceback from deep inside.
"""

from __future__ import annotations

import os

__all__ = ["JaxlocError"]


class JaxlocError(Exception):
    """A problem with user input, tied to the file or directory it was found in.

    **Arguments:**

    - `path`: the file or directory at fault (anything `os.fspath` accepts, or a label).
    - `problem`: one line, lower case, saying what is wrong and, where it helps, what
      was expected.
    """

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = os.fspath(path)
        self.problem = " ".join(str(problem).split())  # always one line
        super().__init__(f"{self.path}: {self.problem}")
