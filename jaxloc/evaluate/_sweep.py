"""Parameter sweeps: a grid over heuristic / anticipation parameters, every grid point a
config of one method, evaluated in batches that read each sequence once
(:func:`jaxloc.slam.run_batch`; each point's trajectory is the one it has alone).

Outputs: ``sweep.csv`` (one row per grid point and sequence, plus the mean over the
sequences), ``heatmap.png`` (mean ATE over the first two grid keys; the minimum over
any further keys), ``best.yaml`` (the resolved config with the lowest mean ATE, ready
for ``jaxloc run --config``) and ``summary.json``.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
import itertools
import json
import math
import os
import pathlib
import warnings
from collections.abc import Sequence

import numpy as np
import yaml

from jaxloc.config import dump_config, with_overrides
from jaxloc.errors import JaxlocError
from jaxloc.io import atomic_write_text

__all__ = ["SWEEP_KEYS", "sweep_keys", "GridPoint", "SweepTask", "parse_grid", "grid_configs", "sweep_task", "run_sweep", "write_sweep_outputs"]

_EXTRA_ALIASES = {"infeasible_angle_deg": "heuristics.turn_angle_deg", "turn_angle": "heuristics.turn_angle_deg"}


@functools.cache
def sweep_keys() -> tuple[str, ...]:
    """The keys a sweep may vary: every numeric ``"param"`` field of the method config
    (frontend, GRP and heuristics numbers the scanned step reads as arrays, so one
    compiled batch runs them all). Static and route fields would need a compile or a
    route per value; the bool switches are not numbers. Derived from the field roles
    (:mod:`jaxloc.config`); importing :mod:`jaxloc.slam` is deferred to the first call."""
    from jaxloc.config import role_fields
    from jaxloc.slam import MethodConfig

    return tuple(k for k, _, tp in role_fields(MethodConfig, "param") if tp is float)


@functools.cache
def _aliases() -> dict[str, str]:
    last: dict[str, list[str]] = {}
    for k in sweep_keys():
        last.setdefault(k.rsplit(".", 1)[1], []).append(k)
    return {name: ks[0] for name, ks in last.items() if len(ks) == 1} | _EXTRA_ALIASES


def __getattr__(name: str):
    if name == "SWEEP_KEYS":
        return sweep_keys()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclasses.dataclass(frozen=True)
class GridPoint:
    """One config of the grid: its index, the varied values (key → value) and config."""

    index: int
    values: tuple[tuple[str, float], ...]
    cfg: object


@dataclasses.dataclass(frozen=True)
class SweepTask:
    """One batch of grid points on one sequence (a Ray task, or a local step)."""

    seq_path: str
    seq_name: str
    points: tuple[GridPoint, ...]
    open_options: tuple[tuple[str, object], ...] = ()


def parse_grid(specs: Sequence[str]) -> list[tuple[str, list[float]]]:
    """``["heuristics.confidence_low=0.02,0.04", "cgrp_factor=0.3,0.5"]`` → keys and values.

    Keys are full dotted names from :func:`sweep_keys` (also ``SWEEP_KEYS``) or their
    last part where that is unique (e.g. ``cgrp_factor``); values are comma-separated
    numbers.
    """
    if not specs:
        raise JaxlocError("--grid", "no grid given (KEY=V1,V2,...)")
    out: list[tuple[str, list[float]]] = []
    for spec in specs:
        if "=" not in spec:
            raise JaxlocError("--grid", f"{spec!r} is not of the form KEY=V1,V2,...")
        key, raw = spec.split("=", 1)
        key = key.strip()
        full = key if key in sweep_keys() else _aliases().get(key)
        if full is None:
            raise JaxlocError("--grid", f"unknown grid key {key!r}; sweepable: {list(sweep_keys())}")
        try:
            values = [float(v) for v in raw.split(",") if v.strip()]
        except ValueError:
            raise JaxlocError("--grid", f"{key}: values must be numbers, got {raw!r}") from None
        if not values or not all(math.isfinite(v) for v in values):
            raise JaxlocError("--grid", f"{key}: need at least one finite value, got {raw!r}")
        if any(k == full for k, _ in out):
            raise JaxlocError("--grid", f"grid key {full!r} given twice")
        out.append((full, values))
    return out


def grid_configs(base, grid: Sequence[tuple[str, list[float]]], source: str = "--grid") -> tuple[list[GridPoint], list[tuple]]:
    """Every combination of the grid applied to `base` (a MethodConfig).

    Returns (valid points, skipped combinations with the reason), e.g. a confidence_low
    not below confidence_high is skipped, not an error.
    """
    keys = [k for k, _ in grid]
    points, skipped = [], []
    for combo in itertools.product(*[v for _, v in grid]):
        values = tuple(zip(keys, combo))
        try:
            cfg = with_overrides(base, dict(values), source)
        except JaxlocError as e:
            skipped.append((values, e.problem))
            continue
        points.append(GridPoint(len(points), values, cfg))
    if not points:
        raise JaxlocError(source, f"no valid configuration in the grid (e.g. {skipped[0][1]})")
    return points, skipped


def sweep_task(task: SweepTask) -> list[dict]:
    """Evaluate one batch of grid points on one sequence (one :func:`jaxloc.slam.run_batch`); rows of metrics."""
    from jaxloc.data import Trajectory
    from jaxloc.outputs import trajectory_metrics
    from jaxloc.slam import open_for_method, resolve_route, run_batch

    cfgs = [p.cfg for p in task.points]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seq = open_for_method(task.seq_path, cfgs[0], **dict(task.open_options))
    grp_cfg = next((c for c in cfgs if c.uses_route), None)
    loaded = resolve_route(seq, grp_cfg) if grp_cfg is not None else None
    results = run_batch(seq, cfgs, loaded.route if loaded is not None else None)
    rows = []
    for p, res in zip(task.points, results):
        m = trajectory_metrics(seq, Trajectory.from_matrices(res.times, res.poses))
        o = res.outputs
        rows.append({
            "point": p.index, **{k: v for k, v in p.values}, "sequence": task.seq_name,
            "ate_m": m.get("ate_m"), "ate_2d_m": m.get("ate_2d_m"), "rpe_m": m.get("rpe_m"),
            "keyframes": int(o["is_keyframe"].sum()), "failures": int((~o["ba_ok"]).sum()),
            "frames": int(len(res.times)), "ms_per_frame": res.ms_per_frame, "compile_s": res.compile_s,
        })  # fmt: skip
    return rows


def run_sweep(
    seq_paths: Sequence[str],
    seq_names: Sequence[str],
    points: Sequence[GridPoint],
    *,
    batch: int = 16,
    ray_address: str | None = None,
    show_progress: bool = True,
    open_options: dict | None = None,
) -> list[dict]:
    """Evaluate all grid points on all sequences; rows in (sequence, point) order."""
    import sys

    from tqdm import tqdm

    if batch < 1:
        raise JaxlocError("--batch", f"must be >= 1, got {batch}")
    opts = tuple(sorted((open_options or {}).items()))
    tasks = [
        SweepTask(str(p), n, tuple(points[a : a + batch]), opts)
        for p, n in zip(seq_paths, seq_names)
        for a in range(0, len(points), batch)
    ]
    bar = tqdm(total=len(points) * len(seq_paths), unit="config", desc="sweep", file=sys.stderr, disable=not show_progress)
    out: list[list[dict]] = [None] * len(tasks)  # type: ignore[list-item]
    if ray_address is not None:
        from jaxloc.evaluate._ray import ray_map

        it = ray_map(sweep_task, tasks, ray_address)
    else:
        it = ((i, sweep_task(t)) for i, t in enumerate(tasks))
    for i, rows in it:
        out[i] = rows
        bar.update(len(tasks[i].points))
    bar.close()
    return [r for rows in out for r in rows]


def _mean_by_point(rows: list[dict], n_seq: int) -> dict[int, float]:
    by: dict[int, list[float]] = {}
    for r in rows:
        by.setdefault(r["point"], []).append(float("nan") if r["ate_m"] is None else float(r["ate_m"]))
    # a point must have an ATE on every sequence to be ranked
    return {k: (float(np.mean(v)) if len(v) == n_seq and np.all(np.isfinite(v)) else float("nan")) for k, v in by.items()}


def _heatmap(path: pathlib.Path, grid, points, mean: dict[int, float], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    (kx, vx) = grid[0]
    ky, vy = grid[1] if len(grid) > 1 else ("", [0.0])
    Z = np.full((len(vy), len(vx)), np.nan)
    for p in points:
        d = dict(p.values)
        i = vy.index(d[ky]) if ky else 0
        j = vx.index(d[kx])
        v = mean.get(p.index, np.nan)
        if np.isfinite(v) and not (np.isfinite(Z[i, j]) and Z[i, j] <= v):
            Z[i, j] = v  # minimum over the keys beyond the first two
    fig, ax = plt.subplots(figsize=(1.2 * len(vx) + 2.5, 0.9 * len(vy) + 2.0))
    im = ax.imshow(Z, origin="lower", cmap="viridis_r", aspect="auto")
    ax.set_xticks(range(len(vx)), [f"{v:g}" for v in vx])
    ax.set_yticks(range(len(vy)), [f"{v:g}" for v in vy] if ky else [""])
    ax.set_xlabel(kx)
    ax.set_ylabel(ky)
    for i in range(Z.shape[0]):
        for j in range(Z.shape[1]):
            ax.text(j, i, "n/a" if not np.isfinite(Z[i, j]) else f"{Z[i, j]:.2f}", ha="center", va="center", color="w", fontsize=8)
    fig.colorbar(im, ax=ax, label="mean ATE (m)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    tmp = path.with_name(".tmp-" + path.name)
    fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    os.replace(tmp, path)


def write_sweep_outputs(out_dir, grid, points, skipped, rows, n_seq: int, base_name: str) -> dict:
    """sweep.csv, heatmap.png, best.yaml, summary.json; returns the summary."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    keys = [k for k, _ in grid]
    mean = _mean_by_point(rows, n_seq)
    cols = ["point", *keys, "sequence", "ate_m", "ate_2d_m", "rpe_m", "keyframes", "failures", "frames", "ms_per_frame", "compile_s"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    fmt = lambda v: "" if v is None else (f"{v:.6g}" if isinstance(v, float) else str(v))  # noqa: E731
    for r in rows:
        w.writerow([fmt(r.get(c)) for c in cols])
    for p in points:
        w.writerow([fmt(v) for v in [p.index, *dict(p.values).values(), "mean", mean.get(p.index)]] + [""] * (len(cols) - len(keys) - 3))
    atomic_write_text(out / "sweep.csv", buf.getvalue())
    ranked = sorted((v, k) for k, v in mean.items() if np.isfinite(v))
    summary = {
        "method": base_name,
        "grid": {k: v for k, v in grid},
        "points": len(points),
        "skipped": [{"values": dict(v), "reason": r} for v, r in skipped],
        "sequences": n_seq,
        "best": None,
    }
    _heatmap(out / "heatmap.png", grid, points, mean, f"{base_name}: mean ATE over {n_seq} sequence(s)")
    if ranked:
        best = points[ranked[0][1]]
        dump_config(best.cfg, out / "best.yaml")
        summary["best"] = {"point": best.index, "values": dict(best.values), "mean_ate_m": ranked[0][0]}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary
