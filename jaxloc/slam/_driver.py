"""Running the VO over a sequence: chunks of frames streamed through one compiled scan.

The host reads ``chunk`` frames at a time (:meth:`StereoSequence.chunks`), the device
runs ``lax.scan(step)`` over them under one jit (compiled once: every chunk has the same
shape, the last one padded), and the per-frame outputs are handed to a callback as
soon as the chunk is done, so trajectories are flushed as they grow and no sequence is
ever held whole in memory.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

from jaxloc.aot import persistent_jit
from jaxloc.compile_cache import CompileClock
from jaxloc.config import role_items
from jaxloc.errors import JaxlocError
from jaxloc.geometry import StereoRig
from jaxloc.grp import Route, empty_route
from jaxloc.slam._config import MethodConfig, MethodParams
from jaxloc.slam._depth import sequence_invdepth
from jaxloc.slam._rest import ImageHistory, image_growth
from jaxloc.slam._source import ClassicalSource, CorrespondenceSource, FrameData, LearnedSource, OracleSource
from jaxloc.slam._step import FrameOutput, Pipeline, State, decide, finish, init_state, keyframe_branch, step, tracking_branch

__all__ = ["make_source", "make_pipeline", "fit_to_sequence", "run_frames", "run_sequence", "run_batch", "static_key", "RunResult", "outputs_to_numpy", "frame_data", "frame_differences", "last_frame", "resolve_driver"]


def make_source(cfg: MethodConfig, rig_feat: StereoRig) -> CorrespondenceSource:
    """The configured correspondence source."""
    if cfg.source == "oracle":
        return OracleSource(rig=rig_feat, eta=jnp.asarray(cfg.frontend.fixed_eta, jnp.float32))
    if cfg.source == "classical":
        return ClassicalSource(cfg=cfg.classical, eta=jnp.asarray(cfg.frontend.fixed_eta, jnp.float32))
    from jaxloc import net

    model, _ = net.load_weights(cfg.weights) if cfg.weights else net.load_default()
    return LearnedSource(model)


def make_pipeline(cfg: MethodConfig, rig: StereoRig, source: CorrespondenceSource | None = None) -> Pipeline:
    """Pipeline for a rig at the working resolution (the step runs at 1/8 of it)."""
    rig_feat = rig.downsampled(8)
    return Pipeline.make(source if source is not None else make_source(cfg, rig_feat), rig_feat, cfg.frontend, cfg.route_prior)


@eqx.filter_jit
def _scan_chunk(pipe: Pipeline, params: MethodParams, route: Route, state: State, frames: FrameData):
    return jax.lax.scan(lambda s, f: step(pipe, params, route, s, f), state, frames)


_decide = persistent_jit(decide, name="decide")


@persistent_jit
def _keyframe_half(pipe, params, route, state, frame, d):
    return finish(state, frame, d, keyframe_branch(pipe, params, route, state, frame, d))


@persistent_jit
def _tracking_half(pipe, params, route, state, frame, d):
    return finish(state, frame, d, tracking_branch(pipe, params, route, state, frame, d))


def _step_host(pipe: Pipeline, params: MethodParams, route: Route, state: State, frame: FrameData):
    """`step` with the keyframe branch chosen on the host: XLA:CPU runs a large
    ``lax.cond`` branch ~17x slower than the same computation compiled on its own."""
    d = _decide(pipe, params, route, state, frame)
    half = _keyframe_half if bool(d.is_kf) else _tracking_half
    return half(pipe, params, route, state, frame, d)


def _loop_chunk(pipe: Pipeline, params: MethodParams, route: Route, state: State, frames: FrameData, on_frame=None):
    # Frames are sliced on the host and outputs fetched as NumPy: slicing and stacking
    # device arrays per frame grew the process by ~24 KB/frame (RSS 1000 → 4000 frames
    # 1116 → 1211 MB; host-side: 1179 → 1133 MB, eval/bench_pipeline.py).
    host = jax.device_get(frames)
    present = np.asarray(host.present)
    outs = []
    padded = None  # the output of the chunk's first padding frame
    for k in range(host.t.shape[0]):
        # A padding frame is the identity on the state and repeats the chunk's last frame,
        # so every padding frame's output equals the first one's: the loop computes it once
        # (the scan driver must step them all). On a 51-frame clip in chunks of 32 that is
        # 13 steps of ~30 ms saved, 7 ms/frame.
        if not present[k] and padded is not None:
            outs.append(padded)
            continue
        state, o = _step_host(pipe, params, route, state, jax.tree.map(lambda x: x[k], host))
        if not present[k]:
            padded = o
        if on_frame is not None:  # the frame is final now: hand it out before the next one
            o = jax.device_get(o)
            on_frame(k, o)
        outs.append(o)
    outs = jax.device_get(outs)
    return state, jax.tree.map(lambda *xs: np.stack(xs), *outs)


def resolve_driver(driver: str) -> str:
    """"scan" or "loop" for a config's `driver` ("auto": loop on CPU, scan elsewhere).

    Both run the same pure, jitted `step` over the same fixed-size state. "scan" is one
    compiled ``lax.scan`` per chunk; "loop" calls the compiled step once per frame from
    the host, because XLA:CPU runs the network's convolutions inside a while loop 10-35x
    slower than outside one (measured: 8 update iterations 0.19 s vs 6.6 s at 24×80),
    and a large ``lax.cond`` branch (the keyframe's window BA) ~17x slower than compiled
    alone (2.2 s vs 37 s at 192×640): the loop driver picks the branch on the host.
    """
    if driver == "auto":
        return "loop" if jax.default_backend() == "cpu" else "scan"
    if driver not in ("scan", "loop"):
        raise ValueError(f"driver must be 'auto', 'scan' or 'loop', got {driver!r}")
    return driver


def run_frames(
    pipe: Pipeline, params: MethodParams, route: Route, state: State, frames: FrameData, driver: str = "auto", on_frame=None
):
    """Run the step over stacked frames (leading axis = time). Returns (state, stacked outputs).

    With the loop driver, `on_frame(k, output)` (if given) receives each frame's
    :class:`FrameOutput` (NumPy) as soon as it is computed; the scan driver has no
    per-frame hook (its outputs exist when the whole chunk is done).
    """
    if resolve_driver(driver) == "scan":
        return _scan_chunk(pipe, params, route, state, frames)
    return _loop_chunk(pipe, params, route, state, frames, on_frame)


def outputs_to_numpy(out: FrameOutput) -> dict[str, np.ndarray]:
    return {f.name: np.asarray(getattr(out, f.name)) for f in dataclasses.fields(out)}


@dataclasses.dataclass
class RunResult:
    """Per-frame outputs (numpy, only present frames), timing and the final state."""

    times: np.ndarray  # (N,) seconds, the sequence's clock
    outputs: dict[str, np.ndarray]
    compile_s: float
    run_s: float
    state: State

    @property
    def poses(self) -> np.ndarray:
        """(N, 4, 4) T_world_cam."""
        return np.asarray(jaxlie.SE3(jnp.asarray(self.outputs["T_world_cam"])).as_matrix())

    @property
    def ms_per_frame(self) -> float:
        return 1000.0 * self.run_s / max(len(self.times), 1)


def frame_differences(left: np.ndarray, right: np.ndarray, prev: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
    """(n,) float32 `FrameData.diff_prev` of stacked (n, H, W) frames: per frame the
    smaller over the two cameras of the mean absolute difference to the frame before
    (`prev` = the (left, right) before the first; None: the first frame of a sequence,
    which gets 1.0)."""
    n = left.shape[0]
    out = np.ones(n, np.float32)
    for k in range(n):
        before = prev if k == 0 else (left[k - 1], right[k - 1])
        if before is not None:
            dl = np.abs(left[k] - before[0]).mean(dtype=np.float64)
            dr = np.abs(right[k] - before[1]).mean(dtype=np.float64)
            out[k] = min(dl, dr)
    return out


def last_frame(chunk) -> tuple[np.ndarray, np.ndarray] | None:
    """The (left, right) of a chunk's last present frame (the next chunk's `prev`)."""
    have = np.flatnonzero(np.asarray(chunk.valid))
    return None if have.size == 0 else (chunk.left[have[-1]], chunk.right[have[-1]])


def frame_data(chunk, t0: float, seq, cfg: MethodConfig, h8: int, w8: int, prev=None, history: ImageHistory | None = None) -> FrameData:
    """A :class:`FrameChunk` of `seq` as the scan's stacked :class:`FrameData` (times
    relative to `t0`; ground truth for the oracle source read from depth_0/ and poses;
    `prev`: the (left, right) frame before the chunk, for `diff_prev`, None at the start;
    `history`: the frames before the chunk for `growth`, updated in place — None: no
    `growth`, for configs without the rest hold, which never read it)."""
    n = len(chunk.times)
    gt_pose = np.zeros((n, 7), np.float32)
    gt_inv = np.zeros((n, h8, w8), np.float32)
    if cfg.source == "oracle":
        if seq.poses is None:
            raise JaxlocError(seq.path, "the oracle source needs ground-truth poses (poses.txt)")
        T = jaxlie.SE3.from_matrix(jnp.asarray(seq.poses[chunk.index], jnp.float32))
        gt_pose = np.asarray(T.wxyz_xyz)
        for k, i in enumerate(chunk.index):
            gt_inv[k] = sequence_invdepth(seq.path, int(seq.indices[i]), h8, w8)
    return FrameData(
        left=jnp.asarray(chunk.left),
        right=jnp.asarray(chunk.right),
        t=jnp.asarray(chunk.times - t0, jnp.float32),
        present=jnp.asarray(chunk.valid),
        gt_pose=jnp.asarray(gt_pose),
        gt_invdepth=jnp.asarray(gt_inv),
        diff_prev=jnp.asarray(frame_differences(np.asarray(chunk.left), np.asarray(chunk.right), prev)),
        growth=None if history is None else jnp.asarray(image_growth(np.asarray(chunk.left), np.asarray(chunk.right), np.asarray(chunk.valid), history)),
    )


def static_key(cfg: MethodConfig) -> tuple:
    """What must be equal for configs to run as one batch (:func:`run_batch`): every
    ``"static"`` field of the config (:mod:`jaxloc.config`) — one sequence opening
    (resolution), one pipeline (source, weights, classical, frontend shapes) and one
    chunking — as ``(dotted key, value)`` pairs. The ``"param"`` fields go through
    :class:`MethodParams` and may differ within a batch."""
    return role_items(cfg, "static")


def run_sequence(
    seq,
    cfg: MethodConfig,
    route: Route | None = None,
    *,
    params: MethodParams | None = None,
    pipe: Pipeline | None = None,
    on_chunk: Callable[[np.ndarray, dict[str, np.ndarray]], None] | None = None,
    on_state: Callable[[State, int], None] | None = None,
    progress: Callable[[int], None] | None = None,
) -> RunResult:
    """Run the method over a :class:`jaxloc.data.StereoSequence` at the config's resolution.

    `seq` must already be opened at the config's size or at the working size it gives
    the sequence's frames (:func:`jaxloc.slam.open_for_method`). `on_chunk(times, outputs)`
    receives the present frames as soon as they are computed — each frame on its own
    with the loop driver (the CPU default), each chunk with the scan driver;
    `on_state(state, n)` the state after each chunk (n frames done; for viewers: the
    keyframe window); `progress(n)` the number of frames done, as often. A batch of one
    of :func:`run_batch`.
    """
    return run_batch(
        seq, [cfg], route, params=None if params is None else [params], pipe=pipe,
        on_chunk=None if on_chunk is None else (lambda _i, t, o: on_chunk(t, o)),
        on_state=None if on_state is None else (lambda _i, s, n: on_state(s, n)),
        progress=progress,
    )[0]  # fmt: skip


def fit_to_sequence(cfg: MethodConfig, seq) -> MethodConfig:
    """`cfg` at the size `seq` was opened at: the config's own, or the working size it
    gives the sequence's native frames (:meth:`MethodConfig.working_size`, what
    :func:`jaxloc.slam.open_for_method` opens). Any other size is an error."""
    native = (seq.native_rig.height, seq.native_rig.width)
    size = (seq.height, seq.width)
    if size == (cfg.height, cfg.width):
        return cfg
    fitted = cfg.fitted(*native)
    if size != (fitted.height, fitted.width):
        want = f"{cfg.height}x{cfg.width}" + (f" ({fitted.height}x{fitted.width} for its {native[0]}x{native[1]} frames)" if fitted is not cfg else "")
        raise JaxlocError(seq.path, f"sequence opened at {size[0]}x{size[1]}, config wants {want}")
    return fitted


def run_batch(
    seq,
    cfgs: Sequence[MethodConfig],
    route: Route | None = None,
    *,
    params: Sequence[MethodParams] | None = None,
    pipe: Pipeline | None = None,
    on_chunk: Callable[[int, np.ndarray, dict[str, np.ndarray]], None] | None = None,
    on_state: Callable[[int, State, int], None] | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[RunResult]:
    """Run B configs over one sequence: the frames are read and decoded once per chunk,
    the pipeline built once, and each member runs the chunk through the same compiled
    step a run of that config alone uses.

    The members run one after another, not side by side under ``jax.vmap``: a vmapped
    step is a different XLA program, its float results differ in the last bits, and a
    dense VO amplifies that over hundreds of frames (one config scored 2.13 m alone
    and 1.80 m / 2.27 m batched with one / nine others on a 600-frame drive). Here a
    config's trajectory is bitwise the same alone and in any batch.

    All configs must share :func:`static_key`; `route` (None: no route) is given to
    every member, and a config with the GRP off never reads it. `params` (default:
    each config's :meth:`MethodConfig.to_params`) overrides the tunable numbers.
    Callbacks as :func:`run_sequence`, with the member's index first; `progress(n)`
    counts the frames every member has done. Returns one :class:`RunResult` per config,
    in order, each with its own compile and run time.
    """
    cfgs = list(cfgs)
    if not cfgs:
        raise ValueError("no configs")
    if len({static_key(c) for c in cfgs}) != 1:
        raise JaxlocError(str(seq.path), "configs in one batch differ in resolution, chunk, frontend or source")
    cfgs = [fit_to_sequence(c, seq) for c in cfgs]
    cfg = cfgs[0]
    b = len(cfgs)
    pipe = pipe if pipe is not None else make_pipeline(cfg, seq.rig)
    params = list(params) if params is not None else [c.to_params() for c in cfgs]
    if len(params) != b:
        raise ValueError(f"{len(params)} params for {b} configs")
    route = route if route is not None else empty_route()
    h8, w8 = cfg.height // 8, cfg.width // 8
    t0 = float(seq.times[0])
    states: list[State] = []
    times: list[np.ndarray] = []
    outs: list[list[dict[str, np.ndarray]]] = [[] for _ in range(b)]
    total_s = [0.0] * b
    compile_s = [0.0] * b
    done = 0
    prev = None
    # the rest hold's image test costs ~1.5 ms a frame at 96×320 on the host: only for a
    # batch that reads it (configs of one batch share the frames)
    hold = any(c.heuristics.enabled and c.heuristics.use_rest_hold for c in cfgs)
    history = ImageHistory(cfg.heuristics.rest_image_gap) if hold else None
    per_frame = resolve_driver(cfg.driver) == "loop" and (on_chunk is not None or (progress is not None and b == 1))
    for chunk in seq.chunks(cfg.chunk):
        frames = frame_data(chunk, t0, seq, cfg, h8, w8, prev, history)
        prev = last_frame(chunk)
        keep = np.asarray(chunk.valid)
        t = chunk.times[keep]
        times.append(t)
        if not states:  # every member starts from the same state (immutable arrays: shared)
            states = [init_state(pipe, jax.tree.map(lambda x: x[0], frames))] * b
        for i in range(b):
            on_frame = None
            if per_frame:

                def on_frame(k, o1, chunk=chunk, base=done, i=i):
                    if not chunk.valid[k]:
                        return
                    if on_chunk is not None:
                        on_chunk(i, chunk.times[k : k + 1], {f.name: np.asarray(getattr(o1, f.name))[None] for f in dataclasses.fields(o1)})
                    if progress is not None and b == 1:
                        progress(base + int(np.sum(chunk.valid[: k + 1])))

            tr = time.perf_counter()
            with CompileClock() as clock:
                states[i], out = run_frames(pipe, params[i], route, states[i], frames, cfg.driver, on_frame=on_frame)
                o = outputs_to_numpy(out)  # blocks until the chunk is done
            total_s[i] += time.perf_counter() - tr
            compile_s[i] += clock.seconds
            o = {k: v[keep] for k, v in o.items()}
            outs[i].append(o)
            if on_chunk is not None and not per_frame:
                on_chunk(i, t, o)
            if on_state is not None:
                on_state(i, states[i], done + int(keep.sum()))
        done += int(keep.sum())
        if progress is not None and not (per_frame and b == 1):
            progress(done)
    t_all = np.concatenate(times)
    results = []
    for i in range(b):
        # compile: tracing, lowering and compiling (or loading) as JAX reports them; the
        # rest of the time in the step is the run's
        run_s = max(total_s[i] - compile_s[i], 0.0)
        outputs = {k: np.concatenate([o[k] for o in outs[i]]) for k in outs[i][0]}
        results.append(RunResult(t_all, outputs, compile_s[i], run_s, states[i]))
    return results
