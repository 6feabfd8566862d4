"""Parquet manifests: declared schemas, atomic part files, latest-row reads, resume logic, queries.

This package is the bottom layer: it imports nothing from ``stages``, ``classifiers`` or ``annotate`` but the
built-in stages' schema modules (``stages/<name>/schema.py``, declarations that import only pyarrow and this
package), which :func:`discover_schemas` finds by scanning ``stages``.
"""

from manifests.parquet_io import compact, read_latest, read_parts, write_part
from manifests.schema import (
    COMMON_FIELDS,
    SCHEMA_VERSION,
    TIMING_COLUMNS,
    SchemaError,
    Status,
    discover_schemas,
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
    "discover_schemas",
    "get_schema",
    "read_latest",
    "read_parts",
    "register_schema",
    "write_part",
]
