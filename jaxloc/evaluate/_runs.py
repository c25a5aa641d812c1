"""Batch evaluation: sequences × methods × thresholds → run folders and result rows.

Planning (:func:`plan_eval`) checks every input before any work (missing sequence,
unreadable config, a GRP method on a sequence without a route ...) and groups the runs
of one sequence that can share a reading of its frames into :class:`EvalTask` s (one
:func:`jaxloc.slam.run_batch` each). :func:`execute_task` runs one task and is
what a Ray worker calls; :func:`run_eval` drives them locally or on a cluster and
returns the result rows (:data:`jaxloc.evaluate.RESULT_COLUMNS`).
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import re
import warnings
from collections.abc import Callable, Sequence

from jaxloc.config import role_items, with_overrides
from jaxloc.errors import JaxlocError

__all__ = [
    "MethodSpec", "EvalTask", "ORB_VO", "load_methods", "plan_eval", "execute_task", "run_eval", "run_dir_name",
    "run_fingerprint", "resume_tasks", "unique_names", "repeat_options", "SENSOR_NOISE_DN",
]  # fmt: skip

ORB_VO = "orb-vo"  # the token that names the sparse baseline in --configs
_MAX_BATCH = 16


@dataclasses.dataclass(frozen=True)
class MethodSpec:
    """One method to evaluate: a pipeline config (with its threshold, when fixed) or the
    ORB-VO baseline (`cfg` is then a :class:`jaxloc.baselines.OrbVoConfig`)."""

    label: str
    cfg: object
    config_path: str | None
    threshold: float | None  # the fixed keyframe threshold (px), None = dynamic / n.a.
    kind: str  # "pipeline" | "orb"
    label_has_threshold: bool = False  # the label runs at several thresholds (folder suffix)


@dataclasses.dataclass(frozen=True)
class EvalTask:
    """Runs on one sequence that share one compiled scan (or one ORB-VO run)."""

    seq_path: str
    seq_name: str
    methods: tuple[MethodSpec, ...]
    out_root: str
    open_options: tuple[tuple[str, object], ...] = ()
    repeat: int | None = None  # the repeat's index with --repeats K > 1, else None (one run)

    @property
    def n_runs(self) -> int:
        return len(self.methods)


def run_dir_name(m: MethodSpec, repeat: int | None = None) -> str:
    """Folder of a run inside ``runs/<sequence>/``: the method label, filesystem-safe,
    with ``_t<threshold>`` for threshold-sweep runs and ``_r<k>`` for repeat k."""
    slug = re.sub(r"[^A-Za-z0-9+._-]", "_", m.label)
    name = slug if m.threshold is None or not m.label_has_threshold else f"{slug}_t{m.threshold:g}"
    return name if repeat is None else f"{name}_r{repeat}"


SENSOR_NOISE_DN = 1.0  # repeats' image noise: 1 grey level of an 8-bit sensor (σ = 1/255)


def repeat_options(k: int, noise_dn: float = SENSOR_NOISE_DN) -> dict:
    """How repeat `k` perturbs a sequence (:func:`jaxloc.data.open_sequence` options).

    Repeat 0 is the sequence as recorded; repeat k > 0 starts k frames later and adds
    Gaussian noise of `noise_dn` grey levels (of 255) seeded by k — what a real system
    sees anyway: where the recording happens to begin, and sensor noise. A dense VO is
    chaotic over hundreds of frames, so a single run's ATE is one draw of a spread that
    is often wider than the differences between methods.
    """
    if k < 0:
        raise ValueError(f"repeat index must be >= 0, got {k}")
    if k == 0:
        return {}
    return {"start": int(k), "noise_sigma": float(noise_dn) / 255.0, "noise_seed": int(k)}


def _has_fixed_threshold(cfg) -> bool:
    return not (cfg.heuristics.enabled and cfg.heuristics.use_confidence_threshold)


def load_methods(configs: Sequence[str], thresholds: Sequence[float] | None = None, overrides: Sequence[str] = ()) -> list[MethodSpec]:
    """Method specs from config paths (and :data:`ORB_VO`).

    With `thresholds`, each method with a fixed keyframe threshold (MDS, MDS+GRP) is run
    once per value (``heuristics.fixed_threshold`` overridden); the heuristic methods,
    whose threshold is dynamic, run once. `overrides` (``KEY=VALUE``) apply to every
    pipeline config.
    """
    from jaxloc.baselines import OrbVoConfig
    from jaxloc.slam import load_method_config

    if not configs:
        raise JaxlocError("--configs", "no method configs given")
    for t in thresholds or ():
        if not t > 0:
            raise JaxlocError("--thresholds", f"thresholds must be positive (px), got {t}")
    specs: list[MethodSpec] = []
    for c in configs:
        if c.lower() in (ORB_VO, "orb_vo"):
            specs.append(MethodSpec("ORB-VO", OrbVoConfig(), None, None, "orb"))
            continue
        if not pathlib.Path(c).is_file():
            raise JaxlocError(c, "no such method config")
        cfg = load_method_config(c, overrides)
        if not _has_fixed_threshold(cfg):
            specs.append(MethodSpec(cfg.name, cfg, c, None, "pipeline"))
        elif thresholds:
            for t in thresholds:
                tc = with_overrides(cfg, {"heuristics.fixed_threshold": float(t)}, c)
                specs.append(MethodSpec(cfg.name, tc, c, float(t), "pipeline"))
        else:
            specs.append(MethodSpec(cfg.name, cfg, c, float(cfg.heuristics.fixed_threshold), "pipeline"))
    labels = [(s.label, s.threshold) for s in specs]
    dup = sorted({f"{a}" for a in labels if labels.count(a) > 1}, key=str)
    if dup:
        raise JaxlocError("--configs", f"methods given twice (same name and threshold): {dup}")
    return specs


# run folder: threshold suffix only where a method is run at several thresholds
def _label_flags(specs: list[MethodSpec]) -> list[MethodSpec]:
    counts: dict[str, int] = {}
    for s in specs:
        counts[s.label] = counts.get(s.label, 0) + 1
    return [dataclasses.replace(s, label_has_threshold=counts[s.label] > 1) for s in specs]


def _group_key(cfg) -> tuple:
    """Configs that run as one batch on one loaded route: equal static fields and equal
    ``"route"`` fields (route preparation)."""
    from jaxloc.slam import static_key

    return static_key(cfg) + role_items(cfg, "route")


def unique_names(paths: Sequence[str]) -> list[str]:
    """One name per sequence path: the folder's name, ``-2``, ``-3`` ... for repeats."""
    names, seen = [], {}
    for p in paths:
        base = pathlib.Path(p).resolve().name or "sequence"
        k = seen.get(base, 0)
        seen[base] = k + 1
        names.append(base if k == 0 else f"{base}-{k + 1}")
    return names


def plan_eval(
    seq_dirs: Sequence[str],
    methods: Sequence[MethodSpec],
    out_root: str,
    *,
    max_batch: int = _MAX_BATCH,
    open_options: dict | None = None,
    names: Sequence[str] | None = None,
    repeats: int = 1,
    noise_dn: float = SENSOR_NOISE_DN,
    first_repeat: int = 0,
) -> list[EvalTask]:
    """Check the inputs and group the runs into tasks (sequence-major, then repeat order).

    With `repeats` K > 1 every (method, sequence) runs K times, repeat k perturbed as
    :func:`repeat_options` says; each repeat is its own run folder and result row.
    `first_repeat` J > 0 plans only repeats J..K-1 (the same perturbations and row
    indices as in a full K-run evaluation), to add repeats to an evaluation whose run
    folders are gone: its rows and theirs make the K-run table together."""
    from jaxloc.data import open_sequence

    if not seq_dirs:
        raise JaxlocError("SEQ_DIR", "no sequences given")
    if max_batch < 1:
        raise JaxlocError("--batch", f"must be >= 1, got {max_batch}")
    if repeats < 1:
        raise JaxlocError("--repeats", f"must be >= 1, got {repeats}")
    if not 0 <= first_repeat < repeats:
        raise JaxlocError("--first-repeat", f"must be in 0..{repeats - 1} (--repeats {repeats}), got {first_repeat}")
    if not (noise_dn >= 0 and noise_dn < 256):
        raise JaxlocError("--noise-dn", f"must be in [0, 256), got {noise_dn}")
    methods = _label_flags(list(methods))
    opts = tuple(sorted((open_options or {}).items()))
    tasks: list[EvalTask] = []
    names = list(names) if names is not None else unique_names(seq_dirs)
    for path, name in zip(seq_dirs, names):
        if not pathlib.Path(path).exists():
            raise JaxlocError(path, "no such sequence folder")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            seq = open_sequence(path, **dict(opts))  # native resolution: a cheap format/GT check
        if repeats > 1 and len(seq) - (repeats - 1) < 3:
            raise JaxlocError(path, f"{len(seq)} frames: too few for {repeats} repeats (repeat k starts k frames later)")
        for m in methods:
            if m.kind == "pipeline" and m.cfg.uses_route and seq.route_path is None:
                raise JaxlocError(path, f"{m.label} uses the GRP but the sequence has no route file (route.geojson/.gpx/.json)")
            if m.kind == "pipeline" and m.cfg.source == "oracle" and seq.poses is None:
                raise JaxlocError(path, f"{m.label}: the oracle source needs ground-truth poses (poses.txt)")
        groups: dict[tuple, list[MethodSpec]] = {}
        for m in methods:
            if m.kind != "orb":
                groups.setdefault(_group_key(m.cfg), []).append(m)
        for k in range(first_repeat, repeats):
            opts_k = tuple(sorted({**dict(opts), **repeat_options(k, noise_dn)}.items()))
            rep = k if repeats > 1 else None
            for m in methods:
                if m.kind == "orb":
                    tasks.append(EvalTask(str(path), name, (m,), str(out_root), opts_k, rep))
            for ms in groups.values():
                for a in range(0, len(ms), max_batch):
                    tasks.append(EvalTask(str(path), name, tuple(ms[a : a + max_batch]), str(out_root), opts_k, rep))
    return tasks


def _row(task: EvalTask, m: MethodSpec, metrics: dict, run_dir: pathlib.Path) -> dict:
    tracked_failed = bool(metrics.get("tracking_failed", False))
    return {
        "sequence": task.seq_name,
        "method": m.label,
        "threshold": m.threshold,
        "repeat": 0 if task.repeat is None else task.repeat,
        "ate_m": metrics.get("ate_m"),
        "ate_2d_m": metrics.get("ate_2d_m"),
        "rpe_m": metrics.get("rpe_m"),
        "blur_index": None,  # filled by run_eval (one value per sequence)
        "frames": metrics.get("frames"),
        "tracked_frames": metrics.get("tracked_frames", metrics.get("frames")),
        "keyframes": metrics.get("keyframes"),
        "ms_per_frame": metrics.get("ms_per_frame"),
        "compile_s": metrics.get("compile_s"),
        "failures": metrics.get("failures"),
        "tracking_failed": tracked_failed,
        "tracked_length_m": metrics.get("tracked_length_m"),
        "gt_length_m": metrics.get("gt_length_m"),
        "config": m.config_path,
        "run_dir": str(run_dir),
        "sequence_path": task.seq_path,
        "rain": None,  # filled by run_eval
    }


_ROW_FILE = "row.json"  # a finished run's result row and fingerprint (what --resume reads)


def _sha256_file(path: pathlib.Path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def run_fingerprint(task: EvalTask, m: MethodSpec) -> str:
    """What makes a finished run reusable by ``--resume``: the resolved config, the
    network weights' bytes (learned source), the sequence folder and the open options.
    Code changes are not covered: resume only across runs of the same jaxloc."""
    import hashlib
    import json

    cfg = dataclasses.asdict(m.cfg) if dataclasses.is_dataclass(m.cfg) else repr(m.cfg)
    weights = None
    if m.kind == "pipeline" and getattr(m.cfg, "source", None) == "learned":
        from jaxloc.net import default_weights_path

        w = pathlib.Path(m.cfg.weights) if m.cfg.weights else default_weights_path()
        weights = _sha256_file(w) if w.is_file() else str(w)
    key = {"cfg": cfg, "weights": weights, "sequence": str(pathlib.Path(task.seq_path).resolve()),
           "open": [list(o) for o in task.open_options], "label": m.label, "threshold": m.threshold}  # fmt: skip
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:20]


def _write_row_file(task: EvalTask, m: MethodSpec, row: dict) -> None:
    import json

    from jaxloc.io import atomic_write_text

    atomic_write_text(pathlib.Path(row["run_dir"]) / _ROW_FILE, json.dumps({"fingerprint": run_fingerprint(task, m), "row": row}, default=str))


def resume_tasks(tasks: Sequence[EvalTask]) -> tuple[list[EvalTask], list[dict]]:
    """Split planned tasks into what still has to run and the rows of runs already
    finished in the output folder with the same fingerprint (:func:`run_fingerprint`).
    A task keeps only its unfinished methods."""
    import json

    todo, done = [], []
    for task in tasks:
        keep = []
        for m in task.methods:
            f = pathlib.Path(task.out_root) / "runs" / task.seq_name / run_dir_name(m, task.repeat) / _ROW_FILE
            try:
                saved = json.loads(f.read_text())
                ok = saved.get("fingerprint") == run_fingerprint(task, m)
            except (OSError, ValueError, AttributeError):
                ok = False
            if ok:
                done.append({**saved["row"], "run_dir": str(f.parent)})  # where it is now (folders can move)
            else:
                keep.append(m)
        if keep:
            todo.append(dataclasses.replace(task, methods=tuple(keep)))
    return todo, done


def execute_task(task: EvalTask, progress: Callable[[int], None] | None = None) -> list[dict]:
    """Run one task, write its run folders (each with its ``row.json``), return one
    result row per method."""
    rows = _execute(task, progress)
    for m, r in zip(task.methods, rows):
        _write_row_file(task, m, r)
    return rows


def _execute(task: EvalTask, progress: Callable[[int], None] | None) -> list[dict]:
    rows = []
    seq_root = pathlib.Path(task.out_root) / "runs" / task.seq_name
    opts = dict(task.open_options)
    if task.methods[0].kind == "orb":
        from jaxloc.baselines import open_for_orb, run_orb_vo, write_orb_outputs

        m = task.methods[0]
        seq = open_for_orb(task.seq_path, m.cfg, **opts)
        loaded = route_for_outputs(seq, None)
        result = run_orb_vo(seq, m.cfg, progress=progress)
        d = seq_root / run_dir_name(m, task.repeat)
        metrics = write_orb_outputs(seq, m.cfg, d, result, loaded)
        return [_row(task, m, metrics, d)]
    from jaxloc.slam import open_for_method, resolve_route, run_batch, write_outputs

    cfgs = [m.cfg for m in task.methods]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seq = open_for_method(task.seq_path, cfgs[0], **opts)
    grp_cfg = next((c for c in cfgs if c.uses_route), None)
    loaded = resolve_route(seq, grp_cfg) if grp_cfg is not None else route_for_outputs(seq, cfgs[0])
    route = loaded.route if (loaded is not None and grp_cfg is not None) else None
    results = run_batch(seq, cfgs, route, progress=progress)
    for m, res in zip(task.methods, results):
        d = seq_root / run_dir_name(m, task.repeat)
        metrics = write_outputs(seq, m.cfg, d, res, loaded, config_path=m.config_path, batch=len(cfgs))
        rows.append(_row(task, m, metrics, d))
    return rows


def route_for_outputs(seq, cfg):
    """The sequence's route (for geo-referencing outputs only), or None."""
    if seq.route_path is None:
        return None
    from jaxloc.grp import GrpConfig
    from jaxloc.slam import sequence_route

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return sequence_route(seq, cfg.grp if cfg is not None else GrpConfig(), fallback=True)
    except JaxlocError:
        return None


def run_eval(
    tasks: Sequence[EvalTask],
    *,
    ray_address: str | None = None,
    show_progress: bool = True,
    on_task_done: Callable[[EvalTask, list[dict]], None] | None = None,
    previous: Sequence[dict] = (),
    blur_dir: str | os.PathLike | None = None,
) -> list[dict]:
    """Execute the tasks (locally, or spread over a Ray cluster) with a progress bar over
    the runs; returns all result rows — `previous` (e.g. from :func:`resume_tasks`)
    first, then the tasks' in task order — with the blur index and rain flag filled in.
    `on_task_done(task, rows_so_far)` is called after each task (to flush partial
    results). The blur indices are cached in `blur_dir` (default: ``blur/`` in the
    first task's output folder; required when every run is in `previous`)."""
    import sys

    from tqdm import tqdm

    from jaxloc.evaluate._blur import sequence_blur_index
    from jaxloc.evaluate._results import is_rain_sequence

    blur: dict[str, float] = {}
    if blur_dir is None:
        if not tasks and previous:
            raise ValueError("run_eval: blur_dir is needed when there are no tasks to take the output folder from")
        blur_dir = pathlib.Path(tasks[0].out_root if tasks else ".") / "blur"

    def fill(rows):
        for r in rows:
            p = r["sequence_path"]
            if p not in blur:
                blur[p] = sequence_blur_index(p, blur_dir)
            r["blur_index"] = blur[p]
            r["rain"] = is_rain_sequence(p)
        return rows

    prev = fill([dict(r) for r in previous])
    total = sum(t.n_runs for t in tasks)
    bar = tqdm(total=total, unit="run", desc="eval", file=sys.stderr, dynamic_ncols=True, disable=not show_progress)
    results: list[list[dict]] = [[] for _ in tasks]

    def done(i, rows):
        results[i] = fill(rows)
        bar.update(tasks[i].n_runs)
        if on_task_done is not None:
            on_task_done(tasks[i], prev + [r for rs in results for r in rs])

    if ray_address is not None:
        from jaxloc.evaluate._ray import ray_map

        for i, rows in ray_map(execute_task, tasks, ray_address):
            done(i, rows)
    else:
        for i, task in enumerate(tasks):
            def progress(n, task=task):
                bar.set_postfix_str(f"{task.seq_name} {'/'.join(m.label for m in task.methods)[:40]} frame {n}")

            bar.set_postfix_str(f"{task.seq_name} {task.methods[0].label}")
            done(i, execute_task(task, progress=progress if show_progress else None))
    bar.close()
    return prev + [r for rs in results for r in rs]
