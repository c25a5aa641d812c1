"""``jaxloc eval SEQ_DIR... --configs A.yaml ... [--thresholds ...] --out DIR``: batch
evaluation (results.csv, table.md in the paper's layouts, plots, GeoJSON)."""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import shlex
import sys
from typing import TYPE_CHECKING

from jaxloc.errors import JaxlocError

if TYPE_CHECKING:
    from jaxloc.evaluate import Suite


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


@dataclasses.dataclass(frozen=True)
class _Inputs:
    """What the command line and a suite ask for, before any sequence is rendered.

    `seq_dirs` are the positional folders; `suite` (with its folder `base`) holds the
    suite's sequences still to be found or rendered (:meth:`sequences`), so that the
    configs, `--set` and `--thresholds` are checked first: a typo must not cost the
    minutes a 600-frame drive takes to render."""

    seq_dirs: tuple[str, ...]
    configs: tuple[str, ...]
    thresholds: tuple[float, ...] | None
    overrides: tuple[str, ...]
    suite: Suite | None = None
    base: pathlib.Path | None = None

    def sequences(self, args) -> tuple[list[str], list[str]]:
        """(sequence paths, names): the positional folders, then the suite's (rendered
        into the cache where missing)."""
        from jaxloc.evaluate import ensure_suite, unique_names

        seqs, names = list(self.seq_dirs), [None] * len(self.seq_dirs)
        if self.suite is not None:
            progress = not args.no_progress and sys.stderr.isatty()
            paths = ensure_suite(self.suite, self.base, args.cache_dir, source=args.suite, progress=progress)
            seqs += [str(p) for p in paths]
            names += [s.name for s in self.suite.sequences]
        auto = unique_names(seqs)
        names = [n if n is not None else a for n, a in zip(names, auto)]
        if len(set(names)) != len(names):
            raise JaxlocError("SEQ_DIR", f"sequence names are not unique: {names}")
        return seqs, names


def gather(args) -> _Inputs:
    """The sequences, configs, thresholds and overrides the command line and suite name."""
    from jaxloc.evaluate import ORB_VO, load_suite, resolve_path

    configs, thresholds, overrides = args.configs, args.thresholds, list(args.set)
    suite = base = None
    if args.suite:
        suite, base = load_suite(args.suite)
        only = getattr(args, "sequences", None)
        if only:
            unknown = sorted(set(only) - {s.name for s in suite.sequences})
            if unknown:
                raise JaxlocError(args.suite, f"no sequence(s) {unknown} in the suite; it has {[s.name for s in suite.sequences]}")
            suite = dataclasses.replace(suite, sequences=tuple(s for s in suite.sequences if s.name in only))
        if configs is None:
            configs = []
            for c in suite.configs:
                if c.lower() in (ORB_VO, "orb_vo"):  # the spellings load_methods takes
                    configs.append(c)
                    continue
                p = resolve_path(c, base)
                if not p.is_file():  # named in the suite, so the suite is the place to fix
                    raise JaxlocError(args.suite, f"method config {c!r}: no such file in the working directory or in {base}")
                configs.append(str(p))
        if thresholds is None and suite.thresholds:
            thresholds = list(suite.thresholds)
        overrides = list(suite.set) + overrides  # the command line wins
    if not args.seq_dirs and (suite is None or not suite.sequences):
        raise JaxlocError("SEQ_DIR", "no sequences given (SEQ_DIR... or --suite)")
    if not configs:
        raise JaxlocError("--configs", "no method configs given (--configs or a suite's configs)")
    return _Inputs(tuple(args.seq_dirs), tuple(configs), None if thresholds is None else tuple(thresholds),
                   tuple(overrides), suite, base)  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from jaxloc.evaluate import load_methods, plan_eval, plot_sequence, resume_tasks, run_eval, tables_markdown, write_results_csv
    from jaxloc.io import atomic_write_text, check_output_dir

    if args.max_frames is not None and args.max_frames < 3:
        raise JaxlocError("--max-frames", f"must be at least 3, got {args.max_frames}")
    # before a suite is rendered or anything run
    check_output_dir(args.out, reuse=args.resume or args.overwrite, flags="--resume or --overwrite")
    inputs = gather(args)
    methods = load_methods(list(inputs.configs), inputs.thresholds, list(inputs.overrides))
    seqs, names = inputs.sequences(args)  # renders a suite's missing drives, after the methods are checked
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
