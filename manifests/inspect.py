"""Reading manifests for people and scripts: per-stage status, column statistics, validation and SQL.

``stages_in(workdir)`` lists the stages that have part files; their schemas must be registered (the
built-ins' are found on first use, :func:`manifests.schema.discover_schemas`; a plugin registers its own).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc

from manifests.parquet_io import latest_rows, manifest_dir, part_files, read_parts
from manifests.schema import TIMING_COLUMNS, SchemaError, get_schema, registered_stages


def stages_in(workdir: Path, order: Sequence[str] = ()) -> list[str]:
    """Stages with part files: those named in ``order`` first, in its order (e.g. the DAG's), then the
    others with a registered schema, then the rest, alphabetically."""
    root = Path(workdir) / "manifests"
    if not root.is_dir():
        return []
    present = {p.name for p in root.iterdir() if p.is_dir() and part_files(workdir, p.name)}
    first = [s for s in order if s in present]
    known = [s for s in registered_stages() if s in present and s not in first]
    return first + known + sorted(present - set(first) - set(known))


def current_rows(workdir: Path, stage: str) -> pa.Table:
    """Per clip the most recent row of ``stage`` (whatever its config hash): the clip's current state."""
    table = latest_rows(read_parts(workdir, stage))
    if table.num_rows == 0:
        return table
    t = table.sort_by([("clip_id", "ascending"), ("started_at", "ascending")])
    ids = t["clip_id"].to_pylist()
    keep = [i for i in range(len(ids)) if i + 1 == len(ids) or ids[i + 1] != ids[i]]
    return t.take(pa.array(keep, pa.int64()))


@dataclass(frozen=True)
class ReasonCount:
    """Rows of one status that share a reason code (None: rows written before codes existed), with the
    readable reason (or error) of the first of them as an example."""

    code: str | None
    status: str
    count: int
    example: str


@dataclass(frozen=True)
class StageStatus:
    stage: str
    ok: int
    rejected: int
    failed: int
    seconds: float
    top_failures: list[tuple[str, int]]
    top_rejections: list[tuple[str, int]]
    top_reasons: list[ReasonCount]  # failed and rejected rows by code, most frequent first


def stage_status(workdir: Path, stage: str, top: int = 3) -> StageStatus:
    rows = current_rows(workdir, stage).to_pylist()
    counts = Counter(r["status"] for r in rows)
    fails = Counter(f"{r['error_type']}: {r['error']}"[:160] for r in rows if r["status"] == "failed")
    rejs = Counter((r["reason"] or "")[:160] for r in rows if r["status"] == "rejected")
    by_code: Counter = Counter()
    example: dict[tuple[str | None, str], str] = {}
    for r in rows:
        if r["status"] in ("failed", "rejected"):
            key = (r["reason_code"], r["status"])
            by_code[key] += 1
            text = f"{r['error_type']}: {r['error']}" if r["status"] == "failed" else r["reason"] or ""
            example.setdefault(key, text[:160])
    reasons = [ReasonCount(code, status, n, example[(code, status)]) for (code, status), n in by_code.most_common(top)]
    return StageStatus(
        stage,
        counts["ok"],
        counts["rejected"],
        counts["failed"],
        round(sum(r["seconds"] for r in rows), 3),
        fails.most_common(top),
        rejs.most_common(top),
        reasons,
    )


def initialiser_use(workdir: Path) -> dict[str, dict[str, int]]:
    """Per reason the sfm initialiser ran (``init_reason``), the clips' current sfm statuses and counts, e.g.
    ``{"focal_unobservable": {"ok": 3, "rejected": 1}}``; empty when it never ran."""
    if "sfm" not in stages_in(workdir):
        return {}
    out: dict[str, dict[str, int]] = {}
    for r in current_rows(workdir, "sfm").to_pylist():
        if r.get("init_reason"):
            by_status = out.setdefault(r["init_reason"], {})
            by_status[r["status"]] = by_status.get(r["status"], 0) + 1
    return out


def column_stats(table: pa.Table) -> list[dict[str, Any]]:
    """Per column: type, nulls, and min / max / mean for numbers or distinct count for strings."""
    out = []
    for name in table.column_names:
        col = table[name]
        entry: dict[str, Any] = {"column": name, "type": str(col.type), "nulls": col.null_count}
        if pa.types.is_integer(col.type) or pa.types.is_floating(col.type):
            if col.null_count < len(col):
                mm = pc.min_max(col)
                entry.update(min=mm["min"].as_py(), max=mm["max"].as_py(), mean=pc.mean(col).as_py())
        elif pa.types.is_string(col.type) or pa.types.is_boolean(col.type):
            entry["distinct"] = len(pc.unique(col))
        out.append(entry)
    return out


@dataclass(frozen=True)
class ValidationReport:
    stage: str
    files: int
    rows: int
    current_rows: int
    superseded_rows: int
    problems: list[str]


def validate_stage(workdir: Path, stage: str) -> ValidationReport:
    """Check every part file of ``stage`` against its declared schema, plus row-level invariants."""
    problems: list[str] = []
    files = part_files(workdir, stage)
    try:
        schema = get_schema(stage)
    except SchemaError as exc:
        return ValidationReport(stage, len(files), 0, 0, 0, [str(exc)])
    stray = [
        p.name
        for p in manifest_dir(workdir, stage).glob("*")
        if p.is_file() and p not in files and not p.name.startswith(".")
    ]
    if stray:
        problems.append(f"unexpected files: {stray[:5]}")
    try:
        table = read_parts(workdir, stage, validate=True)
    except SchemaError as exc:
        return ValidationReport(stage, len(files), 0, 0, 0, [str(exc)])
    latest = latest_rows(table)
    for r in latest.to_pylist():
        if r["stage"] != stage:
            problems.append(f"row of stage {r['stage']!r} in {stage!r} manifest")
        if r["status"] not in ("ok", "rejected", "failed"):
            problems.append(f"clip {r['clip_id']}: bad status {r['status']!r}")
        if r["status"] == "failed" and not r["error"]:
            problems.append(f"clip {r['clip_id']}: failed without an error message")
        if r["artifact_dir"] and not (Path(workdir) / r["artifact_dir"]).is_dir():
            problems.append(f"clip {r['clip_id']}: artifact dir {r['artifact_dir']} is missing")
        if r["schema_version"] != int(schema.metadata[b"schema_version"]):
            problems.append(f"clip {r['clip_id']}: schema_version {r['schema_version']}")
    return ValidationReport(
        stage, len(files), table.num_rows, latest.num_rows, table.num_rows - latest.num_rows, problems
    )


def comparable(table: pa.Table, drop: Sequence[str] = TIMING_COLUMNS) -> list[dict[str, Any]]:
    """Rows without timing columns, sorted: two runs of the same work compare equal through this."""
    t = table.drop_columns([c for c in drop if c in table.column_names])
    rows = t.to_pylist()
    return sorted(rows, key=lambda r: (r["clip_id"], r["config_hash"]))


def query(workdir: Path, sql: str) -> pa.Table:
    """Run SQL over every stage's latest rows; each stage is a table named after it."""
    import duckdb

    con = duckdb.connect()
    try:
        for stage in stages_in(workdir):
            con.register(stage, latest_rows(read_parts(workdir, stage)))
        result = con.sql(sql)
        if result is None:
            raise ValueError("the statement returned no rows (only queries are supported)")
        return result.to_arrow_table()
    finally:
        con.close()
