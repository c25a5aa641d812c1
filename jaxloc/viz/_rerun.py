"""A Rerun recording of a run, logged on the host from the pipeline's outputs.

Nothing here runs inside the jitted step: :func:`jaxloc.slam.run_sequence` hands each
chunk's per-frame outputs (``on_chunk``) and the state after the chunk (``on_state``)
to :class:`RerunLog`, which logs them on the timelines ``frame`` (sequence index) and
``time`` (s since the first frame). World axes are the left camera's of frame 0
(x right, y down, z forward: ``ViewCoordinates.RDF``). The recording carries its
default layout (:func:`rerun_blueprint`), so a viewer opens it as a dashboard, not as one
tab per entity root.

Entity paths (one row per frame unless noted):

- ``world/camera`` (estimated pose) with ``world/camera/image`` (pinhole + left image);
- ``world/estimate``, ``world/ground_truth``: the trajectories up to the frame;
- ``world/route`` (static): the aligned route on the ground plane (y = 0);
- ``world/keyframes`` (per chunk): the keyframe window's poses (arrows along the optical
  axes), ``world/keyframe_depth``
  (per chunk): the newest keyframe's inverse depth back-projected, coloured by depth;
- ``plots/confidence``, ``plots/threshold``, ``plots/flow``: time series;
- ``flags/keyframe``, ``flags/used_grp``, ``flags/replaced``, ``flags/culled``,
  ``flags/low_confidence``, ``flags/ba_failed``: 0/1 series; ``events``: a text line for
  each GRP prediction and route-prior replacement.
"""

from __future__ import annotations

import os
import pathlib

import numpy as np

from jaxloc.errors import JaxlocError

__all__ = ["RerunLog", "ENTITY_PATHS", "rerun_blueprint"]

ENTITY_PATHS = (
    "world/camera", "world/camera/image", "world/estimate", "world/ground_truth", "world/route",
    "world/keyframes", "world/keyframe_depth", "plots/confidence", "plots/threshold", "plots/flow",
    "flags/keyframe", "flags/used_grp", "flags/replaced", "flags/culled", "flags/low_confidence", "flags/ba_failed", "events",
)  # fmt: skip
_SERIES = (
    ("plots/confidence", (40, 170, 110), "confidence"),
    ("plots/flow", (60, 120, 220), "mean flow"),
    ("plots/threshold", (230, 140, 20), "keyframe threshold"),
    ("flags/keyframe", (120, 120, 120), "keyframe"),
    ("flags/used_grp", (40, 170, 220), "GRP prediction"),
    ("flags/replaced", (230, 60, 60), "turn replaced"),
    ("flags/culled", (170, 110, 220), "culled"),
    ("flags/low_confidence", (230, 190, 30), "low-confidence mode"),
    ("flags/ba_failed", (200, 0, 0), "BA failed"),
)
_FLAGS = {"keyframe": "is_keyframe", "used_grp": "used_grp", "replaced": "replaced", "culled": "culled"}
# Trajectory strips are re-logged whole each frame; past this many frames only every
# k-th frame is (a 4000-frame drive would otherwise log 4000²/2 points, ~100 MB).
_STRIP_FRAMES = 500
# Depth points farther than this (m) are dropped: at 1/8 resolution a far pixel's depth
# is a guess, and a few stray points at 1 km flatten the view.
_MAX_DEPTH_M = 80.0


def rerun_blueprint():
    """The layout a jaxloc recording opens with: the world in 3-D beside the left image,
    the confidence, the flow against its keyframe threshold, the 0/1 flags and the events.

    Without it the viewer's heuristic puts every entity root in its own tab and plots
    the 0.02-0.1 confidence on the same axis as the 1.8-2.4 px threshold, a flat line.
    """
    _rr()
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="world: estimate (red), ground truth (white), route (grey), window (blue), depth"),
            rrb.Vertical(
                rrb.Spatial2DView(origin="world/camera/image", name="left image"),
                rrb.TimeSeriesView(origin="plots", contents="plots/confidence", name="confidence"),
                rrb.TimeSeriesView(origin="plots", contents=["plots/flow", "plots/threshold"], name="flow vs keyframe threshold (px)"),
                rrb.TimeSeriesView(origin="flags", name="flags (0/1)"),
                rrb.TextLogView(origin="events", name="events"),
                row_shares=[3, 2, 2, 2, 1],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def _rr():
    try:
        import rerun as rr
    except ModuleNotFoundError:
        raise JaxlocError("--rerun", "logging to Rerun needs rerun-sdk: pip install 'jaxloc[viz]'") from None
    return rr


class RerunLog:
    """Log a run to an ``.rrd`` file (`path`) and/or a spawned viewer (`spawn`).

    **Arguments:** `seq` (the run's :class:`jaxloc.data.StereoSequence`, read again on
    the host for the images), `route_xz` (M, 2) m or None, `name` (the recording's name).
    Call :meth:`on_chunk` / :meth:`on_state` from the run, then :meth:`close`. The file
    grows as ``FILE.rrd.partial`` and is renamed to `path` by :meth:`close`.
    """

    def __init__(self, seq, *, path: str | os.PathLike | None = None, spawn: bool = False, route_xz=None, name: str = "jaxloc run"):
        rr = _rr()
        self.rr, self.seq = rr, seq
        self.rec = rr.RecordingStream("jaxloc")
        sinks = []
        self.path = None if path is None else pathlib.Path(path)
        if self.path is not None:
            # streamed to FILE.rrd.partial while the run goes, renamed by close()
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._partial = self.path.with_name(self.path.name + ".partial")
            sinks.append(rr.FileSink(os.fspath(self._partial)))
        if spawn:
            try:
                rr.spawn(connect=False)  # start a viewer; the gRPC sink below connects to it
            except Exception as e:  # no display, no viewer binary: say so in one line
                raise JaxlocError("--rerun-spawn", f"cannot start the Rerun viewer: {type(e).__name__}: {e}") from None
            sinks.append(rr.GrpcSink())
        if not sinks:
            raise ValueError("give an .rrd path, spawn=True, or both")
        self.rec.set_sinks(*sinks, default_blueprint=rerun_blueprint())
        self.rec.send_recording_name(name)
        self._n = 0
        self._est: list[np.ndarray] = []
        self.t0 = float(seq.times[0])
        self.gt = None if seq.poses is None else np.asarray(seq.poses[:, :3, 3], np.float64)
        self.rig8 = seq.rig.downsampled(8)
        self.every = max(1, -(-len(seq) // _STRIP_FRAMES))
        self._static(route_xz)

    def _log(self, *args, **kw):
        self.rec.log(*args, **kw)

    def _time(self, k: int) -> None:
        self.rec.set_time("frame", sequence=int(k))
        self.rec.set_time("time", duration=float(self.seq.times[k] - self.t0))

    def _static(self, route_xz) -> None:
        rr = self.rr
        self._log("world", rr.ViewCoordinates.RDF, static=True)
        cam = self.seq.rig.cam
        fx, fy, cx, cy = (float(np.asarray(v)) for v in (cam.fx, cam.fy, cam.cx, cam.cy))
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        self._log("world/camera/image", rr.Pinhole(image_from_camera=K, resolution=[self.seq.width, self.seq.height]), static=True)
        # series styles: without them the viewer gives flow and threshold one colour
        for path, colour, label in _SERIES:
            self._log(path, rr.SeriesLines(colors=[colour], names=[label]), static=True)
        if route_xz is not None:
            r = np.asarray(route_xz, np.float64)
            self._log("world/route", rr.LineStrips3D([np.stack([r[:, 0], np.zeros(len(r)), r[:, 1]], 1)], colors=[[90, 90, 90]], radii=[0.3]), static=True)

    def on_chunk(self, times: np.ndarray, o: dict[str, np.ndarray]) -> None:
        """Log a chunk's frames (the ``on_chunk`` callback of ``run_sequence``)."""
        import jaxlie
        import jax.numpy as jnp

        rr = self.rr
        T = np.asarray(jaxlie.SE3(jnp.asarray(o["T_world_cam"])).as_matrix(), np.float64)
        for j in range(len(times)):
            k = self._n
            self._time(k)
            self._log("world/camera", rr.Transform3D(translation=T[j, :3, 3], mat3x3=T[j, :3, :3]))
            left, _ = self.seq.frame(k)
            self._log("world/camera/image", rr.Image(np.clip(left * 255.0 + 0.5, 0, 255).astype(np.uint8)))
            self._est.append(T[j, :3, 3])
            if k % self.every == 0 or k == len(self.seq) - 1:
                self._log("world/estimate", rr.LineStrips3D([np.asarray(self._est)], colors=[[220, 40, 40]], radii=[0.08]))
                if self.gt is not None:
                    self._log("world/ground_truth", rr.LineStrips3D([self.gt[: k + 1]], colors=[[245, 245, 245]], radii=[0.08]))
            for name in ("confidence", "threshold", "flow"):
                self._log(f"plots/{name}", rr.Scalars(float(o[name][j])))
            for name, key in _FLAGS.items():
                self._log(f"flags/{name}", rr.Scalars(float(bool(o[key][j]))))
            self._log("flags/low_confidence", rr.Scalars(float(o["mode"][j] == 1)))
            self._log("flags/ba_failed", rr.Scalars(float(not bool(o["ba_ok"][j]))))
            if bool(o["used_grp"][j]):
                self._log("events", rr.TextLog(f"frame {k}: keyframe pose predicted from the route (GRP)", level="INFO"))
            if bool(o["replaced"][j]):
                self._log("events", rr.TextLog(f"frame {k}: infeasible turn, keyframe replaced by the route prior", level="WARN"))
            self._n += 1

    def on_state(self, state, done: int) -> None:
        """Log the keyframe window and the newest keyframe's depth (``on_state`` callback)."""
        import jax

        rr = self.rr
        buf = jax.device_get(state.buf)
        n = int(buf.count)
        if n == 0 or done == 0:
            return
        self._time(done - 1)
        Tw = np.asarray(buf.T_world_cam.as_matrix(), np.float64)[:n]
        # a pose as an arrow: from the keyframe's position 2 m along its optical axis (z)
        self._log("world/keyframes", rr.Arrows3D(origins=Tw[:, :3, 3], vectors=2.0 * Tw[:, :3, 2], colors=[[40, 120, 220]], radii=[0.1]))
        inv = np.asarray(buf.invdepth[n - 1], np.float64)
        cam = self.rig8.cam
        fx, fy, cx, cy = (float(np.asarray(v)) for v in (cam.fx, cam.fy, cam.cx, cam.cy))
        h, w = inv.shape
        v, u = np.mgrid[0:h, 0:w]
        ok = inv > 1.0 / _MAX_DEPTH_M
        z = 1.0 / inv[ok]
        p_cam = np.stack([(u[ok] - cx) / fx * z, (v[ok] - cy) / fy * z, z], 1)
        p_w = p_cam @ Tw[n - 1, :3, :3].T + Tw[n - 1, :3, 3]
        import matplotlib

        colours = (matplotlib.colormaps["turbo"](np.clip(z / _MAX_DEPTH_M, 0, 1))[:, :3] * 255).astype(np.uint8)
        self._log("world/keyframe_depth", rr.Points3D(p_w, colors=colours, radii=[0.1]))

    def close(self, complete: bool = True) -> None:
        """Flush and close the recording; with `complete` the ``.partial`` file becomes `path`."""
        self.rec.flush()
        self.rec.disconnect()
        if complete and self.path is not None and self._partial.exists():
            os.replace(self._partial, self.path)
