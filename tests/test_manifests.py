"""Manifest schemas, atomic part files, latest-row reads, validation and SQL queries."""

from __future__ import annotations

import datetime as dt

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from manifests.inspect import query, validate_stage
from manifests.parquet_io import compact, part_files, read_latest, read_parts, write_part
from manifests.schema import SCHEMA_VERSION, SchemaError, get_schema, register_schema

SCHEMA = register_schema("toy", [pa.field("value", pa.float64()), pa.field("label", pa.string())])


def _row(clip: str, h: str = "h1", status: str = "ok", value: float = 1.0, t: int = 0, **kw):
    row = {
        "schema_version": SCHEMA_VERSION,
        "clip_id": clip,
        "stage": "toy",
        "stage_version": 1,
        "config_hash": h,
        "source": f"videos/{clip}.mp4",
        "status": status,
        "reason": None,
        "error_type": None,
        "error": None if status != "failed" else "boom",
        "artifact_dir": None,
        "started_at": dt.datetime(2026, 1, 1, tzinfo=dt.UTC) + dt.timedelta(seconds=t),
        "seconds": 0.5,
        "host": "h",
        "value": value,
        "label": "x",
    }
    row.update(kw)
    return row


def test_schema_has_common_columns_and_version():
    s = get_schema("toy")
    assert s.names[:3] == ["schema_version", "clip_id", "stage"]
    assert s.metadata[b"schema_version"] == str(SCHEMA_VERSION).encode()
    assert {"config_hash", "status", "reason", "error", "started_at", "seconds", "host", "artifact_dir"} <= set(s.names)


def test_redeclaring_a_different_schema_is_an_error():
    with pytest.raises(SchemaError):
        register_schema("toy", [pa.field("value", pa.int64())])
    with pytest.raises(SchemaError):
        register_schema("toy2", [pa.field("status", pa.string())])
    fields = [pa.field("value", pa.float64()), pa.field("label", pa.string())]
    with pytest.raises(SchemaError, match="version"):  # the same columns at another schema version
        register_schema("toy", fields, version=SCHEMA_VERSION + 1)
    assert register_schema("toy", fields) == SCHEMA


def test_write_rejects_unknown_columns_wrong_types_and_bad_status(tmp_path):
    with pytest.raises(SchemaError, match="unknown columns"):
        write_part(tmp_path, "toy", [_row("a", extra=1)])
    with pytest.raises(SchemaError):
        write_part(tmp_path, "toy", [_row("a", value="not a number")])
    with pytest.raises(SchemaError, match="status"):
        write_part(tmp_path, "toy", [_row("a", status="maybe")])
    with pytest.raises(SchemaError, match="error message"):
        write_part(tmp_path, "toy", [_row("a", status="failed", error=None)])
    assert part_files(tmp_path, "toy") == []  # nothing half-written


def test_latest_row_per_clip_and_config(tmp_path):
    write_part(tmp_path, "toy", [_row("a", status="failed", t=0), _row("b", value=2.0, t=1)])
    write_part(tmp_path, "toy", [_row("a", value=3.0, t=5), _row("a", h="h2", value=9.0, t=6)])
    assert read_parts(tmp_path, "toy").num_rows == 4
    latest = read_latest(tmp_path, "toy")
    got = {(r["clip_id"], r["config_hash"]): (r["status"], r["value"]) for r in latest.to_pylist()}
    assert got == {("a", "h1"): ("ok", 3.0), ("b", "h1"): ("ok", 2.0), ("a", "h2"): ("ok", 9.0)}
    assert read_latest(tmp_path, "toy", "h2").num_rows == 1


def test_part_files_are_renamed_into_place(tmp_path):
    path = write_part(tmp_path, "toy", [_row("a")])
    assert path.name.startswith("part-") and path.suffix == ".parquet"
    assert not list(path.parent.glob(".*tmp"))
    assert pq.read_table(path).num_rows == 1


def test_read_rejects_a_foreign_schema(tmp_path):
    d = tmp_path / "manifests" / "toy"
    d.mkdir(parents=True)
    pq.write_table(pa.table({"clip_id": ["a"]}), d / "part-x.parquet")
    with pytest.raises(SchemaError):
        read_parts(tmp_path, "toy")
    assert validate_stage(tmp_path, "toy").problems


def test_parts_of_an_older_schema_read_with_new_columns_null(tmp_path):
    """A stage that gained a (nullable) column still reads the parts its earlier version wrote."""
    d = tmp_path / "manifests" / "toy"
    d.mkdir(parents=True)
    old = pa.schema([f for f in SCHEMA if f.name != "label"])
    row = {k: v for k, v in _row("a", value=2.5).items() if k != "label"}
    pq.write_table(pa.Table.from_pylist([row], schema=old), d / "part-old.parquet")
    write_part(tmp_path, "toy", [_row("b", t=1)])
    got = {r["clip_id"]: r for r in read_latest(tmp_path, "toy").to_pylist()}
    assert got["a"]["value"] == 2.5 and got["a"]["label"] is None
    assert got["b"]["label"] == "x"
    assert not validate_stage(tmp_path, "toy").problems
    retyped = pa.schema([f if f.name != "value" else pa.field("value", pa.string()) for f in old])
    pq.write_table(pa.Table.from_pylist([{**row, "value": "2.5"}], schema=retyped), d / "part-retyped.parquet")
    with pytest.raises(SchemaError):  # a changed type is not an older version: refuse
        read_parts(tmp_path, "toy")


def test_compact_keeps_only_current_rows(tmp_path):
    for t in range(4):
        write_part(tmp_path, "toy", [_row("a", value=float(t), t=t), _row(f"c{t}", t=t)])
    before = read_latest(tmp_path, "toy").to_pylist()
    files, rows = compact(tmp_path, "toy")
    assert (files, rows) == (4, 5)
    assert len(part_files(tmp_path, "toy")) == 1
    assert read_latest(tmp_path, "toy").to_pylist() == before
    report = validate_stage(tmp_path, "toy")
    assert report.problems == [] and report.superseded_rows == 0 and report.current_rows == 5


def test_query_sees_each_stage_as_a_table(tmp_path):
    write_part(tmp_path, "toy", [_row("a"), _row("b", status="rejected"), _row("c", status="rejected")])
    table = query(tmp_path, "SELECT status, count(*) AS n FROM toy GROUP BY status ORDER BY status")
    assert table.to_pylist() == [{"status": "ok", "n": 1}, {"status": "rejected", "n": 2}]
