"""Many configurations of one method family in one compiled scan: ``jax.vmap`` over
(params, state), frames / pipeline / route broadcast.

The scanned step is pure and every tunable number of a method is an array in
:class:`jaxloc.slam.MethodParams`, so B configurations that share the static parts
(resolution, chunk, frontend shapes, correspondence source) are one batched program:
the frames are decoded and encoded once per chunk on the host and the device runs the
B trajectories side by side. Used by ``jaxloc eval`` (methods × thresholds of one
sequence) and ``jaxloc sweep`` (parameter grids).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxloc.errors import JaxlocError
from jaxloc.grp import Route, empty_route
from jaxloc.slam import FrameData, MethodConfig, MethodParams, Pipeline, RunResult, State, init_state, make_pipeline, outputs_to_numpy, step
from jaxloc.slam import decide, finish, keyframe_branch, tracking_branch
from jaxloc.slam import frame_data, last_frame, resolve_driver  # the host-side chunk → FrameData conversion of `jaxloc run`

__all__ = ["static_key", "stack_params", "run_frames_batched", "run_sequence_batched"]


def static_key(cfg: MethodConfig) -> tuple:
    """What must be equal for two configs to share one compiled (vmapped) scan."""
    return (cfg.source, cfg.weights, cfg.height, cfg.width, cfg.chunk, cfg.driver, cfg.frontend)


def stack_params(params: Sequence[MethodParams]) -> MethodParams:
    """Stack B :class:`MethodParams` along a new leading axis (for ``jax.vmap``)."""
    if not params:
        raise ValueError("need at least one MethodParams")
    return jax.tree.map(lambda *x: jnp.stack(x), *params)


@eqx.filter_jit
def _scan_batched(pipe: Pipeline, params: MethodParams, route: Route, state: State, frames: FrameData):
    def one(p, s):
        return jax.lax.scan(lambda s_, f: step(pipe, p, route, s_, f), s, frames)

    return jax.vmap(one)(params, state)


@eqx.filter_jit
def _decide_batched(pipe: Pipeline, params: MethodParams, route: Route, state: State, frame: FrameData):
    return jax.vmap(lambda p, s: decide(pipe, p, route, s, frame))(params, state)


@eqx.filter_jit
def _tracking_batched(pipe: Pipeline, params: MethodParams, route: Route, state: State, frame: FrameData, d):
    return jax.vmap(lambda p, s, dk: finish(s, frame, dk, tracking_branch(pipe, p, route, s, frame, dk)))(params, state, d)


@eqx.filter_jit
def _keyframe_one(pipe: Pipeline, params: MethodParams, route: Route, state: State, frame: FrameData, d):
    return finish(state, frame, d, keyframe_branch(pipe, params, route, state, frame, d))


@eqx.filter_jit
def _take(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


@eqx.filter_jit
def _put(tree, i, sub):
    return jax.tree.map(lambda x, y: x.at[i].set(y), tree, sub)


def _step_batched(pipe: Pipeline, params: MethodParams, route: Route, state: State, frame: FrameData):
    # As jaxloc.slam's CPU driver: decide, then run the keyframe half only for the members
    # that make a keyframe. Under vmap a lax.cond runs both halves every frame, and a
    # vmapped keyframe half runs the window of every member whenever one keyframes, which
    # with B configs is nearly every frame; one member at a time costs only its own.
    d = _decide_batched(pipe, params, route, state, frame)
    new_state, out = _tracking_batched(pipe, params, route, state, frame, d)
    for i in np.flatnonzero(np.asarray(d.is_kf)):
        i = jnp.asarray(i, jnp.int32)
        s_kf, o_kf = _keyframe_one(pipe, _take(params, i), route, _take(state, i), frame, _take(d, i))
        new_state, out = _put((new_state, out), i, (s_kf, o_kf))
    return new_state, out


def _loop_batched(pipe, params, route, state, frames):
    host = jax.device_get(frames)  # sliced on the host, as jaxloc.slam's CPU driver does
    outs = []
    for k in range(host.t.shape[0]):
        state, o = _step_batched(pipe, params, route, state, jax.tree.map(lambda x: x[k], host))
        outs.append(o)
    outs = jax.device_get(outs)
    return state, jax.tree.map(lambda *xs: np.stack(xs, axis=1), *outs)


def run_frames_batched(
    pipe: Pipeline, params: MethodParams, route: Route, state: State, frames: FrameData, driver: str = "auto"
):
    """The vmapped counterpart of :func:`jaxloc.slam.run_frames`.

    `params` and `state` carry a leading batch axis B (see :func:`stack_params`);
    `frames` (leading axis = time), `pipe` and `route` are shared. Returns the batched
    state and outputs of shape (B, T, ...). `driver` as in :func:`jaxloc.slam.resolve_driver`.
    """
    if resolve_driver(driver) == "scan":
        return _scan_batched(pipe, params, route, state, frames)
    return _loop_batched(pipe, params, route, state, frames)


def run_sequence_batched(
    seq,
    cfgs: Sequence[MethodConfig],
    route: Route | None = None,
    *,
    pipe: Pipeline | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[RunResult]:
    """Run B configs over a sequence (opened at their resolution) in one vmapped scan.

    All configs must share :func:`static_key`. `route` (the sequence's aligned route, or
    None) is given to every config; a config with the GRP off never reads it. Returns
    one :class:`jaxloc.slam.RunResult` per config, in order; `compile_s` / `run_s` are
    those of the batch (shared by all B).
    """
    cfgs = list(cfgs)
    if not cfgs:
        raise ValueError("no configs")
    keys = {static_key(c) for c in cfgs}
    if len(keys) != 1:
        raise JaxlocError(str(seq.path), "configs in one batch differ in resolution, chunk, frontend or source")
    cfg = cfgs[0]
    if (seq.height, seq.width) != (cfg.height, cfg.width):
        raise JaxlocError(seq.path, f"sequence opened at {seq.height}x{seq.width}, config wants {cfg.height}x{cfg.width}")
    pipe = pipe if pipe is not None else make_pipeline(cfg, seq.rig)
    params = stack_params([c.to_params() for c in cfgs])
    route = route if route is not None else empty_route()
    b = len(cfgs)
    h8, w8 = cfg.height // 8, cfg.width // 8
    t0 = float(seq.times[0])
    state = None
    times, outs = [], []
    first_s, later, done = None, [], 0
    prev = None
    for chunk in seq.chunks(cfg.chunk):
        frames = frame_data(chunk, t0, seq, cfg, h8, w8, prev)
        prev = last_frame(chunk)
        if state is None:
            s0 = init_state(pipe, jax.tree.map(lambda x: x[0], frames))
            state = jax.tree.map(lambda x: jnp.broadcast_to(x, (b,) + x.shape), s0)
        tr = time.perf_counter()
        state, out = run_frames_batched(pipe, params, route, state, frames, cfg.driver)
        o = outputs_to_numpy(out)  # (B, T, ...); blocks until done
        dt = time.perf_counter() - tr
        if first_s is None:
            first_s = dt
        else:
            later.append(dt)
        keep = np.asarray(chunk.valid)
        times.append(chunk.times[keep])
        outs.append({k: v[:, keep] for k, v in o.items()})
        done += int(keep.sum())
        if progress is not None:
            progress(done)
    per_chunk = float(np.mean(later)) if later else 0.0
    compile_s = max(first_s - per_chunk, 0.0) if later else first_s
    run_s = (first_s - compile_s) + float(np.sum(later))
    t_all = np.concatenate(times)
    merged = {k: np.concatenate([o[k] for o in outs], axis=1) for k in outs[0]}
    results = []
    for i in range(b):
        st = jax.tree.map(lambda x: x[i], state)
        results.append(RunResult(t_all, {k: v[i] for k, v in merged.items()}, compile_s, run_s, st))
    return results
