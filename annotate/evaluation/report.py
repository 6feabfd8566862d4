"""Output of evaluation results: one JSON object per clip per line, or a human-readable table."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence

from annotate.evaluation.evaluate import CLIP_METRIC_KEYS, ClipMetrics

_COLUMNS = (  # (key, header, format)
    ("clip_id", "clip", "{}"),
    ("accepted", "acc", "{}"),
    ("stage", "stage", "{}"),
    ("auc3", "AUC@3", "{:.1f}"),
    ("auc5", "AUC@5", "{:.1f}"),
    ("auc30", "AUC@30", "{:.1f}"),
    ("rra5", "RRA@5", "{:.1f}"),
    ("rta5", "RTA@5", "{:.1f}"),
    ("focal_error_pct", "f err %", "{:.2f}"),
    ("registered_fraction", "reg", "{:.3f}"),
    ("delta125", "δ<1.25", "{:.1f}"),
    ("absrel", "AbsRel", "{:.4f}"),
    ("valid_fraction", "valid", "{:.3f}"),
)


def _finite_or_none(v: object) -> object:
    return None if isinstance(v, float) and not math.isfinite(v) else v


def json_lines(results: Sequence[ClipMetrics]) -> str:
    """One JSON object per clip, with exactly the keys of :data:`CLIP_METRIC_KEYS`, newline-terminated."""
    lines = []
    for r in results:
        d = r.to_json_dict()
        assert tuple(d) == CLIP_METRIC_KEYS
        lines.append(json.dumps({k: _finite_or_none(v) for k, v in d.items()}))
    return "".join(f"{ln}\n" for ln in lines)


def _cell(value: object, fmt: str) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return fmt.format(value)


def _mean_row(results: Sequence[ClipMetrics]) -> dict[str, object]:
    row: dict[str, object] = {"clip_id": f"mean ({len(results)} clips)", "accepted": None, "stage": None}
    for key, _, _ in _COLUMNS[3:]:
        vals = [getattr(r, key) for r in results if getattr(r, key) is not None]
        row[key] = sum(vals) / len(vals) if vals else None
    return row


def table(results: Sequence[ClipMetrics]) -> str:
    """A fixed-width table, one row per clip, plus a mean row (over non-empty values) for several clips.
    AUC, RRA, RTA, δ and the focal-length error are percentages; reg and valid are fractions."""
    rows = [{k: getattr(r, k) for k, _, _ in _COLUMNS} for r in results]
    if len(results) > 1:
        rows.append(_mean_row(results))
    cells = [[h for _, h, _ in _COLUMNS]] + [[_cell(row[k], f) for k, _, f in _COLUMNS] for row in rows]
    widths = [max(len(c[i]) for c in cells) for i in range(len(_COLUMNS))]
    lines = [
        "  ".join(c.ljust(w) if i < 3 else c.rjust(w) for i, (c, w) in enumerate(zip(cr, widths, strict=True)))
        for cr in cells
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    if len(results) > 1:
        lines.insert(len(lines) - 1, lines[1])
    return "\n".join(lines) + "\n"
