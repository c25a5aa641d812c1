"""The trajectory figure of a run or an evaluation: the drive framed, the error along it.

Top panel: the ground plane x-z (m), framed on the driven extent (ground truth and
estimates, plus a margin) with equal axes, so a 70 m drive fills the panel even when the
route runs on for hundreds of metres (the route is clipped by the frame). Frames where
the GRP predicted the keyframe pose (``used_grp``) and where the route prior replaced a
keyframe (``replaced``) are marked on each estimate. Bottom panel (with ground truth):
each estimate's position error (m) against the distance driven along the ground truth,
with the same marks.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib

import numpy as np

__all__ = ["Track", "trajectory_figure", "save_figure", "driven_extent"]

# The frame around the drive: 8 % of its larger side on every side, at least 3 m, and
# the smaller side widened to >= 35 % of the larger so a straight drive is not a sliver.
_MARGIN, _MIN_MARGIN_M, _MIN_ASPECT = 0.08, 3.0, 0.35


@dataclasses.dataclass(frozen=True)
class Track:
    """One estimate: `label`, `xyz` (N, 3) m in the GT's world frame, and per-frame
    (N,) bool `used_grp` / `replaced` (None: not marked)."""

    label: str
    xyz: np.ndarray
    used_grp: np.ndarray | None = None
    replaced: np.ndarray | None = None


def driven_extent(xz_sets: list[np.ndarray]) -> tuple[tuple[float, float], tuple[float, float]]:
    """((x0, x1), (z0, z1)) framing all finite points of the (N, 2) ground-plane sets."""
    pts = np.concatenate([np.asarray(p, float).reshape(-1, 2) for p in xz_sets])
    pts = pts[np.isfinite(pts).all(1)]
    lo, hi = pts.min(0), pts.max(0)
    span = hi - lo
    big = max(float(span.max()), 1.0)
    pad = max(_MARGIN * big, _MIN_MARGIN_M)
    half = np.maximum(span, _MIN_ASPECT * big) / 2 + pad
    mid = (lo + hi) / 2
    return (float(mid[0] - half[0]), float(mid[0] + half[0])), (float(mid[1] - half[1]), float(mid[1] + half[1]))


def _marks(ax, x, y, track: Track, colour) -> None:
    for flags, marker, what in ((track.used_grp, "^", "GRP prediction"), (track.replaced, "X", "route prior replaced")):
        if flags is None:
            continue
        f = np.asarray(flags, bool)
        if f.any():
            ax.scatter(x[f], y[f], marker=marker, s=28, color=colour, edgecolor="k", linewidth=0.5, zorder=6, label=f"{track.label}: {what}")


def trajectory_figure(tracks: list[Track], gt_xyz: np.ndarray | None = None, route_xz: np.ndarray | None = None, title: str = "", error_label: str = "position error (m)"):
    """A matplotlib Figure (module docstring). `gt_xyz` (N, 3) m and every track's `xyz`
    share frames; `route_xz` (M, 2) m is the route on the ground plane."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = 2 if gt_xyz is not None else 1
    fig, axes = plt.subplots(panels, 1, figsize=(6.5, 8.8 if panels == 2 else 6.5), squeeze=False, gridspec_kw={"height_ratios": [3, 1.3][:panels]})
    ax = axes[0, 0]
    sets = [t.xyz[:, [0, 2]] for t in tracks] + ([gt_xyz[:, [0, 2]]] if gt_xyz is not None else [])
    (x0, x1), (z0, z1) = driven_extent(sets)
    if route_xz is not None:
        ax.plot(route_xz[:, 0], route_xz[:, 1], color="0.75", lw=4, label="route", zorder=1)
    if gt_xyz is not None:
        ax.plot(gt_xyz[:, 0], gt_xyz[:, 2], "k-", lw=1.8, label="ground truth", zorder=3)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colours = ["tab:red"] + [c for c in colours if c != "#d62728"]
    for k, t in enumerate(tracks):
        c = colours[k % len(colours)]
        ax.plot(t.xyz[:, 0], t.xyz[:, 2], "-", color=c, lw=1.2, label=t.label, zorder=4)
        _marks(ax, t.xyz[:, 0], t.xyz[:, 2], t, c)
    ax.set_xlim(x0, x1)
    ax.set_ylim(z0, z1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.legend(loc="best", fontsize=7)
    ax.set_title(title, fontsize=10)
    if gt_xyz is not None:
        ax2 = axes[1, 0]
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(gt_xyz, axis=0), axis=1))]
        for k, t in enumerate(tracks):
            c = colours[k % len(colours)]
            if len(t.xyz) != len(gt_xyz):
                continue  # an interrupted run: no frame-by-frame error
            err = np.linalg.norm(t.xyz - gt_xyz, axis=1)
            ax2.plot(s, err, "-", color=c, lw=1.2, label=t.label)
            _marks(ax2, s, err, t, c)
        ax2.set_xlabel("distance along ground truth (m)")
        ax2.set_ylabel(error_label)
        ax2.set_xlim(0, max(float(s[-1]), 1e-6))
        ax2.set_ylim(bottom=0)
        ax2.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def save_figure(fig, path: str | os.PathLike, dpi: int = 110) -> None:
    """Save a Figure as PNG atomically (temporary file, then rename) and close it."""
    import matplotlib.pyplot as plt

    path = pathlib.Path(path)
    tmp = path.with_name(".tmp-" + path.name)
    fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)
    os.replace(tmp, path)
