"""Batch evaluation, tables in the paper's layouts, plots, benchmark suites, parameter
sweeps (batches of configs over one decoding of the frames) and Ray distribution.

    methods = load_methods(["configs/mds.yaml", "configs/mds_cgrp_h.yaml", "orb-vo"], thresholds=[1.2, 2.4])
    tasks = plan_eval(["seqs/rain1"], methods, "out")     # checks inputs, groups batches
    rows = run_eval(tasks)                                # run folders + result rows
    write_results_csv("out/results.csv", rows); print(tables_markdown(rows))
"""

from jaxloc.evaluate._blur import sequence_blur_index as sequence_blur_index
from jaxloc.evaluate._plots import plot_sequence as plot_sequence
from jaxloc.evaluate._ray import ray_available as ray_available, ray_map as ray_map
from jaxloc.evaluate._results import (
    RESULT_COLUMNS as RESULT_COLUMNS,
    is_rain_sequence as is_rain_sequence,
    read_results_csv as read_results_csv,
    write_results_csv as write_results_csv,
)
from jaxloc.evaluate._runs import (
    ORB_VO as ORB_VO,
    SENSOR_NOISE_DN as SENSOR_NOISE_DN,
    EvalTask as EvalTask,
    MethodSpec as MethodSpec,
    execute_task as execute_task,
    load_methods as load_methods,
    plan_eval as plan_eval,
    repeat_options as repeat_options,
    resume_tasks as resume_tasks,
    run_eval as run_eval,
    run_fingerprint as run_fingerprint,
    unique_names as unique_names,
)
from jaxloc.evaluate._suite import (
    Suite as Suite,
    SuiteSequence as SuiteSequence,
    default_cache_dir as default_cache_dir,
    ensure_sequence as ensure_sequence,
    ensure_suite as ensure_suite,
    resolve_path as resolve_path,
    load_suite as load_suite,
)
from jaxloc.evaluate._sweep import (
    GridPoint as GridPoint,
    grid_configs as grid_configs,
    parse_grid as parse_grid,
    run_sweep as run_sweep,
    sweep_keys as sweep_keys,
    write_sweep_outputs as write_sweep_outputs,
)
from jaxloc.evaluate._tables import (
    improvement_percent as improvement_percent,
    table_one as table_one,
    table_two as table_two,
    tables_markdown as tables_markdown,
)


def __getattr__(name: str):
    # SWEEP_KEYS is derived from the method config's field roles: computing it imports
    # jaxloc.slam (and JAX), which importing jaxloc.evaluate does not.
    if name == "SWEEP_KEYS":
        return sweep_keys()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
