"""``results.csv``: one row per (sequence, method, threshold, repeat) run."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import pathlib

from jaxloc.errors import JaxlocError
from jaxloc.io import atomic_write_text

__all__ = ["RESULT_COLUMNS", "write_results_csv", "read_results_csv", "is_rain_sequence"]

RESULT_COLUMNS = (
    "sequence", "method", "threshold", "repeat", "ate_m", "ate_2d_m", "rpe_m", "blur_index", "frames", "tracked_frames",
    "keyframes", "ms_per_frame", "compile_s", "failures", "tracking_failed", "tracked_length_m", "gt_length_m",
    "rain", "config", "run_dir", "sequence_path",
)  # fmt: skip
_FLOAT = {"threshold", "ate_m", "ate_2d_m", "rpe_m", "blur_index", "ms_per_frame", "compile_s", "tracked_length_m", "gt_length_m"}
_INT = {"repeat", "frames", "tracked_frames", "keyframes", "failures"}
_BOOL = {"tracking_failed", "rain"}


def is_rain_sequence(seq_path) -> bool:
    """Whether a sequence is a rain sequence: its ``meta.json`` preset/weather/tags name
    rain (synthetic sequences, RobotCar tags), else its folder name contains "rain"."""
    p = pathlib.Path(seq_path)
    meta = p / "meta.json"
    if meta.is_file():
        try:
            m = json.loads(meta.read_text())
        except ValueError:
            m = {}
        for k in ("preset", "weather", "tags", "condition"):
            v = m.get(k)
            if v is not None:
                return "rain" in json.dumps(v).lower()
    return "rain" in p.resolve().name.lower()


def _fmt(col: str, v) -> str:
    if v is None:
        return ""
    if col in _BOOL:
        return "1" if v else "0"
    if col in _FLOAT:
        v = float(v)
        return "nan" if math.isnan(v) else f"{v:.6g}"
    return str(v)


def write_results_csv(path: str | os.PathLike, rows: list[dict]) -> None:
    """Write rows (dicts keyed by :data:`RESULT_COLUMNS`; missing = empty) atomically."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(RESULT_COLUMNS)
    for r in rows:
        w.writerow([_fmt(c, r.get(c)) for c in RESULT_COLUMNS])
    atomic_write_text(path, buf.getvalue())


def read_results_csv(path: str | os.PathLike) -> list[dict]:
    """Rows of a ``results.csv`` with typed values (empty = None)."""
    p = pathlib.Path(path)
    if not p.is_file():
        raise JaxlocError(p, "no such results file")
    rows = []
    with open(p, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        missing = {"sequence", "method", "ate_m"} - set(reader.fieldnames or ())
        if missing:
            raise JaxlocError(p, f"not a results.csv: missing column(s) {sorted(missing)}")
        for line, raw in enumerate(reader, start=2):
            r = {}
            for k, v in raw.items():
                try:
                    if v is None or v == "":
                        r[k] = None
                    elif k in _FLOAT:
                        r[k] = float(v)
                    elif k in _INT:
                        r[k] = int(v)
                    elif k in _BOOL:
                        r[k] = v == "1"
                    else:
                        r[k] = v
                except ValueError:
                    raise JaxlocError(p, f"line {line}: bad value {v!r} in column {k!r}") from None
            rows.append(r)
    return rows
