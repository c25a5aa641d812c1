"""Benchmark suites: a YAML file naming sequences (existing folders, or synthetic
sequences rendered on first use and cached) and the methods to evaluate on them.

    name: synthetic_rain
    configs: [configs/mds.yaml, configs/mds_cgrp_h.yaml, orb-vo]
    thresholds: [1.2, 1.8, 2.4, 3.0]
    set: []                       # KEY=VALUE overrides for every method config
    cache_dir: ""                 # default: $JAXLOC_CACHE or ~/.cache/jaxloc/sequences
    sequences:
      - {name: clear, preset: clear, frames: 1000, seed: 11}
      - {name: kitti, path: ../shared/data/kitti_clip}

Relative paths (configs, sequence paths) are tried against the working directory
first, then against the suite file's folder. A synthetic sequence is cached under a
name that hashes its whole specification, rendered into a temporary folder and renamed
when complete, so an interrupted render is never mistaken for a finished one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pathlib
import shutil
import sys
from typing import Literal

from jaxloc.config import config_to_dict, load_config
from jaxloc.errors import JaxlocError

__all__ = ["SuiteSequence", "Suite", "load_suite", "default_cache_dir", "ensure_sequence", "ensure_suite", "resolve_path"]


@dataclasses.dataclass(frozen=True)
class SuiteSequence:
    """One sequence of a suite: `path` (an existing folder) or a synthetic `preset`
    rendered with `frames`, `seed`, `height` × `width` (0 = the synth config's),
    `route_variant`, `route_source` (the route file: the drive's road centreline, or
    ``routed``: `jaxloc route` on the city's ``map.osm`` from start to goal),
    `moving_objects` and SynthConfig overrides `set`."""

    name: str = ""
    path: str = ""
    preset: str = ""
    frames: int = 0
    seed: int = 0
    height: int = 0
    width: int = 0
    route_variant: Literal["main", "alt"] = "main"
    route_source: Literal["centreline", "routed"] = "centreline"
    moving_objects: bool = True
    set: tuple[str, ...] = ()

    def __post_init__(self):
        if not self.name:
            raise ValueError("every sequence needs a name")
        if bool(self.path) == bool(self.preset):
            raise ValueError(f"sequence {self.name!r}: give exactly one of path or preset")
        if self.preset and self.frames < 2:
            raise ValueError(f"sequence {self.name!r}: frames must be >= 2 for a synthetic sequence")
        if self.seed < 0 or self.height < 0 or self.width < 0:
            raise ValueError(f"sequence {self.name!r}: seed, height and width must be >= 0")


@dataclasses.dataclass(frozen=True)
class Suite:
    """A benchmark suite file (see the module docstring)."""

    name: str = "suite"
    description: str = ""
    configs: tuple[str, ...] = ()
    thresholds: tuple[float, ...] = ()
    set: tuple[str, ...] = ()
    cache_dir: str = ""
    sequences: tuple[SuiteSequence, ...] = ()

    def __post_init__(self):
        if not self.sequences:
            raise ValueError("a suite needs at least one sequence")
        names = [s.name for s in self.sequences]
        if len(set(names)) != len(names):
            raise ValueError(f"sequence names must be unique, got {names}")


def load_suite(path: str | os.PathLike) -> tuple[Suite, pathlib.Path]:
    """Load and validate a suite file; returns (suite, its folder)."""
    p = pathlib.Path(path)
    if not p.is_file():
        raise JaxlocError(p, "no such suite file")
    return load_config(Suite, p), p.resolve().parent


def resolve_path(text: str, base: pathlib.Path) -> pathlib.Path:
    """`text` against the working directory, else against `base` (the suite's folder)."""
    p = pathlib.Path(os.path.expanduser(text))
    if p.is_absolute() or p.exists():
        return p
    q = base / p
    return q if q.exists() else p


def default_cache_dir() -> pathlib.Path:
    env = os.environ.get("JAXLOC_CACHE")
    return pathlib.Path(env) if env else pathlib.Path.home() / ".cache" / "jaxloc" / "sequences"


def _spec_hash(s: SuiteSequence) -> str:
    spec = {k: v for k, v in config_to_dict(s).items() if k not in ("name", "path")}
    if spec.get("route_source") == "centreline":  # the default: folders rendered before the field keep their names
        del spec["route_source"]
    return hashlib.sha1(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:10]


def ensure_sequence(s: SuiteSequence, base: pathlib.Path, cache_dir: pathlib.Path, source: str = "<suite>", progress: bool = False) -> pathlib.Path:
    """The folder of a suite sequence, rendering a synthetic one if it is not cached."""
    if s.path:
        p = resolve_path(s.path, base)
        if not p.exists():
            raise JaxlocError(p, f"suite sequence {s.name!r}: no such folder")
        return p
    from jaxloc.config import config_from_dict, with_overrides
    from jaxloc.synth import SynthConfig, preset_names, write_synth_sequence

    if s.preset not in preset_names():
        raise JaxlocError(source, f"sequence {s.name!r}: unknown preset {s.preset!r}; known: {list(preset_names())}")
    out = pathlib.Path(cache_dir) / f"{s.name}-{_spec_hash(s)}"
    if (out / ".complete").is_file():
        return out
    cfg = config_from_dict(SynthConfig, {}, source)
    over = list(s.set)
    if s.height:
        over.append(f"camera.height={s.height}")
    if s.width:
        over.append(f"camera.width={s.width}")
    if over:
        cfg = with_overrides(cfg, over, source)
    if not s.moving_objects:
        cfg = dataclasses.replace(cfg, traffic=dataclasses.replace(cfg.traffic, moving_objects=False))
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    print(f"jaxloc: rendering suite sequence {s.name!r} ({s.preset}, {s.frames} frames) into {out}", file=sys.stderr)
    write_synth_sequence(tmp, cfg, s.preset, s.frames, s.seed, route_variant=s.route_variant, route_source=s.route_source, progress=progress)
    (tmp / ".complete").write_text(json.dumps(config_to_dict(s)) + "\n")
    if out.exists():
        shutil.rmtree(out)
    os.replace(tmp, out)
    return out


def ensure_suite(suite: Suite, base: pathlib.Path, cache_dir=None, source: str = "<suite>", progress: bool = False) -> list[pathlib.Path]:
    """Folders of all suite sequences (rendering the missing synthetic ones)."""
    cache = pathlib.Path(cache_dir) if cache_dir else (resolve_path(suite.cache_dir, base) if suite.cache_dir else default_cache_dir())
    return [ensure_sequence(s, base, cache, source, progress) for s in suite.sequences]
