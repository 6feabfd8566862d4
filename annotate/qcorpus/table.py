"""The corpus table, ``corpus.parquet``: one row per clip and pipeline variant (item facts, where the pipeline
stopped, GT accuracy, label, the quality features), written whole and atomically after every batch.

Perturbed copies (``augmented`` true) are rows too: features of a GT reconstruction corrupted by
:mod:`classifiers.perturb`, their label from the corruption's severity.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from classifiers.features import FEATURE_SCHEMA

__all__ = ["CORPUS_FILE", "CORPUS_SCHEMA", "read_corpus", "write_corpus"]

CORPUS_FILE = "corpus.parquet"

CORPUS_SCHEMA = pa.schema(
    [
        pa.field("name", pa.string(), nullable=False),
        pa.field("source", pa.string(), nullable=False),
        pa.field("group", pa.string(), nullable=False),
        pa.field("kind", pa.string(), nullable=False),
        pa.field("seed", pa.int64()),
        pa.field("n_frames", pa.int64()),
        pa.field("width", pa.int64()),
        pa.field("height", pa.int64()),
        pa.field("crf", pa.int64()),
        pa.field("augmented", pa.bool_(), nullable=False),
        pa.field("variant", pa.string(), nullable=False),
        pa.field("clip_id", pa.string()),
        pa.field("stage", pa.string()),
        pa.field("status", pa.string()),
        pa.field("reason_code", pa.string()),
        pa.field("has_features", pa.bool_()),
        pa.field("rules_accept", pa.bool_()),
        pa.field("auc3", pa.float64()),
        pa.field("auc30", pa.float64()),
        pa.field("delta125", pa.float64()),
        pa.field("registered_fraction", pa.float64()),
        pa.field("gt_good", pa.bool_()),
        pa.field("label", pa.int64()),
        pa.field("seconds", pa.float64()),
        *(pa.field(f"f_{n}", pa.float64()) for n in FEATURE_SCHEMA.names),
    ],
    metadata={"feature_schema_version": str(FEATURE_SCHEMA.version)},
)


def _column(row: dict[str, Any], name: str) -> Any:
    return row.get(name[2:]) if name.startswith("f_") else row.get(name)


def write_corpus(path: str | Path, rows: Sequence[dict[str, Any]]) -> Path:
    """Write ``rows`` (features under their schema names) to ``path`` atomically."""
    path = Path(path)
    table = pa.table({f.name: pa.array([_column(r, f.name) for r in rows], f.type) for f in CORPUS_SCHEMA})
    table = table.cast(CORPUS_SCHEMA)
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
    pq.write_table(table, tmp)
    os.replace(tmp, path)
    return path


def read_corpus(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a corpus table, features under their schema names (NaN for null)."""
    path = Path(path)
    if not path.is_file():
        return []
    table = pq.read_table(path)
    version = (table.schema.metadata or {}).get(b"feature_schema_version", b"").decode()
    if version != str(FEATURE_SCHEMA.version):
        from classifiers.features import SchemaMismatchError

        raise SchemaMismatchError(f"{path}: feature schema v{version}, expected v{FEATURE_SCHEMA.version}")
    if "variant" not in table.column_names:  # a table of default-variant rows only
        table = table.append_column("variant", pa.array(["default"] * table.num_rows, pa.string()))
    out = []
    for r in table.to_pylist():
        row = {k: v for k, v in r.items() if not k.startswith("f_")}
        row.update({k[2:]: float("nan") if v is None else v for k, v in r.items() if k.startswith("f_")})
        out.append(row)
    return out
