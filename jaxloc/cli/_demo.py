"""``jaxloc demo`` (= ``make demo``): render two small synthetic sequences (clear, heavy
rain), run MDS, MDS+CGRP+H and ORB-VO on them, print the Table I-style comparison and
write ``report/`` (results.csv, table.md, plots, run folders)."""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

from jaxloc.errors import JaxlocError

_METHODS = ("mds.yaml", "mds_cgrp_h.yaml")


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "demo",
        help="render two small sequences, compare MDS, MDS+CGRP+H and ORB-VO, write report/",
        description="A first look at jaxloc: renders a clear and a heavy-rain drive (cached), runs MDS, "
        "MDS+CGRP+H and the ORB-VO baseline, prints a Table I-style comparison, writes report/.",
    )
    p.add_argument("--out", default="report", help="report folder (default report/)")
    p.add_argument("--frames", type=int, default=240, help="frames per sequence (default 240)")
    p.add_argument("--height", type=int, default=96, help="image height (default 96)")
    p.add_argument("--width", type=int, default=320, help="image width (default 320)")
    p.add_argument("--seed", type=int, default=3, help="city/route seed (default 3)")
    p.add_argument("--source", choices=("learned", "oracle"), default="learned", help="correspondences (default learned)")
    p.add_argument("--configs-dir", default=None, help="folder with mds.yaml and mds_cgrp_h.yaml (default: the repository's configs/)")
    p.add_argument("--cache-dir", default=None, help="where the sequences are rendered (default $JAXLOC_CACHE or ~/.cache/jaxloc)")
    p.add_argument("--no-orb", action="store_true", help="skip the ORB-VO baseline")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def _configs_dir(arg: str | None) -> pathlib.Path:
    if arg is not None:
        d = pathlib.Path(arg)
    else:
        import jaxloc

        d = pathlib.Path(jaxloc.__file__).resolve().parents[1] / "configs"
        if not d.is_dir():
            d = pathlib.Path("configs")
    for name in _METHODS:
        if not (d / name).is_file():
            raise JaxlocError(d / name, "method config not found (give --configs-dir)")
    return d


def weights_available() -> bool:
    """Whether the shipped correspondence network weights can be loaded."""
    try:
        from jaxloc import net

        net.load_default()
    except Exception:  # noqa: BLE001 - any failure means: fall back to the oracle
        return False
    return True


def run(args: argparse.Namespace) -> int:
    from jaxloc.evaluate import load_methods, plan_eval, plot_sequence, run_eval, tables_markdown, write_results_csv
    from jaxloc.evaluate import SuiteSequence, default_cache_dir, ensure_sequence
    from jaxloc.io import atomic_write_text, check_output_dir

    check_output_dir(args.out, reuse=True)  # a file or a read-only folder fails before the rendering
    if args.frames < 20:
        raise JaxlocError("--frames", f"must be at least 20, got {args.frames}")
    if args.height % 8 or args.width % 8 or args.height < 48 or args.width < 64:
        raise JaxlocError("--height/--width", f"need multiples of 8, at least 48x64, got {args.height}x{args.width}")
    cdir = _configs_dir(args.configs_dir)
    source = args.source
    if source == "learned" and not weights_available():
        from jaxloc.net import default_weights_path

        print(f"jaxloc: warning: network weights ({default_weights_path()}) not found or unreadable; "
              "running with the oracle source (ground-truth flow) instead", file=sys.stderr)  # fmt: skip
        source = "oracle"
    t0 = time.perf_counter()
    cache = pathlib.Path(args.cache_dir) if args.cache_dir else default_cache_dir()
    specs = [
        SuiteSequence(name="clear", preset="clear", frames=args.frames, seed=args.seed, height=args.height, width=args.width),
        SuiteSequence(name="heavy_rain", preset="heavy_rain", frames=args.frames, seed=args.seed, height=args.height, width=args.width),
    ]
    paths = [ensure_sequence(s, pathlib.Path.cwd(), cache, "demo", progress=not args.no_progress and sys.stderr.isatty()) for s in specs]
    t_render = time.perf_counter() - t0
    overrides = [f"source={source}", f"height={args.height}", f"width={args.width}"]
    configs = [str(cdir / n) for n in _METHODS] + ([] if args.no_orb else ["orb-vo"])
    methods = load_methods(configs, None, overrides)
    out = pathlib.Path(args.out)
    tasks = plan_eval([str(p) for p in paths], methods, str(out), names=[s.name for s in specs])
    out.mkdir(parents=True, exist_ok=True)
    rows = run_eval(tasks, show_progress=not args.no_progress)
    write_results_csv(out / "results.csv", rows)
    table = tables_markdown(rows, command="jaxloc demo " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else "jaxloc demo")
    atomic_write_text(out / "table.md", table)
    for p, s in zip(paths, specs):
        plot_sequence(s.name, p, [r for r in rows if r["sequence"] == s.name], out / "plots")
    from jaxloc.evaluate import table_one

    print(f"jaxloc demo: {args.frames} frames per sequence at {args.height}x{args.width}, source {source}")
    print(table_one(rows))
    total = time.perf_counter() - t0
    print(f"rendering {t_render:.0f} s, total {total:.0f} s; report in {out}/ (table.md, results.csv, plots/)")
    return 0
