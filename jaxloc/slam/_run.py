"""One method on one sequence, end to end, with every output written safely.

Used by ``jaxloc run`` and by batch evaluation. Outputs (docs/formats.md, "Run
folder"): ``trajectory.tum`` (a row per input frame), ``frames.csv`` (per-frame
record: keyframes, confidence, threshold, mode, flags), ``metrics.json``,
``trajectory.png``, ``config.yaml`` (the resolved config) and, with a route,
``trajectory.geojson``. While running, ``trajectory.tum.partial`` grows by one TUM row
per frame (one ``write`` each, fsynced at most once a second; per chunk with the scan
driver), so an interrupted run loses nothing already computed. Every file in the folder is at any
moment absent or complete, even after a SIGKILL: the partial file appears (renamed into
place) with its first rows, rows are appended whole, the final files are written to a
``.tmp-*`` file and renamed, and the partial file goes only once they all exist. A run
that fails before its first frame leaves no partial file.
"""

from __future__ import annotations

import json
import os
import pathlib
import time
import warnings
from collections.abc import Callable

import jaxlie
import jax.numpy as jnp
import numpy as np

from jaxloc.config import config_to_dict, dump_config
from jaxloc.data import SequenceWarning, Trajectory, open_sequence, write_tum
from jaxloc.errors import JaxlocError
from jaxloc.io import atomic_write_text
from jaxloc.outputs import FRAME_COLUMNS, frames_csv, trajectory_metrics, write_geojson
from jaxloc.slam._config import MethodConfig
from jaxloc.slam._driver import RunResult, fit_to_sequence, run_sequence

__all__ = ["PARTIAL_NAME", "open_for_method", "resolve_route", "sequence_route", "run_method", "write_outputs"]

PARTIAL_NAME = "trajectory.tum.partial"  # what an interrupted run leaves in its folder

def open_for_method(path, cfg: MethodConfig, **options):
    """Open a sequence at the method's working resolution for its frames
    (:meth:`MethodConfig.working_size`; loader warnings pass through)."""
    return open_sequence(path, size=cfg.working_size, multiple_of=8, **options)


def resolve_route(seq, cfg: MethodConfig, route_path=None, fallback: bool = False, start_latlon=None):
    """The aligned route for a run, or None (MDS behaviour).

    The route is `route_path`, else the sequence folder's route file, when the config
    reads one (GRP anticipation or the route prior). Without any route file such a
    config is an error, or with `fallback` a warning and MDS behaviour.
    """
    if not cfg.uses_route:
        return None
    return sequence_route(seq, cfg.grp, route_path, fallback, start_latlon)


def sequence_route(seq, grp_cfg, route_path=None, fallback: bool = False, start_latlon=None):
    """The sequence's route, prepared by `grp_cfg` (a :class:`jaxloc.grp.GrpConfig`,
    enabled or not) and aligned at the start: `start_latlon`, else the folder's
    ``meta.json`` start, else the route's first point. `route_path` overrides the
    folder's route file; without either, an error, or with `fallback` a warning and None.
    """
    from jaxloc.grp import load_route_for_sequence

    path = route_path if route_path is not None else seq.route_path
    if path is None:
        msg = "the config uses a route (GRP or route prior) but no route was given (--route) or found (route.geojson/.gpx/.json)"
        if fallback:
            warnings.warn(f"{seq.path}: {msg}; running without it (MDS behaviour)", SequenceWarning, stacklevel=2)
            return None
        raise JaxlocError(seq.path, msg)
    start = start_latlon
    if start is None and isinstance(seq.meta.get("start_latlon"), (list, tuple)):
        start = tuple(float(v) for v in seq.meta["start_latlon"])
    if start is None:
        start = jaxlie.SE3.identity()
    return load_route_for_sequence(path, start, grp_cfg, fallback=fallback)


def _tum_rows(times: np.ndarray, wxyz_xyz: np.ndarray) -> str:
    q, t = wxyz_xyz[:, :4], wxyz_xyz[:, 4:]
    return "".join(
        f"{times[k]:.6f} {t[k, 0]:.6f} {t[k, 1]:.6f} {t[k, 2]:.6f} {q[k, 1]:.9f} {q[k, 2]:.9f} {q[k, 3]:.9f} {q[k, 0]:.9f}\n"
        for k in range(len(times))
    )


def _plot(path: pathlib.Path, est: np.ndarray, gt: np.ndarray | None, route_xz: np.ndarray | None, title: str, outputs: dict) -> None:
    """trajectory.png: the drive framed, the error along it, GRP / route-prior frames marked."""
    from jaxloc.viz import Track, save_figure, trajectory_figure

    track = Track("estimate", est, used_grp=outputs.get("used_grp"), replaced=outputs.get("replaced"))
    save_figure(trajectory_figure([track], gt, route_xz, title, error_label="position error (m, unaligned)"), path)


def run_method(
    seq,
    cfg: MethodConfig,
    out_dir: str | os.PathLike,
    loaded_route=None,
    *,
    config_path: str | None = None,
    progress: Callable[[int], None] | None = None,
    pipe=None,
    viewer=None,
) -> dict:
    """Run `cfg` on `seq` (opened with :func:`open_for_method`) and write all outputs.

    `viewer`: an object with ``on_chunk(times, outputs)`` and ``on_state(state, n)``
    (e.g. :class:`jaxloc.viz.RerunLog`), fed on the host as the run goes.
    Returns the metrics dict (also written to ``metrics.json``).
    """
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    partial = out / PARTIAL_NAME
    partial.unlink(missing_ok=True)  # an earlier interrupted run's rows are not this run's
    for tmp in out.glob(".tmp-*"):  # half-written files of a killed run (atomic writes' temporaries)
        tmp.unlink(missing_ok=True)
    route = loaded_route.route if loaded_route is not None else None
    t_start = time.perf_counter()
    with _PartialTrajectory(partial) as writer:

        def on_chunk(times, o):
            writer.append(times, o)
            if viewer is not None:
                viewer.on_chunk(times, o)

        on_state = viewer.on_state if viewer is not None else None
        result: RunResult = run_sequence(seq, cfg, route, on_chunk=on_chunk, on_state=on_state, progress=progress, pipe=pipe)
    wall = time.perf_counter() - t_start
    metrics = write_outputs(seq, cfg, out, result, loaded_route, config_path=config_path, wall_s=wall)
    est = np.asarray(result.poses[:, :3, 3], np.float64)
    route_xz = None
    if loaded_route is not None:
        r = loaded_route.route
        route_xz = np.asarray(r.points)[: int(r.count)]
    title = f"{cfg.name} — {pathlib.Path(seq.path).name}"
    if "ate_m" in metrics:
        title += f"  (ATE {metrics['ate_m']:.2f} m after Sim3 alignment)"
    gt_xyz = None if seq.poses is None else np.asarray(seq.poses[:, :3, 3])
    _plot(out / "trajectory.png", est, gt_xyz, route_xz, title, result.outputs)
    partial.unlink(missing_ok=True)  # only now: until here it is the run's one trajectory
    return metrics


class _PartialTrajectory:
    """``trajectory.tum.partial``, appended per frame, complete at every moment.

    The file is created by renaming a temporary file holding the first rows into place
    (so it never exists empty), later rows are appended with one ``os.write`` each (a
    signal does not split a write of a few hundred bytes to a local file). A killed
    process loses nothing written (the kernel holds it); against a power cut the file is
    fsynced at most once a second (`fsync_s`), not per frame — an fsync can cost
    milliseconds, a frame of the oracle source takes ~17. Nothing is created
    when no frame finishes (a run that fails at its first frame leaves no file).
    """

    def __init__(self, path: pathlib.Path, fsync_s: float = 1.0):
        self.path = path
        self.fsync_s = fsync_s
        self._fd: int | None = None
        self._synced = 0.0

    def __enter__(self) -> "_PartialTrajectory":
        return self

    def append(self, times: np.ndarray, o: dict[str, np.ndarray]) -> None:
        data = _tum_rows(times, o["T_world_cam"]).encode()
        if not data:
            return
        if self._fd is None:
            tmp = self.path.with_name(".tmp-" + self.path.name)
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644)
            _write_all(fd, data)
            os.fsync(fd)
            os.replace(tmp, self.path)
            self._fd, self._synced = fd, time.monotonic()
            return
        _write_all(self._fd, data)
        if time.monotonic() - self._synced >= self.fsync_s:
            os.fsync(self._fd)
            self._synced = time.monotonic()

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.fsync(self._fd)
            os.close(self._fd)
            self._fd = None


def _write_all(fd: int, data: bytes) -> None:
    # one call for a frame's ~90-byte row; a loop only in case the kernel writes less
    while data:
        data = data[os.write(fd, data) :]


def write_outputs(
    seq, cfg, out_dir, result: RunResult, loaded_route=None, *, config_path=None, batch: int = 1, wall_s: float | None = None
) -> dict:
    """Write a finished pipeline run like ``jaxloc run`` does; returns its metrics dict.

    `batch` is the number of configs that ran as one batch (:func:`jaxloc.slam.run_batch`;
    ``ms_per_frame`` is this run's own compute, the shared frame decoding not counted).
    """
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = fit_to_sequence(cfg, seq)  # the size that ran, as run_batch ran it
    o = result.outputs
    est = Trajectory.from_matrices(result.times, result.poses)
    write_tum(out / "trajectory.tum", est)
    atomic_write_text(out / "frames.csv", frames_csv(np.arange(len(result.times)), result.times, o))
    dump_config(cfg, out / "config.yaml")
    metrics = {
        "method": cfg.name,
        "sequence": str(seq.path),
        "config": None if config_path is None else str(config_path),
        "source": cfg.source,
        "frames": int(len(result.times)),
        "keyframes": int(o["is_keyframe"].sum()),
        "ms_per_frame": result.ms_per_frame,
        "compile_s": result.compile_s,
        "batch": int(batch),
        "wall_s": wall_s,
        "failures": int((~o["ba_ok"]).sum()),
        "bad_frames": int(o["bad_frame"].sum()),
        "stalled_frames": int(o["stalled"].sum()),
        "held_frames": int(o["held"].sum()),
        "replaced": int(o["replaced"].sum()),
        "grp_predictions": int(o["used_grp"].sum()),
        "low_confidence_frames": int((o["mode"] == 1).sum()),
        "mean_confidence": float(np.mean(o["confidence"])),
        "route": loaded_route.geo.source if loaded_route is not None and cfg.uses_route else None,
        "resolved_config": config_to_dict(cfg),
    }
    metrics.update(trajectory_metrics(seq, est))
    if not write_geojson(out / "trajectory.geojson", loaded_route, np.asarray(est.positions), f"{cfg.name} estimate"):
        (out / "trajectory.geojson").unlink(missing_ok=True)  # an earlier run's (--overwrite) would not be this one's
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2, default=str) + "\n")
    return metrics
