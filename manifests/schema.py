"""Manifest schemas: the common columns every stage writes, and a registry of per-stage schemas.

A manifest row is one (clip, stage, config_hash) outcome. Every stage's schema is the common
columns below followed by that stage's own columns, registered with :func:`register_schema`. A built-in
stage declares its columns in ``stages/<name>/schema.py``, a module that imports only pyarrow and
``manifests``: :func:`discover_schemas` imports them all (the registry's readers call it on first use),
so readers and writers agree without importing stage code. A plugin registers its own.
"""

from __future__ import annotations

import enum
import importlib
import numbers
from collections.abc import Iterable, Mapping, Sequence

import pyarrow as pa

from manifests.discovery import BUILTIN_PACKAGE, find_modules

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
_DISCOVERED: set[str] = set()  # packages whose schema modules have been imported


def register_schema(stage: str, fields: Iterable[pa.Field], version: int = SCHEMA_VERSION) -> pa.Schema:
    """Declare (or re-declare identically) the schema of ``stage`` at ``version``; returns it."""
    schema = stage_schema(stage, fields, version)
    old = _REGISTRY.get(stage)
    if old is not None and not old.equals(schema, check_metadata=True):
        raise SchemaError(f"stage {stage!r} already has a different schema: {'; '.join(differences(old, schema))}")
    _REGISTRY[stage] = schema
    return schema


def differences(old: pa.Schema, new: pa.Schema) -> list[str]:
    """What ``new`` changes in ``old``, one phrase per column (and one for the schema version)."""
    out = [f"column {n!r} dropped" for n in old.names if n not in new.names]
    out += [f"column {f.name!r} ({f.type}) added" for f in new if f.name not in old.names]
    out += [
        f"column {f.name!r} is {_kind(f)}, not {_kind(old.field(f.name))}"
        for f in new
        if f.name in old.names and not f.equals(old.field(f.name))
    ]
    if schema_version(old) != schema_version(new):
        out.append(f"schema version {schema_version(new)}, not {schema_version(old)}")
    if not out and old.names != new.names:
        out.append("columns in another order")
    return out or ["metadata differs"]


def _kind(f: pa.Field) -> str:
    return f"{f.type}" if f.nullable else f"{f.type} not null"


def declare_stage_schema(stage: str, schema: pa.Schema) -> pa.Schema:
    """Register the full ``schema`` a stage class carries under ``stage``, after the built-in schemas: a
    :class:`SchemaError` naming the stage and the columns when it is not the one declared for ``stage``."""
    _discovered()
    fields = [f for f in schema if f.name not in COMMON_NAMES]
    return register_schema(stage, fields, schema_version(schema))


def discover_schemas(package: str = BUILTIN_PACKAGE) -> list[str]:
    """Import every ``<package>.<name>.schema`` module (each registers its stage's schema) and return their
    names; the modules are imported once per process."""
    modules = find_modules(package, "schema")
    for module in modules:
        importlib.import_module(module)
    _DISCOVERED.add(package)
    return modules


def _discovered() -> None:
    if BUILTIN_PACKAGE not in _DISCOVERED:
        discover_schemas()


def get_schema(stage: str) -> pa.Schema:
    _discovered()
    try:
        return _REGISTRY[stage]
    except KeyError:
        raise SchemaError(f"no manifest schema registered for stage {stage!r}") from None


def schema_version(schema: pa.Schema) -> int:
    """The ``schema_version`` a stage's rows carry (from the schema's metadata)."""
    return int(schema.metadata[b"schema_version"])


def registered_stages() -> list[str]:
    _discovered()
    return sorted(_REGISTRY)


def validate_row(row: Mapping[str, object], schema: pa.Schema) -> None:
    """Check that ``row`` has exactly the schema's columns and legal values. Types are checked on conversion
    to Arrow (:func:`type_problem` names the column), except the one Arrow lets through with a loss: a
    fractional number in an integer column."""
    names = set(schema.names)
    extra = set(row) - names
    missing = {n for n in names if n not in row and not schema.field(n).nullable}
    if extra or missing:
        raise SchemaError(
            f"row for stage {row.get('stage')!r}: unknown columns {sorted(extra)}, "
            f"missing required columns {sorted(missing)}"
        )
    for f in schema:
        if pa.types.is_integer(f.type) and _fractional(row.get(f.name)):
            raise SchemaError(
                f"row for stage {row.get('stage')!r}: column {f.name!r} ({f.type}) cannot hold {row[f.name]!r}"
            )
    status = row.get("status")
    if status not in {s.value for s in Status}:
        raise SchemaError(f"bad status {status!r}")
    if status == Status.FAILED.value and not row.get("error"):
        raise SchemaError("a failed row must carry an error message")


def _fractional(value: object) -> bool:
    """A real number that is not a whole one (Arrow would truncate it into an integer column)."""
    if not isinstance(value, numbers.Real) or isinstance(value, numbers.Integral):
        return False
    return not float(value).is_integer()


def type_problem(rows: Sequence[Mapping[str, object]], schema: pa.Schema) -> str | None:
    """The first value of ``rows`` that a column of ``schema`` cannot hold, as "row for stage …: column …
    (type) cannot hold …: <Arrow's reason>"; None when every value converts."""
    for f in schema:
        for row in rows:
            value = row.get(f.name)
            try:
                pa.array([value], type=f.type)
            except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError) as exc:
                return f"row for stage {row.get('stage')!r}: column {f.name!r} ({f.type}) cannot hold {value!r}: {exc}"
    return None
