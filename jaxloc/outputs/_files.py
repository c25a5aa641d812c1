"""The files of a run folder that every method writes the same way: the per-frame
table, the accuracy metrics against the sequence's ground truth, the geo-referenced
estimate. The VO (:mod:`jaxloc.slam`), the ORB-VO baseline and evaluation all write
through here (the folder layout: docs/formats.md, "Run folder")."""

from __future__ import annotations

import json
import os

import numpy as np

from jaxloc.data import Trajectory
from jaxloc.errors import JaxlocError
from jaxloc.io import atomic_write_text

__all__ = ["FRAME_COLUMNS", "frames_csv", "trajectory_metrics", "write_geojson"]

FRAME_COLUMNS = (
    "frame", "t", "is_keyframe", "confidence", "flow", "threshold", "mode", "used_grp", "replaced",
    "culled", "forced", "bad_frame", "ba_ok", "ba_result", "n_buffer", "stalled", "prior_on", "on_route",
    "route_lateral", "held",
)  # fmt: skip


def frames_csv(index: np.ndarray, times: np.ndarray, o: dict[str, np.ndarray]) -> str:
    """``frames.csv``: one row per frame (`index`, `times`) of the step's outputs `o`
    (:data:`FRAME_COLUMNS` from the third on; floats with 6 significant digits)."""
    rows = [",".join(FRAME_COLUMNS)]
    for k in range(len(times)):
        vals = [str(int(index[k])), f"{times[k]:.6f}"]
        for c in FRAME_COLUMNS[2:]:
            v = o[c][k]
            vals.append(f"{float(v):.6g}" if np.issubdtype(np.asarray(v).dtype, np.floating) else str(int(v)))
        rows.append(",".join(vals))
    return "\n".join(rows) + "\n"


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


