"""Typed configuration: frozen dataclasses mirroring YAML files in ``configs/``.

Precedence is defaults < YAML < command line. Unknown keys are an error (a typo in a
sweep must not pass silently), values are type-checked against the dataclass
annotations, and the resolved configuration can be written back next to the outputs.

A configuration class is any (nested) frozen dataclass whose fields are ``bool``,
``int``, ``float``, ``str``, ``Literal[...]``, ``tuple[...]`` of those, ``X | None`` or
another such dataclass.

Field roles. A field declares what it is to the rest of the package in its
``dataclasses.field`` metadata (:func:`param_field`, :func:`static_field`,
:func:`route_field`, :func:`label_field`), and everything that used to list fields by
hand is derived from that one declaration:

- ``"param"``: a number the scanned step reads as an array. :func:`build_params` puts
  it into the section's equinox Params module (under the name and unit the field
  declares), so it can vary within one compiled batch and be swept.
- ``"static"``: sets a shape or the host path (buffer sizes, the source, the
  resolution): configs that differ in one run as different programs.
- ``"route"``: route preparation, run once on the host before the scan.
- ``"label"``: names the run and changes nothing that is computed.

A dataclass-valued field without a role is a section: :func:`role_fields` descends into
it and names its fields ``section.field``.
"""

from __future__ import annotations

import dataclasses
import os
import types
import typing
from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any, TypeVar

import yaml

from jaxloc.errors import JaxlocError

__all__ = [
    "load_config", "config_from_dict", "config_to_dict", "with_overrides", "dump_config", "parse_override",
    "ROLES", "param_field", "static_field", "route_field", "label_field", "field_role", "role_fields",
    "role_items", "build_params",
]  # fmt: skip

C = TypeVar("C")


def _coerce(value: Any, tp: Any, where: str, source: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, where, source)
            except JaxlocError as e:
                errors.append(e.problem)
        raise JaxlocError(source, f"{where}: {value!r} does not match {tp}")
    if origin is typing.Literal:
        if value not in args:
            raise JaxlocError(source, f"{where}: {value!r} is not one of {list(args)}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise JaxlocError(source, f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]", source) for i, v in enumerate(value))
        if len(args) != len(value):
            raise JaxlocError(source, f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{where}[{i}]", source) for i, (a, v) in enumerate(zip(args, value)))
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise JaxlocError(source, f"{where}: expected a mapping for section {tp.__name__}, got {value!r}")
        return _from_mapping(tp, value, where, source)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise JaxlocError(source, f"{where}: expected true/false, got {value!r}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise JaxlocError(source, f"{where}: expected an integer, got {value!r}")
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise JaxlocError(source, f"{where}: expected a number, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise JaxlocError(source, f"{where}: expected a string, got {value!r}")
    raise TypeError(f"unsupported config field type {tp!r} at {where}")


def _from_mapping(cls: type[C], data: Mapping[str, Any], where: str, source: str) -> C:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - names)
    if unknown:
        prefix = f"{where}: " if where else ""
        raise JaxlocError(source, f"{prefix}unknown key(s) {unknown} for {cls.__name__}; known: {sorted(names)}")
    kwargs = {}
    for k, v in data.items():
        kwargs[k] = _coerce(v, hints[k], f"{where}.{k}" if where else k, source)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise JaxlocError(source, f"{where or cls.__name__}: {e}") from None


def config_from_dict(cls: type[C], data: Mapping[str, Any] | None, source: str = "<config>") -> C:
    """Build ``cls`` from a nested mapping, validating keys and types."""
    return _from_mapping(cls, data or {}, "", source)


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """Nested plain-Python dict of a config dataclass (tuples become lists)."""

    def conv(v):
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        return v

    return conv(cfg)


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``a.b.c=value`` (value in YAML syntax) into ``("a.b.c", value)``."""
    if "=" not in text:
        raise JaxlocError("<command line>", f"override {text!r} is not of the form key=value")
    key, raw = text.split("=", 1)
    return key.strip(), yaml.safe_load(raw)


def with_overrides(cfg: C, overrides: Mapping[str, Any] | Iterable[str], source: str = "<command line>") -> C:
    """Return ``cfg`` with dotted-key overrides applied (command line beats YAML)."""
    if not isinstance(overrides, Mapping):
        overrides = dict(parse_override(o) for o in overrides)
    data = config_to_dict(cfg)
    for key, value in overrides.items():
        node = data
        parts = key.split(".")
        for p in parts[:-1]:
            if not isinstance(node.get(p), dict):
                raise JaxlocError(source, f"unknown config section {p!r} in {key!r}")
            node = node[p]
        if parts[-1] not in node:
            raise JaxlocError(source, f"unknown config key {key!r}")
        node[parts[-1]] = value
    return config_from_dict(type(cfg), data, source)


def load_config(cls: type[C], path: str | os.PathLike, overrides: Mapping[str, Any] | Iterable[str] = ()) -> C:
    """Load a YAML file into the frozen dataclass ``cls`` (defaults < YAML < overrides).

    Raises :class:`JaxlocError` naming ``path`` for a missing or unreadable file, invalid
    YAML, an unknown key or a value of the wrong type.
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            data = yaml.safe_load(f)
    except FileNotFoundError:
        raise JaxlocError(path, "config file not found") from None
    except yaml.YAMLError as e:
        raise JaxlocError(path, f"invalid YAML: {e}") from None
    except OSError as e:
        raise JaxlocError(path, f"cannot read config: {e.strerror}") from None
    if data is not None and not isinstance(data, Mapping):
        raise JaxlocError(path, "config must be a YAML mapping at the top level")
    cfg = config_from_dict(cls, data, path)
    return with_overrides(cfg, overrides) if overrides else cfg


def dump_config(cfg: Any, path: str | os.PathLike) -> None:
    """Write the resolved config as YAML (atomically)."""
    from jaxloc.io import atomic_write_text

    atomic_write_text(path, yaml.safe_dump(config_to_dict(cfg), sort_keys=False))


ROLES = ("param", "static", "route", "label")


def param_field(default: Any, *, name: str | None = None, convert: Callable[[Any], Any] | None = None) -> Any:
    """A scanned number: :func:`build_params` stores ``convert(value)`` (default: the
    value) in the Params module field `name` (default: this field's name), e.g.
    ``param_field(1.0, name="heading_tol_rad", convert=math.radians)``."""
    return dataclasses.field(default=default, metadata={"role": "param", "param_name": name, "convert": convert})


def static_field(default: Any = dataclasses.MISSING, *, default_factory: Any = dataclasses.MISSING) -> Any:
    """A shape-setting or host-side field: a different value is a different program."""
    return dataclasses.field(default=default, default_factory=default_factory, metadata={"role": "static"})


def route_field(default: Any) -> Any:
    """A route-preparation field (host side, before the scan)."""
    return dataclasses.field(default=default, metadata={"role": "route"})


def label_field(default: Any) -> Any:
    """A field that names the run and changes nothing computed."""
    return dataclasses.field(default=default, metadata={"role": "label"})


def field_role(f: dataclasses.Field) -> str | None:
    """The role a field declares (one of :data:`ROLES`), or None (a section, or undeclared)."""
    return f.metadata.get("role")


def role_fields(cls: type, role: str | None = None, prefix: str = "") -> Iterator[tuple[str, dataclasses.Field, Any]]:
    """``(dotted key, field, type)`` of every field of the config class `cls` with `role`
    (None: every field that declares one), descending into sections (dataclass-valued
    fields without a role). An undeclared non-section field is an error."""
    if role is not None and role not in ROLES:
        raise ValueError(f"unknown field role {role!r}; known: {list(ROLES)}")
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key, tp, r = prefix + f.name, hints[f.name], field_role(f)
        if r is None:
            if not (isinstance(tp, type) and dataclasses.is_dataclass(tp)):
                raise TypeError(f"config field {cls.__name__}.{f.name} declares no role (one of {list(ROLES)})")
            yield from role_fields(tp, role, key + ".")
        elif role is None or r == role:
            yield key, f, tp


def role_items(cfg: Any, role: str) -> tuple[tuple[str, Any], ...]:
    """``(dotted key, value)`` of every field of the config `cfg` with `role`, in field
    order (hashable when the values are: configs are frozen dataclasses)."""
    out = []
    for key, _, _ in role_fields(type(cfg), role):
        v = cfg
        for part in key.split("."):
            v = getattr(v, part)
        out.append((key, v))
    return tuple(out)


def build_params(cfg: Any, params_cls: type[C], dtype: Any = None) -> C:
    """The Params module of one config section: ``params_cls(**{name: array})`` over the
    section's own ``"param"`` fields (not its subsections'), each converted as it
    declares; ``bool`` fields become bool arrays, the others `dtype` (default float32)."""
    import jax.numpy as jnp

    dtype = jnp.float32 if dtype is None else dtype
    hints = typing.get_type_hints(type(cfg))
    kwargs = {}
    for f in dataclasses.fields(cfg):
        if field_role(f) != "param":
            continue
        v = getattr(cfg, f.name)
        if f.metadata["convert"] is not None:
            v = f.metadata["convert"](v)
        kwargs[f.metadata["param_name"] or f.name] = jnp.asarray(v) if hints[f.name] is bool else jnp.asarray(v, dtype)
    return params_cls(**kwargs)
