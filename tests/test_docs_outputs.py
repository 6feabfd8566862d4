"""docs/outputs.md's manifest tables list exactly the declared columns, with their types and schema versions,
so the document cannot drift from the schemas."""

from __future__ import annotations

import re
from pathlib import Path

import pyarrow as pa

from manifests.schema import COMMON_FIELDS, discover_schemas, get_schema, schema_version

DOC = Path(__file__).resolve().parents[1] / "docs" / "outputs.md"
#: every built-in stage: the packages stages/<name>/ that declare a schema.py
STAGES = tuple(module.split(".")[1] for module in discover_schemas())


def type_name(t: pa.DataType) -> str:
    if pa.types.is_timestamp(t):
        return "timestamp (UTC)"
    if pa.types.is_list(t):
        return f"list<{type_name(t.value_type)}>"
    return {"float": "double", "halffloat": "half"}.get(str(t), str(t))


def table_after(heading: str, text: str) -> list[tuple[str, str]]:
    """(column, type) rows of the first table after ``heading``."""
    start = text.index(heading)
    rows = []
    for line in text[start:].splitlines()[1:]:
        if line.startswith("#"):
            break
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 2 and "`" in cells[0]:  # one column, or a list of columns of one type
            rows += [(name, cells[1]) for name in re.findall(r"`([^`]+)`", cells[0])]
    return rows


def test_common_columns_match_the_schema():
    text = DOC.read_text()
    assert table_after("### Common columns", text) == [(f.name, type_name(f.type)) for f in COMMON_FIELDS]


def test_each_stages_columns_and_schema_version_match_the_schema():
    text = DOC.read_text()
    common = {f.name for f in COMMON_FIELDS}
    for stage in STAGES:
        schema = get_schema(stage)
        heading = f"#### {stage} (schema version {schema_version(schema)})"
        assert heading in text, heading
        want = [(f.name, type_name(f.type)) for f in schema if f.name not in common]
        assert table_after(heading, text) == want, stage
