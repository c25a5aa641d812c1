"""Preview sheet of a synthetic sequence: clear vs weather frames, depth, and the map."""

from __future__ import annotations

import io
import os

import jax.numpy as jnp
import numpy as np

from jaxloc.io import atomic_write_bytes
from jaxloc.synth._render import DynamicBoxes, render_stereo
from jaxloc.synth._route import route_centreline

__all__ = ["write_preview"]


def write_preview(path: str | os.PathLike, sd, preset: str, frames: dict[int, tuple[np.ndarray, np.ndarray]], batch: int = 8) -> None:
    """PNG sheet: per kept frame the clear render, the ``preset`` render and the depth; the map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    ids = sorted(frames)
    idx = np.array(ids + [ids[-1]] * (batch - len(ids)))[:batch]
    boxes = sd.traffic.boxes()
    dyn = DynamicBoxes.from_numpy([boxes[i] for i in idx], sd.traffic.pose.shape[1])
    clear = render_stereo(sd.scene, sd.rig, jnp.asarray(sd.drive.xy[idx]), jnp.asarray(sd.drive.yaw[idx]),
                          sd.cfg.camera.mount_height_m, dyn, sd.light)
    clear_left = np.asarray(clear.left)
    n = len(ids)
    fig = plt.figure(figsize=(16, 2.2 * n + 6), dpi=80)
    gs = fig.add_gridspec(n + 3, 3)
    for r, i in enumerate(ids):
        left, depth = frames[i]
        for c, (img, title, cmap, vmax) in enumerate(
            [(clear_left[r], f"frame {i} clear", "gray", 1.0), (left, f"frame {i} {preset}", "gray", 1.0),
             (np.where(depth > 0, depth, np.nan), "depth (m)", "magma_r", 80.0)]
        ):
            ax = fig.add_subplot(gs[r, c])
            ax.imshow(img, cmap=cmap, vmin=0, vmax=vmax, interpolation="nearest")
            ax.set_title(title, fontsize=9)
            ax.axis("off")
    ax = fig.add_subplot(gs[n:, :])
    b = sd.city.boxes
    for poly in b.corners():
        ax.add_patch(Polygon(poly, closed=True, facecolor="0.75", edgecolor="none"))
    for pts in sd.city.edge_points:
        ax.plot(pts[:, 0], pts[:, 1], color="0.35", lw=1.0)
    route = route_centreline(sd.drive)
    ax.plot(route[:, 0], route[:, 1], "o-", color="tab:blue", ms=3, lw=1.5, label="route (centreline vertices)")
    ax.plot(sd.drive.xy[:, 0], sd.drive.xy[:, 1], color="tab:red", lw=1.5, label="driven path")
    ax.plot(*sd.drive.xy[0], "k^", ms=8, label="start")
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
