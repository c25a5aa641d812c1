"""``table.md``: the paper's two table layouts from result rows.

- **Table I** (methods × sequences): ATE 7-DoF (m) per method and sequence, sequences
  sorted by blur index (shown in the first row), the average across rain sequences
  (and across clear ones), and the percentage improvement of MDS+CGRP+H over MDS. A run
  whose tracking failed shows ``-`` and the length it tracked, as the paper's ORB-SLAM3
  row. Methods with a fixed keyframe threshold are shown at `reference_threshold`.
- **Table II** (the threshold ablation, sequences × methods): ATE per threshold for the
  fixed-threshold methods (MDS, MDS+GRP), one value for the heuristic methods (dynamic
  threshold), the blur index, and the average row.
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


def _pick(rows, seq: str, method: str, reference_threshold: float):
    cand = [r for r in rows if r["sequence"] == seq and r["method"] == method]
    if not cand:
        return None
    thr = [r for r in cand if r.get("threshold") is not None]
    if len(thr) <= 1:
        return cand[0]
    return min(thr, key=lambda r: abs(float(r["threshold"]) - reference_threshold))


def _ate(r) -> float:
    if r is None or r.get("tracking_failed"):
        return float("nan")
    return _num(r.get("ate_m"))


def _cell(r) -> str:
    if r is None:
        return ""
    if r.get("tracking_failed"):
        length = r.get("tracked_length_m")
        return "- (%.0f m)" % length if length is not None and math.isfinite(length) else "-"
    v = _num(r.get("ate_m"))
    return _f(v)


def _mean(vals) -> float:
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
    ates: dict[str, dict[str, float]] = {}
    for m in methods:
        picked = {s: _pick(rows, s, m, reference_threshold) for s, _, _ in seqs}
        ates[m] = {s: _ate(r) for s, r in picked.items()}
        avg = [_mean([ates[m][s] for s in g]) for _, g in groups]
        lines.append("| " + " | ".join([m] + [_cell(picked[s]) for s, _, _ in seqs] + [_f(a) for a in avg]) + " |")
    if base in ates and best in ates:
        imp = [improvement_percent(ates[base][s], ates[best][s]) for s, _, _ in seqs]
        imp_avg = [improvement_percent(_mean([ates[base][s] for s in g]), _mean([ates[best][s] for s in g])) for _, g in groups]
        lines.append("| " + " | ".join([f"improvement {best} vs {base} (%)"] + [_f(v, "{:.1f}") for v in imp + imp_avg]) + " |")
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
    table: dict[str, list[float]] = {c: [] for c, _, _ in cols}
    for s, b, _ in seqs:
        cells = [s, _f(b, "{:.3f}")]
        for c, m, t in cols:
            cand = [r for r in rows if r["sequence"] == s and r["method"] == m and (t is None or r.get("threshold") == t)]
            r = cand[0] if cand else None
            table[c].append(_ate(r))
            cells.append(_cell(r))
        lines.append("| " + " | ".join(cells) + " |")
    avg = ["average", _f(_mean([b for _, b, _ in seqs]), "{:.3f}")] + [_f(_mean(table[c])) for c, _, _ in cols]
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
    parts.append(table_one(rows, reference_threshold=reference_threshold))
    parts.append("\n## Table II — keyframe-threshold ablation, ATE (m)\n\nHeuristic methods have a dynamic threshold: one value.\n")
    parts.append(table_two(rows))
    return "\n".join(parts)
