"""Atomic Parquet part files and the latest-row reader.

Layout: ``<workdir>/manifests/<stage>/part-<utc>-<host>-<pid>-<seq>.parquet``. A part file is written
to a temporary name in the same directory, fsynced and renamed, so a reader (or a run killed with
SIGKILL) only ever sees complete files. Rows are never updated in place: a later row for the same
(clip_id, config_hash) supersedes an earlier one.
"""

from __future__ import annotations

import itertools
import os
import socket
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from manifests.schema import SchemaError, get_schema, type_problem, validate_row

_SEQ = itertools.count()


def manifest_dir(workdir: Path, stage: str) -> Path:
    return Path(workdir) / "manifests" / stage


def fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def rows_to_table(rows: Sequence[Mapping[str, object]], schema: pa.Schema) -> pa.Table:
    """``rows`` as a table of ``schema``; a :class:`SchemaError` naming the stage and the column when a row
    has a column the schema lacks or a value its column's type cannot hold."""
    for row in rows:
        validate_row(row, schema)
    try:
        return pa.Table.from_pylist([dict(r) for r in rows], schema=schema)
    except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError) as exc:
        stage = (schema.metadata or {}).get(b"stage", b"?").decode()
        raise SchemaError(type_problem(rows, schema) or f"rows do not match schema of {stage!r}: {exc}") from exc


def write_part(workdir: Path, stage: str, rows: Sequence[Mapping[str, object]]) -> Path | None:
    """Validate ``rows`` against the stage schema and write them as one new part file, atomically."""
    if not rows:
        return None
    schema = get_schema(stage)
    table = rows_to_table(rows, schema)
    out_dir = manifest_dir(workdir, stage)
    out_dir.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
    name = f"part-{stamp}-{socket.gethostname()}-{os.getpid()}-{next(_SEQ):06d}.parquet"
    final = out_dir / name
    tmp = out_dir / f".{name}.tmp"
    with open(tmp, "wb") as fh:
        pq.write_table(table, fh, compression="zstd")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, final)
    fsync_dir(out_dir)
    return final


def part_files(workdir: Path, stage: str) -> list[Path]:
    d = manifest_dir(workdir, stage)
    if not d.is_dir():
        return []
    return sorted(p for p in d.glob("part-*.parquet") if p.is_file())


def read_parts(workdir: Path, stage: str, *, validate: bool = True) -> pa.Table:
    """All rows ever written for ``stage`` (superseded ones included), schema-checked."""
    schema = get_schema(stage)
    tables = []
    for path in part_files(workdir, stage):
        table = pq.read_table(path)
        if not table.schema.remove_metadata().equals(schema.remove_metadata()):
            if validate and not _is_older_subset(table.schema, schema):
                raise SchemaError(f"{path}: schema differs from the declared schema of {stage!r}")
            table = table.select([n for n in schema.names if n in table.schema.names])
            table = table.cast(pa.schema([schema.field(n) for n in table.schema.names]))
            for name in schema.names:  # columns added since the part was written read as nulls
                if name not in table.schema.names:
                    table = table.append_column(schema.field(name), pa.nulls(table.num_rows, schema.field(name).type))
            table = table.select(schema.names)
        tables.append(table.replace_schema_metadata(schema.metadata))
    if not tables:
        return schema.empty_table()
    return pa.concat_tables(tables)


def _is_older_subset(found: pa.Schema, declared: pa.Schema) -> bool:
    """True when ``found`` (a part written by an earlier version) has only declared columns, with the
    declared types, and every declared column it lacks is nullable: such a part is read with nulls."""
    for f in found:
        if declared.get_field_index(f.name) < 0 or not declared.field(f.name).type.equals(f.type):
            return False
    return all(f.nullable for f in declared if found.get_field_index(f.name) < 0)


def latest_rows(table: pa.Table) -> pa.Table:
    """Keep the newest row (by ``started_at``, then file order) per (clip_id, config_hash)."""
    if table.num_rows == 0:
        return table
    idx = pa.array(range(table.num_rows), pa.int64())
    t = table.append_column("__order", idx)
    t = t.sort_by([("started_at", "ascending"), ("__order", "ascending")])
    keys = [f"{c}\x00{h}" for c, h in zip(t["clip_id"].to_pylist(), t["config_hash"].to_pylist(), strict=True)]
    last: dict[str, int] = {}
    for i, k in enumerate(keys):
        last[k] = i
    keep = sorted(last.values())
    t = t.take(pa.array(keep, pa.int64())).drop_columns(["__order"])
    return t.sort_by([("clip_id", "ascending"), ("config_hash", "ascending")])


def read_latest(workdir: Path, stage: str, config_hash: str | None = None) -> pa.Table:
    """The current rows of ``stage``: one per (clip_id, config_hash), optionally for one config."""
    table = latest_rows(read_parts(workdir, stage))
    if config_hash is not None and table.num_rows:
        table = table.filter(pc.equal(table["config_hash"], config_hash))
    return table


def compact(workdir: Path, stage: str) -> tuple[int, int]:
    """Rewrite a stage's part files as one file holding only the latest rows.

    Returns (files before, rows kept). The new file is in place before the old ones are removed,
    so a crash in between leaves duplicates that :func:`latest_rows` resolves.
    """
    old = part_files(workdir, stage)
    if len(old) <= 1:
        return len(old), read_latest(workdir, stage).num_rows
    table = read_latest(workdir, stage)
    new = write_part(workdir, stage, table.to_pylist())
    for p in old:
        if p != new:
            p.unlink()
    fsync_dir(manifest_dir(workdir, stage))
    return len(old), table.num_rows
