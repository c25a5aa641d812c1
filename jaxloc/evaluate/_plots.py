"""Per-sequence figures of an evaluation.

- ``<seq>_trajectories.png``: ground truth, every method's estimate (Sim3-aligned to
  the GT, as the ATE sees it) and the route, on the ground plane x-z (m).
- ``<seq>_timeline.png``: per pipeline method, the frame confidence, the keyframe
  threshold and the mean flow (1/8 px) over time, the low-confidence mode shaded and
  keyframes ticked.
"""

from __future__ import annotations

import os
import pathlib
import warnings

import numpy as np

__all__ = ["plot_sequence"]


def _savefig(fig, path: pathlib.Path) -> None:
    import matplotlib.pyplot as plt

    tmp = path.with_name(".tmp-" + path.name)
    fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    os.replace(tmp, path)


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
    from jaxloc.evaluate._runs import _route_for

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seq = open_sequence(seq_path)
    gt = Trajectory.from_matrices(seq.times, seq.poses) if seq.poses is not None else None
    loaded = _route_for(seq, None)
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    if loaded is not None:
        r = loaded.route
        pts = np.asarray(r.points)[: int(r.count)]
        ax.plot(pts[:, 0], pts[:, 1], color="0.75", lw=4, label="route", zorder=1)
    if gt is not None:
        g = np.asarray(gt.positions)
        ax.plot(g[:, 0], g[:, 2], "k-", lw=1.8, label="ground truth", zorder=3)
    for r in rows:
        tum = pathlib.Path(r["run_dir"]) / "trajectory.tum"
        if not tum.is_file():
            continue
        est = read_tum(tum)
        xyz = _aligned_xyz(gt, est) if gt is not None and len(est.timestamps) >= 3 else np.asarray(est.positions)
        label = r["method"] + (f" {r['threshold']:g}" if r.get("threshold") is not None and _multi(rows, r["method"]) else "")
        ax.plot(xyz[:, 0], xyz[:, 2], "-", lw=1.1, label=label, zorder=4)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"{seq_name}: estimates Sim3-aligned to GT")
    fig.tight_layout()
    paths = [out / f"{seq_name}_trajectories.png"]
    _savefig(fig, paths[0])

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
        _savefig(fig, paths[-1])
    return paths


def _multi(rows, method) -> bool:
    return sum(1 for r in rows if r["method"] == method) > 1
