"""Typed YAML configs: defaults < YAML < command line, unknown keys and bad types are errors."""

from __future__ import annotations

import dataclasses
from typing import Literal

import pytest

from jaxloc.config import config_to_dict, dump_config, load_config, with_overrides
from jaxloc.errors import JaxlocError


@dataclasses.dataclass(frozen=True)
class Inner:
    rate: float = 0.5
    size: tuple[int, int, int] = (1, 2, 3)
    names: tuple[str, ...] = ("a",)


@dataclasses.dataclass(frozen=True)
class Outer:
    name: str = "x"
    mode: Literal["fast", "slow"] = "fast"
    steps: int = 3
    flag: bool = False
    limit: float | None = None
    inner: Inner = dataclasses.field(default_factory=Inner)


def test_yaml_then_overrides(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("steps: 7\ninner:\n  rate: 2\n  size: [4, 5, 6]\n")
    cfg = load_config(Outer, p, ["inner.rate=0.25", "mode=slow", "limit=3"])
    assert cfg.steps == 7 and cfg.mode == "slow" and cfg.limit == 3.0
    assert cfg.inner == Inner(rate=0.25, size=(4, 5, 6))
    assert isinstance(cfg.inner.rate, float)
    out = tmp_path / "resolved.yaml"
    dump_config(cfg, out)
    assert load_config(Outer, out) == cfg
    assert config_to_dict(cfg)["inner"]["size"] == [4, 5, 6]


@pytest.mark.parametrize(
    "text, words",
    [
        ("stepz: 1\n", ["unknown key", "stepz"]),
        ("inner:\n  rat: 1\n", ["inner", "rat"]),
        ("steps: 1.5\n", ["steps", "integer"]),
        ("flag: 1\n", ["flag", "true/false"]),
        ("mode: medium\n", ["mode", "medium"]),
        ("inner:\n  size: [1, 2]\n", ["inner.size", "3 values"]),
        ("[1, 2]\n", ["mapping"]),
        ("steps: [\n", ["invalid YAML"]),
    ],
)
def test_bad_config_names_the_file(tmp_path, text, words):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(JaxlocError) as e:
        load_config(Outer, p)
    assert e.value.path == str(p)
    for w in words:
        assert w in e.value.problem
    assert "\n" not in str(e.value)


def test_override_errors():
    with pytest.raises(JaxlocError, match="unknown config key"):
        with_overrides(Outer(), ["inner.nope=1"])
    with pytest.raises(JaxlocError, match="key=value"):
        with_overrides(Outer(), ["steps"])
    with pytest.raises(JaxlocError, match="not found"):
        load_config(Outer, "/nonexistent/c.yaml")
