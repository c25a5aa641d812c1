"""``table.md``: the paper's two table layouts from result rows.

- **Table I** (methods × sequences): ATE 7-DoF (m) per method and sequence, sequences
  sorted by blur index (shown in the first row), the average across rain sequences
  (and across clear ones), and the percentage improvement of MDS+CGRP+H over MDS. A run
  whose tracking failed shows ``-`` and the length it tracked, as the paper's ORB-SLAM3
  row. Methods with a fixed keyframe threshold are shown at `reference_threshold`.
- **Table II** (the threshold ablation, sequences × methods): ATE per threshold for the
  fixed-threshold methods (MDS, MDS+GRP), one value for the heuristic methods (dynamic
  threshold), the blur index, and the average row.

With repeats (``jaxloc eval --repeats K``: the rows of one cell differ in ``repeat``)
a cell is the median over the repeats and its range, ``1.96 [1.80–2.27]``; a lost
track counts as an infinite error, so the median is ``-`` when most repeats lost it
and ``(j/K lost)`` says how many did. An average column takes, per repeat, the mean
over the sequences, then the median and range of those means. The improvement row
then says whether the difference is beyond the spread: ``beyond`` when the two
methods' ranges do not overlap, ``within`` otherwise.
"""

from __future__ import annotations

import math

__all__ = ["table_one", "table_two", "tables_markdown", "improvement_percent", "METHOD_ORDER"]

METHOD_ORDER = ("ORB-VO", "MDS", "MDS+GRP", "MDS+GRP+H", "MDS+CGRP+H")
_REF = 2.4  # DROID-SLAM's keyframe threshold, the MDS default


def _num(v) -> float:
    return float("nan") if v is None else float(v)


def _sequences(rows) -> list[tuple[str, float, bool]]:
    seen: dict[str, tuple[float, bool]] = {}
    for r in rows:
        seen.setdefault(r["sequence"], (_num(r.get("blur_index")), bool(r.get("rain"))))
    # sorted by blur index (sharpest first); sequences without one at the end
    return sorted(((s, b, rain) for s, (b, rain) in seen.items()), key=lambda x: (math.isnan(x[1]), x[1], x[0]))


def _methods(rows) -> list[str]:
    names = list(dict.fromkeys(r["method"] for r in rows))
    rank = {m: i for i, m in enumerate(METHOD_ORDER)}
    return sorted(names, key=lambda m: (rank.get(m, len(rank)), names.index(m)))


def _repeat(r) -> int:
    return int(r.get("repeat") or 0)


def _pick(rows, seq: str, method: str, reference_threshold: float) -> list[dict]:
    """The runs of one cell (one per repeat, by repeat index), at the threshold nearest
    `reference_threshold` when the method ran at several."""
    cand = [r for r in rows if r["sequence"] == seq and r["method"] == method]
    thr = sorted({float(r["threshold"]) for r in cand if r.get("threshold") is not None})
    if len(thr) > 1:
        t = min(thr, key=lambda v: abs(v - reference_threshold))
        cand = [r for r in cand if r.get("threshold") is not None and float(r["threshold"]) == t]
    return sorted(cand, key=_repeat)


def _ate(r) -> float:
    """A run's ATE; a lost track is infinite (worse than any error), a missing value NaN."""
    if r is None:
        return float("nan")
    if r.get("tracking_failed"):
        return math.inf
    return _num(r.get("ate_m"))


def _median(vals: list[float]) -> float:
    vals = sorted(v for v in vals if not math.isnan(v))
    if not vals:
        return float("nan")
    n = len(vals)
    return vals[n // 2] if n % 2 else 0.5 * (vals[n // 2 - 1] + vals[n // 2])


def _range(vals: list[float]) -> tuple[float, float]:
    fin = [v for v in vals if math.isfinite(v)]
    return (min(fin), max(fin)) if fin else (float("nan"), float("nan"))


def _stat_cell(vals: list[float]) -> str:
    """Median [min–max] of repeats (infinite = lost)."""
    med = _median(vals)
    lost = sum(1 for v in vals if v == math.inf)
    note = f" ({lost}/{len(vals)} lost)" if lost else ""
    if med == math.inf:
        return "-" + note
    lo, hi = _range(vals)
    return f"{_f(med)} [{_f(lo)}–{_f(hi)}]{note}"


def _cell(runs: list[dict]) -> str:
    if not runs:
        return ""
    if len(runs) > 1:
        return _stat_cell([_ate(r) for r in runs])
    r = runs[0]
    if r.get("tracking_failed"):
        length = r.get("tracked_length_m")
        return "- (%.0f m)" % length if length is not None and math.isfinite(length) else "-"
    return _f(_num(r.get("ate_m")))


def _per_repeat(runs: list[dict]) -> dict[int, float]:
    return {_repeat(r): _ate(r) for r in runs}


def _avg_per_repeat(cells: list[dict[int, float]]) -> list[float]:
    """Per repeat index present in every cell, the mean over the cells (lost runs left out)."""
    ks = sorted(set.intersection(*(set(c) for c in cells))) if cells else []
    return [_mean([c[k] for c in cells]) for k in ks]


def _beyond(a: list[float], b: list[float]) -> str:
    """"beyond" when the ranges of two sets of repeats do not overlap, else "within"."""
    (alo, ahi), (blo, bhi) = _range(a), _range(b)
    if any(math.isnan(v) for v in (alo, ahi, blo, bhi)):
        return "n/a"
    return "beyond" if ahi < blo or bhi < alo else "within"


def _mean(vals) -> float:  # lost (inf) and missing (NaN) runs left out
    vals = [v for v in vals if math.isfinite(v)]
    return float(sum(vals) / len(vals)) if vals else float("nan")


def improvement_percent(ate_base: float, ate_new: float) -> float:
    """Percentage ATE reduction of `ate_new` relative to `ate_base`."""
    if not (math.isfinite(ate_base) and math.isfinite(ate_new)) or ate_base <= 0:
        return float("nan")
    return 100.0 * (ate_base - ate_new) / ate_base


def _f(v: float, fmt: str | None = None) -> str:
    """Metres with 2 decimals as the paper, 3 below 1 m (oracle-level errors)."""
    if not math.isfinite(v):
        return "n/a"
    return (fmt or ("{:.3f}" if abs(v) < 1 else "{:.2f}")).format(v)


def table_one(rows, *, reference_threshold: float = _REF, base: str = "MDS", best: str = "MDS+CGRP+H") -> str:
    """Table I layout as Markdown (see the module docstring)."""
    seqs = _sequences(rows)
    methods = _methods(rows)
    rain = [s for s, _, r in seqs if r]
    clear = [s for s, _, r in seqs if not r]
    groups = [("avg. rain", rain)] if rain else []
    if clear and rain:
        groups.append(("avg. clear", clear))
    elif clear:
        groups.append(("avg.", clear))
    head = ["Method"] + [s for s, _, _ in seqs] + [g for g, _ in groups]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    blur = ["Blur index"] + [_f(b, "{:.3f}") for _, b, _ in seqs] + [_f(_mean([b for s, b, _ in seqs if s in g]), "{:.3f}") for _, g in groups]
    lines.append("| " + " | ".join(blur) + " |")
    repeated = any(_repeat(r) > 0 for r in rows)
    per: dict[str, dict[str, list[float]]] = {}  # method -> sequence / group -> the repeats' values
    for m in methods:
        picked = {s: _pick(rows, s, m, reference_threshold) for s, _, _ in seqs}
        reps = {s: _per_repeat(runs) for s, runs in picked.items()}
        per[m] = {s: list(reps[s].values()) for s in reps}
        for g, ss in groups:
            per[m][g] = _avg_per_repeat([reps[s] for s in ss if reps[s]])
        avg = [_stat_cell(per[m][g]) if repeated else _f(_mean(per[m][g])) for g, _ in groups]
        lines.append("| " + " | ".join([m] + [_cell(picked[s]) for s, _, _ in seqs] + avg) + " |")
    if base in per and best in per:
        cols = [s for s, _, _ in seqs] + [g for g, _ in groups]
        cells = []
        for c in cols:
            a, b = per[base][c], per[best][c]
            if repeated:
                v = improvement_percent(_median(a), _median(b))
                cells.append(f"{_f(v, '{:.1f}')} ({_beyond(a, b)})" if math.isfinite(v) else "n/a")
            else:
                cells.append(_f(improvement_percent(_mean(a), _mean(b)), "{:.1f}"))
        lines.append("| " + " | ".join([f"improvement {best} vs {base} (%)"] + cells) + " |")
    return "\n".join(lines) + "\n"


def table_two(rows) -> str:
    """Table II (threshold ablation) layout as Markdown."""
    seqs = _sequences(rows)
    methods = [m for m in _methods(rows) if m != "ORB-VO"]
    cols: list[tuple[str, str, float | None]] = []
    for m in methods:
        thr = sorted({float(r["threshold"]) for r in rows if r["method"] == m and r.get("threshold") is not None})
        if len(thr) > 1:
            cols += [(f"{m} {t:g}", m, t) for t in thr]
        else:
            cols.append((m, m, None))
    head = ["Sequence", "Blur index"] + [c for c, _, _ in cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    repeated = any(_repeat(r) > 0 for r in rows)
    table: dict[str, list[dict[int, float]]] = {c: [] for c, _, _ in cols}
    for s, b, _ in seqs:
        cells = [s, _f(b, "{:.3f}")]
        for c, m, t in cols:
            runs = sorted((r for r in rows if r["sequence"] == s and r["method"] == m and (t is None or r.get("threshold") == t)), key=_repeat)
            if runs:
                table[c].append(_per_repeat(runs))
            cells.append(_cell(runs))
        lines.append("| " + " | ".join(cells) + " |")
    avg = ["average", _f(_mean([b for _, b, _ in seqs]), "{:.3f}")]
    for c, _, _ in cols:
        means = _avg_per_repeat(table[c])
        avg.append(_stat_cell(means) if repeated else _f(_mean(means)))
    lines.append("| " + " | ".join(avg) + " |")
    return "\n".join(lines) + "\n"


def tables_markdown(rows, *, command: str | None = None, reference_threshold: float = _REF) -> str:
    """Both tables with captions (ATE 7-DoF in metres)."""
    parts = ["# Evaluation\n"]
    if command:
        parts.append(f"Command: `{command}`\n")
    parts.append(
        f"## Table I — ATE (m, Sim3-aligned, 7-DoF) per method and sequence\n\nSequences sorted by blur index; "
        f"fixed-threshold methods at threshold {reference_threshold:g}; `-` = tracking lost (length tracked).\n"
    )
    k = len({_repeat(r) for r in rows})
    if k > 1:
        parts.append(
            f"Each cell: the median over {k} repeats [min–max]; repeat k starts k frames later with seeded sensor "
            "noise. Improvement: of the medians, `beyond` when the two methods' ranges do not overlap.\n"
        )
    parts.append(table_one(rows, reference_threshold=reference_threshold))
    parts.append("\n## Table II — keyframe-threshold ablation, ATE (m)\n\nHeuristic methods have a dynamic threshold: one value.\n")
    parts.append(table_two(rows))
    return "\n".join(parts)
