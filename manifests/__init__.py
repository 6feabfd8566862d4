"""Parquet manifests: declared schemas, atomic part files, latest-row reads, resume logic, queries.

This package is the bottom layer: it imports nothing from ``stages``, ``classifiers`` or ``annotate``.
"""

from manifests.parquet_io import compact, read_latest, read_parts, write_part
from manifests.schema import (
    COMMON_FIELDS,
    SCHEMA_VERSION,
    TIMING_COLUMNS,
    SchemaError,
    Status,
    get_schema,
    register_schema,
)

__all__ = [
    "COMMON_FIELDS",
    "SCHEMA_VERSION",
    "TIMING_COLUMNS",
    "SchemaError",
    "Status",
    "compact",
    "get_schema",
    "read_latest",
    "read_parts",
    "register_schema",
    "write_part",
]
