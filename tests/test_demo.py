"""jaxloc demo: argument errors are one line (the full demo is `make demo`, ~minutes)."""

from __future__ import annotations

from jaxloc.cli.main import main


def test_demo_bad_arguments(tmp_path, capsys):
    for argv, msg in [
        (["--frames", "5"], "--frames"),
        (["--height", "50"], "--height/--width"),
        (["--configs-dir", str(tmp_path)], "mds.yaml: method config not found"),
    ]:
        assert main(["demo", "--out", str(tmp_path / "r"), *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("jaxloc: error: ") and msg in err[0], err
    assert not (tmp_path / "r").exists()
