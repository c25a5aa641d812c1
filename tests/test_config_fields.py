"""Field roles: every method config field is declared once, with its role, and the
Params modules, the sweepable keys and the batch keys are derived from that."""

from __future__ import annotations

import dataclasses
import math
import pathlib

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

from jaxloc import grp, heuristics
from jaxloc.config import ROLES, build_params, param_field, role_fields, role_items, static_field, with_overrides
from jaxloc.evaluate import SWEEP_KEYS, parse_grid
from jaxloc.slam import FrontendConfig, FrontendParams, MethodConfig, load_method_config, static_key

ROOT = pathlib.Path(__file__).resolve().parents[1]
METHOD_YAMLS = sorted((ROOT / "configs").glob("mds*.yaml")) + sorted((ROOT / "configs" / "ablations").glob("*.yaml"))
SECTIONS = [
    (FrontendConfig, FrontendParams),
    (grp.GrpConfig, grp.GrpParams),
    (heuristics.HeuristicsConfig, heuristics.HeuristicsParams),
    (grp.RoutePriorConfig, grp.RoutePriorParams),
]


def _keys(data: dict, prefix: str = ""):
    for k, v in data.items():
        if isinstance(v, dict):
            yield from _keys(v, f"{prefix}{k}.")
        else:
            yield prefix + k


def test_the_method_yamls_are_found():
    assert {p.name for p in METHOD_YAMLS} >= {"mds.yaml", "mds_grp.yaml", "mds_grp_h.yaml", "mds_cgrp_h.yaml", "mds_classical.yaml"}


@pytest.mark.parametrize("path", METHOD_YAMLS, ids=lambda p: p.name)
def test_every_yaml_key_is_sweepable_or_declared(path):
    fields = {k: (f.metadata["role"], tp) for k, f, tp in role_fields(MethodConfig)}
    for key in _keys(yaml.safe_load(path.read_text())):
        parts = key.split(".")
        # a key inside a static section (classical.*) takes the section's role
        owner = next((".".join(parts[:n]) for n in range(len(parts), 0, -1) if ".".join(parts[:n]) in fields), None)
        assert owner is not None, f"{path.name}: {key} declares no role"
        role, tp = fields[owner]
        assert role in ROLES, f"{path.name}: {key}: {role}"
        if role == "param":
            assert tp is bool or key in SWEEP_KEYS, f"{path.name}: numeric param {key} is not sweepable"


def test_every_config_field_declares_a_role():
    for cls, _ in SECTIONS:
        for f in dataclasses.fields(cls):
            assert f.metadata.get("role") in ROLES, f"{cls.__name__}.{f.name}"
    assert {f.name for f in dataclasses.fields(grp.GrpConfig) if f.metadata["role"] == "route"} == {
        "spacing_m", "smooth_window_m", "zigzag_m", "max_points", "direction_distance_m", "max_start_distance_m",
        "swap_check_km", "polyline_precision",
    }  # fmt: skip


@pytest.mark.parametrize("cls, params_cls", SECTIONS, ids=lambda c: getattr(c, "__name__", ""))
def test_every_params_field_is_exactly_one_config_field(cls, params_cls):
    names = [f.metadata["param_name"] or f.name for f in dataclasses.fields(cls) if f.metadata["role"] == "param"]
    assert len(names) == len(set(names))
    assert sorted(names) == sorted(f.name for f in dataclasses.fields(params_cls))
    p = cls().to_params()
    assert isinstance(p, params_cls) and all(eqx.is_array(x) and x.shape == () for x in dataclasses.astuple(p))


def test_to_params_converts_as_declared():
    g = grp.GrpConfig(heading_tol_deg=2.0, max_route_jump_m=3.0, enabled=False).to_params()
    assert g.enabled.dtype == bool and not bool(g.enabled)
    np.testing.assert_allclose(float(g.heading_tol_rad), math.radians(2.0), rtol=1e-6)
    assert float(g.max_route_jump_m) == 3.0 and g.max_route_jump_m.dtype == np.float32
    h = heuristics.HeuristicsConfig(turn_angle_deg=30.0).to_params(jnp.bfloat16)
    assert h.turn_angle_rad.dtype == jnp.bfloat16 and h.use_rest.dtype == bool
    np.testing.assert_allclose(float(h.turn_angle_rad), math.radians(30.0), rtol=1e-2)


def test_sweep_keys_are_the_numeric_params():
    for key in ("grp.curvature_baseline_m", "grp.max_route_jump_m", "grp.min_dt", "frontend.cull_threshold",
                "heuristics.turn_angle_deg", "grp.heading_tol_deg", "heuristics.rest_max_gap_s"):  # fmt: skip
        assert key in SWEEP_KEYS
    assert not {"grp.enabled", "heuristics.use_rest", "frontend.buffer_size", "grp.spacing_m", "height"} & set(SWEEP_KEYS)
    assert len(SWEEP_KEYS) == len(set(SWEEP_KEYS))
    assert parse_grid(["max_route_jump_m=1,2", "min_dt=0.01"]) == [("grp.max_route_jump_m", [1.0, 2.0]), ("grp.min_dt", [0.01])]
    base = load_method_config(ROOT / "configs" / "mds_cgrp_h.yaml")
    for key in SWEEP_KEYS:  # every key is a config override that runs in the base's batch
        section, name = key.split(".")
        cfg = with_overrides(base, {key: getattr(getattr(base, section), name) * 0.5 + 0.001})
        assert static_key(cfg) == static_key(base)


def test_static_key_is_the_static_fields():
    base = MethodConfig()
    assert static_key(with_overrides(base, {"frontend.cull_threshold": 1.0, "name": "x", "grp.spacing_m": 1.0})) == static_key(base)
    for over in ({"frontend.buffer_size": 6}, {"frontend.fixed_eta": 0.01}, {"classical.block_size": 7}, {"height": 48}):
        assert static_key(with_overrides(base, over)) != static_key(base), over
    assert dict(role_items(base, "route"))["grp.spacing_m"] == 0.5


def test_the_defaults_are_the_shipped_method():
    assert MethodConfig() == load_method_config(ROOT / "configs" / "mds.yaml")


def test_build_params_and_undeclared_fields():
    class P(eqx.Module):
        a: object
        b_rad: object

    @dataclasses.dataclass(frozen=True)
    class C:
        a: bool = param_field(True)
        b_deg: float = param_field(90.0, name="b_rad", convert=math.radians)
        n: int = static_field(3)

    p = build_params(C(), P)
    assert bool(p.a) and float(p.b_rad) == pytest.approx(math.pi / 2)
    assert [k for k, _, _ in role_fields(C, "static")] == ["n"]

    @dataclasses.dataclass(frozen=True)
    class Bare:
        x: int = 1

    with pytest.raises(TypeError, match="declares no role"):
        list(role_fields(Bare))
