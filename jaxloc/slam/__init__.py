"""The scanned VO pipeline: bounded-memory DROID-style stereo VO (the paper's MDS) with
GRP anticipation and keyframe heuristics as configured transitions.

    cfg = load_method_config("configs/mds_cgrp_h.yaml")
    seq = open_for_method(path, cfg)                 # at cfg.working_size of its frames
    result = run_sequence(seq, cfg, route)          # streams chunks through one jit
    result.poses                                     # (N, 4, 4) T_world_cam, every frame

``step(pipe, params, route, state, frame) -> (state, FrameOutput)`` is the pure step.
"""

from jaxloc.slam._buffer import (
    KeyframeBuffer as KeyframeBuffer,
    active_edge_count as active_edge_count,
    buffer_init as buffer_init,
    buffer_insert as buffer_insert,
    buffer_remove as buffer_remove,
    window_edges as window_edges,
)
from jaxloc.slam._config import (
    FrontendConfig as FrontendConfig,
    FrontendParams as FrontendParams,
    MethodConfig as MethodConfig,
    MethodParams as MethodParams,
    load_method_config as load_method_config,
)
from jaxloc.slam._depth import invdepth_at as invdepth_at, read_depth as read_depth, write_depth as write_depth
from jaxloc.slam._driver import (
    RunResult as RunResult,
    fit_to_sequence as fit_to_sequence,
    frame_differences as frame_differences,
    make_pipeline as make_pipeline,
    make_source as make_source,
    outputs_to_numpy as outputs_to_numpy,
    resolve_driver as resolve_driver,
    run_batch as run_batch,
    run_frames as run_frames,
    run_sequence as run_sequence,
    static_key as static_key,
)
from jaxloc.slam._rest import ImageHistory as ImageHistory, image_growth as image_growth
from jaxloc.slam._run import (
    PARTIAL_NAME as PARTIAL_NAME,
    open_for_method as open_for_method,
    resolve_route as resolve_route,
    run_method as run_method,
    sequence_route as sequence_route,
    write_outputs as write_outputs,
)
from jaxloc.slam._source import (
    CorrespondenceSource as CorrespondenceSource,
    EdgeRevision as EdgeRevision,
    FrameData as FrameData,
    ClassicalSource as ClassicalSource,
    LearnedSource as LearnedSource,
    OracleSource as OracleSource,
)
from jaxloc.slam._step import FrameOutput as FrameOutput, Pipeline as Pipeline, State as State, init_state as init_state, step as step
from jaxloc.slam._step import Decision as Decision, decide as decide, keyframe_branch as keyframe_branch, tracking_branch as tracking_branch
