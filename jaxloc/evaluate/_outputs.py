"""Writing one evaluated run: the same files as ``jaxloc run`` (trajectory.tum,
frames.csv, metrics.json, config.yaml, trajectory.geojson with a geo-referenced route).

Batched runs (:mod:`jaxloc.evaluate._batched`) and the ORB-VO baseline produce their
results outside :func:`jaxloc.slam._run.run_method`, so their files are written here.
"""

from __future__ import annotations

import json
import os
import pathlib

import numpy as np

from jaxloc.config import config_to_dict, dump_config
from jaxloc.data import Trajectory, write_tum
from jaxloc.errors import JaxlocError
from jaxloc.io import atomic_write_text
from jaxloc.slam import RunResult
from jaxloc.slam._run import FRAME_COLUMNS

__all__ = ["trajectory_metrics", "write_geojson", "write_run_outputs"]


def trajectory_metrics(seq, est: Trajectory) -> dict:
    """ATE (7-DoF Sim3, and on the ground plane), SE3 ATE and RPE (m) against the
    sequence's GT; {} without GT, ``ate_error`` when the alignment is degenerate."""
    from jaxloc.metrics import ate, rpe

    if seq.poses is None or len(est.timestamps) < 3:
        return {}
    gt = Trajectory.from_matrices(seq.times, seq.poses)
    out: dict = {"gt_length_m": float(gt.path_length())}
    try:
        out["ate_m"] = ate(gt, est, "sim3").rmse
        out["ate_2d_m"] = ate(gt, est, "sim3", two_d=True).rmse
        out["ate_se3_m"] = ate(gt, est, "se3").rmse
        out["rpe_m"] = rpe(gt, est).rmse
    except JaxlocError as e:  # degenerate (a vehicle that never moved, too few poses)
        out["ate_error"] = e.problem
    return out


def write_geojson(path: str | os.PathLike, loaded_route, positions_world: np.ndarray, name: str) -> bool:
    """Estimate in lon/lat (GeoJSON LineString) via the route's geo-reference; False
    when there is none."""
    if loaded_route is None:
        return False
    latlon = loaded_route.geo.world_to_latlon(np.asarray(positions_world)[:, [0, 2]])
    geo = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"name": name, "frames": int(len(latlon))},
                "geometry": {"type": "LineString", "coordinates": [[float(lo), float(la)] for la, lo in latlon]},
            }
        ],
    }
    atomic_write_text(path, json.dumps(geo))
    return True


def _frames_csv(times: np.ndarray, o: dict[str, np.ndarray]) -> str:
    rows = [",".join(FRAME_COLUMNS)]
    for k in range(len(times)):
        vals = [str(k), f"{times[k]:.6f}"]
        for c in FRAME_COLUMNS[2:]:
            v = o[c][k]
            vals.append(f"{float(v):.6g}" if np.issubdtype(np.asarray(v).dtype, np.floating) else str(int(v)))
        rows.append(",".join(vals))
    return "\n".join(rows) + "\n"


def write_run_outputs(seq, cfg, out_dir, result: RunResult, loaded_route=None, *, config_path=None, batch: int = 1) -> dict:
    """Write a finished pipeline run like ``jaxloc run`` does; returns its metrics dict.

    `batch` is the number of configs that shared the scan (``ms_per_frame`` is the
    batch's wall time per frame divided by it, i.e. the amortised cost of one run).
    """
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    o = result.outputs
    est = Trajectory.from_matrices(result.times, result.poses)
    write_tum(out / "trajectory.tum", est)
    atomic_write_text(out / "frames.csv", _frames_csv(result.times, o))
    dump_config(cfg, out / "config.yaml")
    metrics = {
        "method": cfg.name,
        "sequence": str(seq.path),
        "config": None if config_path is None else str(config_path),
        "source": cfg.source,
        "frames": int(len(result.times)),
        "keyframes": int(o["is_keyframe"].sum()),
        "ms_per_frame": result.ms_per_frame / max(batch, 1),
        "compile_s": result.compile_s,
        "batch": int(batch),
        "failures": int((~o["ba_ok"]).sum()),
        "bad_frames": int(o["bad_frame"].sum()),
        "replaced": int(o["replaced"].sum()),
        "grp_predictions": int(o["used_grp"].sum()),
        "low_confidence_frames": int((o["mode"] == 1).sum()),
        "mean_confidence": float(np.mean(o["confidence"])),
        "route": loaded_route.geo.source if loaded_route is not None and cfg.grp.enabled else None,
        "resolved_config": config_to_dict(cfg),
    }
    metrics.update(trajectory_metrics(seq, est))
    write_geojson(out / "trajectory.geojson", loaded_route, np.asarray(est.positions), f"{cfg.name} estimate")
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2, default=str) + "\n")
    return metrics
