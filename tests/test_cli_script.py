"""The error contract shared by ``jaxloc`` and the scripts under eval/ and train/."""

from __future__ import annotations

import errno
import pathlib

import pytest

from jaxloc.cli import EXIT_INTERRUPTED, EXIT_USAGE, Parser, script
from jaxloc.errors import JaxlocError
from repo_scripts import load_script

ROOT = pathlib.Path(__file__).resolve().parents[1]
# every script with its own argument parser (run_suite.py and train_flow.py hand their
# arguments to `jaxloc eval` / `jaxloc train`)
SCRIPTS = sorted(
    p.relative_to(ROOT).as_posix()
    for d in ("eval", "train")
    for p in (ROOT / d).glob("*.py")
    if p.name not in ("run_suite.py", "train_flow.py")
)


def test_script_maps_each_known_failure_to_one_line_and_its_code(capsys):
    def raising(exc):
        @script
        def main(argv=None):
            raise exc

        return main

    cases = [
        (JaxlocError("a/b.yaml", "no such\nfield"), EXIT_USAGE, "jaxloc: error: a/b.yaml: no such field\n"),
        (OSError(errno.ENOSPC, "No space left on device", "runs/x/trajectory.tum"), EXIT_USAGE,
         "jaxloc: error: runs/x/trajectory.tum: no space left on device\n"),
        (KeyboardInterrupt(), EXIT_INTERRUPTED, "jaxloc: interrupted\n"),
    ]  # fmt: skip
    for exc, code, err in cases:
        assert raising(exc)([]) == code
        assert capsys.readouterr().err == err
    # an OSError that names no file is a bug, not bad input: it propagates
    with pytest.raises(OSError):
        raising(OSError("boom"))([])

    @script
    def fine(argv=None):
        return None

    assert fine([]) == 0 and fine.__name__ == "fine"


def test_parser_usage_error_is_one_line(capsys):
    p = Parser(prog="x")
    p.add_argument("--n", type=int, required=True)
    with pytest.raises(SystemExit) as e:
        p.parse_args(["--n", "three"])
    assert e.value.code == EXIT_USAGE
    assert capsys.readouterr().err == "jaxloc: error: argument --n: invalid int value: 'three'\n"


@pytest.mark.parametrize("rel", SCRIPTS)
def test_every_script_answers_bad_usage_with_one_line(rel, capsys):
    """An unknown flag to any script: one line in the project's form, exit 2 (plain
    argparse prints the usage block above the error)."""
    mod = load_script(rel)
    with pytest.raises(SystemExit) as e:
        mod.main(["--not-a-flag-of-any-script"])
    assert e.value.code == EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith("jaxloc: error: ") and err.count("\n") == 1, err
    # and its help prints (a bare % in a help string breaks argparse's formatting)
    with pytest.raises(SystemExit) as e:
        mod.main(["--help"])
    assert e.value.code == 0 and "usage:" in capsys.readouterr().out
