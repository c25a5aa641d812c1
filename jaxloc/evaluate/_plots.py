"""Per-sequence figures of an evaluation.

- ``<seq>_trajectories.png``: ground truth, every method's estimate (Sim3-aligned to
  the GT, as the ATE sees it) and the route, on the ground plane x-z (m), framed on the
  drive, GRP / route-prior frames marked; below, each estimate's error along the path
  (:func:`jaxloc.viz.trajectory_figure`).
- ``<seq>_timeline.png``: per pipeline method, the frame confidence, the keyframe
  threshold and the mean flow (1/8 px) over time, the low-confidence mode shaded and
  keyframes ticked.
"""

from __future__ import annotations

import pathlib
import warnings

import numpy as np

__all__ = ["plot_sequence"]


def _aligned_xyz(gt, est) -> np.ndarray:
    """Estimate positions after the ATE's Sim3 alignment (raw positions if it fails)."""
    from jaxloc.errors import JaxlocError
    from jaxloc.metrics import ate

    try:
        return np.asarray(ate(gt, est, "sim3").est_aligned.positions)
    except JaxlocError:
        return np.asarray(est.positions)


def plot_sequence(seq_name: str, seq_path, rows: list[dict], out_dir) -> list[pathlib.Path]:
    """Write the two figures for one sequence from its result rows; returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxloc.data import Trajectory, open_sequence, read_tum
    from jaxloc.evaluate._runs import route_for_outputs
    from jaxloc.viz import Track, save_figure, trajectory_figure

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seq = open_sequence(seq_path)
    gt = Trajectory.from_matrices(seq.times, seq.poses) if seq.poses is not None else None
    loaded = route_for_outputs(seq, None)
    route_xz = None
    if loaded is not None:
        r = loaded.route
        route_xz = np.asarray(r.points)[: int(r.count)]
    g = np.asarray(gt.positions) if gt is not None else None
    tracks = []
    for r in rows:
        run_dir = pathlib.Path(r["run_dir"])
        tum = run_dir / "trajectory.tum"
        if not tum.is_file():
            continue
        est = read_tum(tum)
        xyz = _aligned_xyz(gt, est) if gt is not None and len(est.timestamps) >= 3 else np.asarray(est.positions)
        label = r["method"] + (f" {r['threshold']:g}" if r.get("threshold") is not None and _multi(rows, r["method"]) else "")
        flags = _flags(run_dir / "frames.csv", len(xyz))
        tracks.append(Track(label, xyz, *flags))
    fig = trajectory_figure(tracks, g, route_xz, f"{seq_name}: estimates Sim3-aligned to GT", error_label="position error (m, Sim3-aligned)")
    paths = [out / f"{seq_name}_trajectories.png"]
    save_figure(fig, paths[0])

    timelines = [r for r in rows if (pathlib.Path(r["run_dir"]) / "frames.csv").is_file()]
    if timelines:
        fig, axes = plt.subplots(len(timelines), 1, figsize=(9, 2.2 * len(timelines) + 0.6), sharex=True, squeeze=False)
        for ax, r in zip(axes[:, 0], timelines):
            f = np.genfromtxt(pathlib.Path(r["run_dir"]) / "frames.csv", delimiter=",", names=True)
            f = np.atleast_1d(f)
            t = f["t"]
            low = f["mode"] == 1
            if low.any():
                ax.fill_between(t, 0, 1, where=low, transform=ax.get_xaxis_transform(), color="tab:orange", alpha=0.2, label="low-confidence mode")
            ax.plot(t, f["flow"], color="0.5", lw=0.8, label="mean flow (1/8 px)")
            ax.plot(t, f["threshold"], color="tab:red", lw=1.2, label="keyframe threshold")
            kf = f["is_keyframe"] > 0
            ax.plot(t[kf], np.zeros(kf.sum()), "|", color="k", ms=8, label="keyframes")
            ax2 = ax.twinx()
            ax2.plot(t, f["confidence"], color="tab:blue", lw=1.0, label="confidence")
            ax2.set_ylabel("confidence", color="tab:blue")
            label = r["method"] + (f" (threshold {r['threshold']:g})" if r.get("threshold") is not None else "")
            ax.set_title(label, fontsize=9)
            ax.set_ylabel("px (1/8)")
            ax.legend(loc="upper left", fontsize=7, ncol=4)
        axes[-1, 0].set_xlabel("t (s)")
        fig.suptitle(f"{seq_name}: confidence, threshold, mode and keyframes")
        fig.tight_layout()
        paths.append(out / f"{seq_name}_timeline.png")
        save_figure(fig, paths[-1])
    return paths


def _flags(frames_csv: pathlib.Path, n: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(used_grp, replaced) per frame from a run's frames.csv, or Nones."""
    if not frames_csv.is_file():
        return None, None
    f = np.atleast_1d(np.genfromtxt(frames_csv, delimiter=",", names=True))
    if len(f) != n:
        return None, None
    return f["used_grp"] > 0, f["replaced"] > 0


def _multi(rows, method) -> bool:
    return sum(1 for r in rows if r["method"] == method) > 1
