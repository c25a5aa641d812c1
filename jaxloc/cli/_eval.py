"""``jaxloc eval SEQ_DIR... --configs A.yaml ... [--thresholds ...] --out DIR``: batch
evaluation (results.csv, table.md in the paper's layouts, plots, GeoJSON)."""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import shlex
import sys

from jaxloc.errors import JaxlocError


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "eval",
        help="evaluate methods on sequences: results.csv, table.md (paper layouts), plots",
        description="Run every method (configs/*.yaml, or orb-vo for the sparse baseline) on every sequence. "
        "Methods with a fixed keyframe threshold run once per --thresholds value; every run --repeats times, "
        "perturbed. Writes DIR/results.csv, "
        "DIR/table.md (Table I and II layouts), DIR/plots/ and DIR/runs/<sequence>/<method>/.",
    )
    add_eval_arguments(p)


def add_eval_arguments(p) -> None:
    p.add_argument("seq_dirs", metavar="SEQ_DIR", nargs="*", help="sequence folders")
    p.add_argument("--configs", nargs="+", default=None, metavar="CONFIG", help="method YAMLs and/or orb-vo")
    p.add_argument("--thresholds", nargs="+", type=float, default=None, help="fixed keyframe thresholds (px) to ablate")
    p.add_argument("--suite", default=None, help="a suite YAML (eval/suites/*.yaml): sequences, configs, thresholds")
    p.add_argument("--sequences", nargs="+", default=None, metavar="NAME",
                   help="only these of the suite's sequences (e.g. to split a suite over processes; merge with --resume)")
    p.add_argument("--cache-dir", default=None, help="where suite sequences are rendered (default $JAXLOC_CACHE or ~/.cache/jaxloc)")
    p.add_argument("--out", required=True, help="output folder (empty or new, unless --resume or --overwrite)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a value in every method config")
    p.add_argument("--max-frames", type=int, default=None, help="at most this many frames per sequence")
    p.add_argument("--repeats", type=int, default=None, metavar="K",
                   help="runs per method and sequence, repeat k starting k frames later with seeded sensor noise; "
                   "table.md shows medians and ranges (default 5 with --suite, else 1)")
    p.add_argument("--first-repeat", type=int, default=0, metavar="J",
                   help="run only repeats J..K-1 of --repeats K (to add repeats to an evaluation whose run folders "
                   "are gone; eval/merge_results.py makes the table of both results.csv)")
    p.add_argument("--noise-dn", type=float, default=None, metavar="DN",
                   help="the repeats' image noise in grey levels of 255 (default 1)")
    p.add_argument("--batch", type=int, default=16, help="configs that share one reading of a sequence (default 16)")
    p.add_argument("--ray", default=None, metavar="ADDRESS", help="spread runs over a Ray cluster (auto, host:port, local)")
    p.add_argument("--resume", action="store_true",
                   help="keep the runs already in --out whose config, weights, sequence and frame limit are unchanged")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty --out, running every run again")
    p.add_argument("--no-plots", action="store_true", help="no per-sequence figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def gather(args) -> tuple[list[str], list[str], list[str], list[float] | None, list[str]]:
    """(sequence paths, names, configs, thresholds, overrides) from the command line and suite."""
    from jaxloc.evaluate import ensure_suite, load_suite
    from jaxloc.evaluate import resolve_path

    seqs, names = list(args.seq_dirs), [None] * len(args.seq_dirs)
    configs, thresholds, overrides = args.configs, args.thresholds, list(args.set)
    if args.suite:
        suite, base = load_suite(args.suite)
        only = getattr(args, "sequences", None)
        if only:
            unknown = sorted(set(only) - {s.name for s in suite.sequences})
            if unknown:
                raise JaxlocError(args.suite, f"no sequence(s) {unknown} in the suite; it has {[s.name for s in suite.sequences]}")
            suite = dataclasses.replace(suite, sequences=tuple(s for s in suite.sequences if s.name in only))
        paths = ensure_suite(suite, base, args.cache_dir, source=args.suite, progress=not args.no_progress and sys.stderr.isatty())
        seqs += [str(p) for p in paths]
        names += [s.name for s in suite.sequences]
        if configs is None:
            configs = [c if c.lower() in ("orb-vo", "orb_vo") else str(resolve_path(c, base)) for c in suite.configs]
        if thresholds is None and suite.thresholds:
            thresholds = list(suite.thresholds)
        overrides = list(suite.set) + overrides  # the command line wins
    if not seqs:
        raise JaxlocError("SEQ_DIR", "no sequences given (SEQ_DIR... or --suite)")
    if not configs:
        raise JaxlocError("--configs", "no method configs given (--configs or a suite's configs)")
    from jaxloc.evaluate import unique_names

    auto = unique_names(seqs)
    names = [n if n is not None else a for n, a in zip(names, auto)]
    if len(set(names)) != len(names):
        raise JaxlocError("SEQ_DIR", f"sequence names are not unique: {names}")
    return seqs, names, configs, thresholds, overrides


def run(args: argparse.Namespace) -> int:
    from jaxloc.evaluate import load_methods, plan_eval, plot_sequence, resume_tasks, run_eval, tables_markdown, write_results_csv
    from jaxloc.io import atomic_write_text, check_output_dir

    if args.max_frames is not None and args.max_frames < 3:
        raise JaxlocError("--max-frames", f"must be at least 3, got {args.max_frames}")
    # before a suite is rendered or anything run
    check_output_dir(args.out, reuse=args.resume or args.overwrite, flags="--resume or --overwrite")
    seqs, names, configs, thresholds, overrides = gather(args)
    methods = load_methods(configs, thresholds, overrides)
    out = pathlib.Path(args.out)
    opts = {"max_frames": args.max_frames} if args.max_frames else {}
    from jaxloc.evaluate import SENSOR_NOISE_DN

    repeats = args.repeats if args.repeats is not None else (5 if args.suite else 1)
    noise_dn = args.noise_dn if args.noise_dn is not None else SENSOR_NOISE_DN
    tasks = plan_eval(seqs, methods, str(out), max_batch=args.batch, open_options=opts, names=names,
                      repeats=repeats, noise_dn=noise_dn, first_repeat=args.first_repeat)  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    previous: list[dict] = []
    if args.resume:
        tasks, previous = resume_tasks(tasks)
        if previous:
            print(f"resuming: {len(previous)} finished run(s) kept from {out}", file=sys.stderr)
    command = "jaxloc " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv and sys.argv[0].endswith("jaxloc") else None

    def flush(_task, rows):  # partial results survive an interrupted evaluation
        write_results_csv(out / "results.csv", rows)
        atomic_write_text(out / "table.md", tables_markdown(rows, command=command))

    rows = run_eval(tasks, ray_address=args.ray, show_progress=not args.no_progress, on_task_done=flush, previous=previous, blur_dir=out / "blur")
    write_results_csv(out / "results.csv", rows)
    table = tables_markdown(rows, command=command)
    atomic_write_text(out / "table.md", table)
    if not args.no_plots:
        for path, name in zip(seqs, names):
            plot_sequence(name, path, [r for r in rows if r["sequence"] == name], out / "plots")
    print(table)
    print(f"wrote {out / 'results.csv'}, {out / 'table.md'}" + ("" if args.no_plots else f", {out / 'plots'}"), file=sys.stderr)
    return 0
