"""Merge the ``results.csv`` of evaluations that ran different repeats of the same runs.

    .venv/bin/python eval/merge_results.py A/results.csv B/results.csv --out DIR

For an evaluation extended after its run folders were lost: ``jaxloc eval ... --repeats
5 --first-repeat 3`` runs repeats 3 and 4 with the perturbations a full 5-run
evaluation gives them, and this script joins their rows with repeats 0..2 of the
earlier ``results.csv`` into ``DIR/results.csv`` and ``DIR/table.md`` (medians and
ranges over all of them, as ``jaxloc eval`` writes). A (sequence, method, threshold,
repeat) present in two files is an error: the files must hold different repeats of the
same runs, and every (sequence, method, threshold) the same set of repeats.
"""

from __future__ import annotations

import pathlib
import sys

from jaxloc.cli import Parser, script
from jaxloc.errors import JaxlocError


def merge(paths: list[pathlib.Path]) -> list[dict]:
    """The rows of every file in `paths`, checked for duplicate and missing repeats."""
    from jaxloc.evaluate import read_results_csv

    rows: list[dict] = []
    seen: dict[tuple, pathlib.Path] = {}
    for p in paths:
        for r in read_results_csv(p):
            key = (r["sequence"], r["method"], r.get("threshold"), r.get("repeat") or 0)
            if key in seen:
                raise JaxlocError(p, f"repeat {key[3]} of {key[1]} on {key[0]} is also in {seen[key]}")
            seen[key] = p
            rows.append(r)
    repeats: dict[tuple, set] = {}
    for seq, method, thr, k in seen:
        repeats.setdefault((seq, method, thr), set()).add(k)
    sets = {frozenset(v) for v in repeats.values()}
    if len(sets) > 1:
        short = min(repeats.items(), key=lambda kv: len(kv[1]))
        raise JaxlocError(paths[-1], f"{short[0][1]} on {short[0][0]} has repeats {sorted(short[1])}, others {sorted(max(sets, key=len))}")
    return sorted(rows, key=lambda r: (r["sequence"], r.get("repeat") or 0, r["method"]))


@script
def main(argv: list[str] | None = None) -> int:
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("csv", nargs="+", type=pathlib.Path, help="results.csv files of the same suite and methods")
    p.add_argument("--out", type=pathlib.Path, required=True, help="folder for the merged results.csv and table.md")
    a = p.parse_args(argv)
    from jaxloc.evaluate import tables_markdown, write_results_csv
    from jaxloc.io import atomic_write_text

    rows = merge(a.csv)
    write_results_csv(a.out / "results.csv", rows)
    command = "eval/merge_results.py " + " ".join(str(c) for c in a.csv)
    atomic_write_text(a.out / "table.md", tables_markdown(rows, command=command))
    print(f"wrote {a.out / 'results.csv'}, {a.out / 'table.md'} ({len(rows)} runs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
