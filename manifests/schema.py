"""Manifest schemas: the common columns every stage writes, and a registry of per-stage schemas.

A manifest row is one (clip, stage, config_hash) outcome. Every stage's schema is the common
columns below followed by that stage's own columns; it is declared here (or registered here by a
stage that lives outside this repo) so that readers and writers agree without importing stages.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping

import pyarrow as pa

#: Schema version of a stage that declares none of its own.
SCHEMA_VERSION = 2

#: Columns that differ between two runs of the same work; ignored when comparing runs.
TIMING_COLUMNS = ("started_at", "seconds", "host")


class Status(enum.StrEnum):
    """Outcome of one stage on one clip."""

    OK = "ok"
    REJECTED = "rejected"  # a verdict: the clip is not good enough; final, never retried
    FAILED = "failed"  # an error: retried on the next run


COMMON_FIELDS: tuple[pa.Field, ...] = (
    pa.field("schema_version", pa.int32(), nullable=False),
    pa.field("clip_id", pa.string(), nullable=False),
    pa.field("stage", pa.string(), nullable=False),
    pa.field("stage_version", pa.int32(), nullable=False),
    pa.field("config_hash", pa.string(), nullable=False),
    pa.field("source", pa.string(), nullable=False),
    pa.field("status", pa.string(), nullable=False),
    pa.field("reason", pa.string()),
    # stable code of a rejection or failure, "<stage>.<what>" (e.g. sfm.focal_sensitivity); null on most ok rows
    pa.field("reason_code", pa.string()),
    pa.field("error_type", pa.string()),
    pa.field("error", pa.string()),
    pa.field("artifact_dir", pa.string()),  # relative to the workdir; null when nothing was written
    pa.field("started_at", pa.timestamp("us", tz="UTC"), nullable=False),
    pa.field("seconds", pa.float64(), nullable=False),
    pa.field("host", pa.string(), nullable=False),
)

COMMON_NAMES = frozenset(f.name for f in COMMON_FIELDS)


class SchemaError(ValueError):
    """A row or a Parquet file does not match the declared schema of its stage."""


def stage_schema(stage: str, fields: Iterable[pa.Field], version: int = SCHEMA_VERSION) -> pa.Schema:
    """The full schema of a stage: common columns, then the stage's own ``fields``; ``version`` (the rows'
    ``schema_version``) goes up when the stage's columns change."""
    own = list(fields)
    clash = [f.name for f in own if f.name in COMMON_NAMES]
    if clash:
        raise SchemaError(f"stage {stage!r} redeclares common columns {clash}")
    meta = {b"stage": stage.encode(), b"schema_version": str(version).encode()}
    return pa.schema(list(COMMON_FIELDS) + own, metadata=meta)


_REGISTRY: dict[str, pa.Schema] = {}


def register_schema(stage: str, fields: Iterable[pa.Field], version: int = SCHEMA_VERSION) -> pa.Schema:
    """Declare (or re-declare identically) the schema of ``stage`` at ``version``; returns it."""
    schema = stage_schema(stage, fields, version)
    old = _REGISTRY.get(stage)
    if old is not None and not old.equals(schema, check_metadata=True):
        raise SchemaError(f"stage {stage!r} already has a different schema (columns or version)")
    _REGISTRY[stage] = schema
    return schema


def get_schema(stage: str) -> pa.Schema:
    try:
        return _REGISTRY[stage]
    except KeyError:
        raise SchemaError(f"no manifest schema registered for stage {stage!r}") from None


def schema_version(schema: pa.Schema) -> int:
    """The ``schema_version`` a stage's rows carry (from the schema's metadata)."""
    return int(schema.metadata[b"schema_version"])


def registered_stages() -> list[str]:
    return sorted(_REGISTRY)


def validate_row(row: Mapping[str, object], schema: pa.Schema) -> None:
    """Check that ``row`` has exactly the schema's columns and legal values (types are checked on
    conversion to Arrow)."""
    names = set(schema.names)
    extra = set(row) - names
    missing = {n for n in names if n not in row and not schema.field(n).nullable}
    if extra or missing:
        raise SchemaError(
            f"row for stage {row.get('stage')!r}: unknown columns {sorted(extra)}, "
            f"missing required columns {sorted(missing)}"
        )
    status = row.get("status")
    if status not in {s.value for s in Status}:
        raise SchemaError(f"bad status {status!r}")
    if status == Status.FAILED.value and not row.get("error"):
        raise SchemaError("a failed row must carry an error message")
