"""``annotate manifest show|stats|validate|compact|query``: read the Parquet manifests directly."""

from __future__ import annotations

import argparse
import datetime as dt
import json
from pathlib import Path
from typing import Any

from annotate.commands.common import add_workdir, workdir_of
from manifests.inspect import column_stats, current_rows, query, stages_in, validate_stage
from manifests.parquet_io import compact


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("manifest", help="show, summarise, validate, compact or query manifests")
    msub = p.add_subparsers(dest="manifest_command", metavar="ACTION", required=True)

    show = msub.add_parser("show", help="print the current row of every clip for a stage")
    add_workdir(show)
    show.add_argument("stage")
    show.add_argument("--columns", help="comma-separated columns to print")
    show.add_argument("--limit", type=int, default=50)
    show.add_argument("--json", action="store_true", help="one JSON object per row")
    show.set_defaults(func=_show)

    stats = msub.add_parser("stats", help="column statistics of a stage's current rows")
    add_workdir(stats)
    stats.add_argument("stage")
    stats.add_argument("--json", action="store_true")
    stats.set_defaults(func=_stats)

    val = msub.add_parser("validate", help="check part files against the declared schema")
    add_workdir(val)
    val.add_argument("stage", nargs="?", help="default: every stage")
    val.add_argument("--json", action="store_true")
    val.set_defaults(func=_validate)

    comp = msub.add_parser("compact", help="merge a stage's part files into one holding only current rows")
    add_workdir(comp)
    comp.add_argument("stage", nargs="?", help="default: every stage")
    comp.set_defaults(func=_compact)

    q = msub.add_parser("query", help='SQL over all stages, e.g. "SELECT status, count(*) FROM ingest GROUP BY status"')
    add_workdir(q)
    q.add_argument("sql")
    q.add_argument("--json", action="store_true", help="print a list of row objects")
    q.set_defaults(func=_query)


def _jsonable(v: Any) -> Any:
    if isinstance(v, dt.datetime | dt.date):
        return v.isoformat()
    if isinstance(v, bytes):
        return v.hex()
    return v


def _print_table(rows: list[dict[str, Any]], columns: list[str]) -> None:
    cells = [[("" if r.get(c) is None else str(_jsonable(r.get(c))))[:48] for c in columns] for r in rows]
    widths = [max([len(c)] + [len(row[i]) for row in cells]) for i, c in enumerate(columns)]
    print("  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True)))
    for row in cells:
        print("  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)))


def _check_stage(workdir: Path, stage: str) -> None:
    from annotate.cli import CLIError

    if stage not in stages_in(workdir):
        raise CLIError(
            f"{workdir} has no manifest for stage {stage!r}; present: {', '.join(stages_in(workdir)) or 'none'}"
        )


def _show(args: argparse.Namespace) -> int:
    workdir = workdir_of(args)
    _check_stage(workdir, args.stage)
    rows = current_rows(workdir, args.stage).to_pylist()[: args.limit]
    if args.json:
        for r in rows:
            print(json.dumps({k: _jsonable(v) for k, v in r.items()}))
        return 0
    default = ["clip_id", "status", "reason", "error_type", "seconds", "source"]
    columns = args.columns.split(",") if args.columns else default
    for r in rows:
        r["clip_id"] = r["clip_id"][:8]
    _print_table(rows, columns)
    return 0


def _stats(args: argparse.Namespace) -> int:
    workdir = workdir_of(args)
    _check_stage(workdir, args.stage)
    stats = column_stats(current_rows(workdir, args.stage))
    if args.json:
        print(json.dumps(stats, default=_jsonable))
    else:
        _print_table(stats, ["column", "type", "nulls", "min", "max", "mean", "distinct"])
    return 0


def _validate(args: argparse.Namespace) -> int:
    workdir = workdir_of(args, shift="stage")
    stages = [args.stage] if args.stage else stages_in(workdir)
    reports = [validate_stage(workdir, s) for s in stages]
    bad = any(r.problems for r in reports)
    if args.json:
        print(json.dumps([r.__dict__ for r in reports]))
    else:
        for r in reports:
            state = "ok" if not r.problems else f"{len(r.problems)} problem(s)"
            print(
                f"{r.stage}: {r.files} file(s), {r.rows} row(s), {r.current_rows} current, {r.superseded_rows} superseded: {state}"
            )
            for p in r.problems[:20]:
                print(f"  {p}")
    return 1 if bad else 0


def _compact(args: argparse.Namespace) -> int:
    workdir = workdir_of(args, shift="stage")
    for stage in [args.stage] if args.stage else stages_in(workdir):
        files, rows = compact(workdir, stage)
        print(f"{stage}: {files} file(s) -> 1, {rows} row(s)")
    return 0


def _query(args: argparse.Namespace) -> int:
    from annotate.cli import CLIError

    try:
        table = query(workdir_of(args), args.sql)
    except Exception as exc:  # duckdb raises its own error hierarchy for bad SQL
        raise CLIError(f"query failed: {exc}") from exc
    rows = table.to_pylist()
    if args.json:
        print(json.dumps([{k: _jsonable(v) for k, v in r.items()} for r in rows]))
    else:
        _print_table(rows, table.column_names)
    return 0
