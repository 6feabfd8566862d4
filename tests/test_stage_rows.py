"""A stage's rows are typed where they are produced: the columns ``process`` returns are checked against the
stage's schema at the task boundary, and a column the schema lacks or a value of the wrong type becomes a
``failed`` row naming the stage and the column; a stage class whose ``schema`` is not the declared one is
refused before the run."""

from __future__ import annotations

import json
from dataclasses import dataclass

import pyarrow as pa
import pytest

from annotate.runner.task import Task, execute
from manifests.parquet_io import read_latest, write_part
from manifests.schema import SchemaError, register_schema, stage_schema
from stages.base import ClipInput, Stage, StageConfig, StageResult
from stages.registry import build_pipeline

ROWPROBE = register_schema(
    "rowprobe", [pa.field("n", pa.int64()), pa.field("x", pa.float64()), pa.field("label", pa.string())]
)


@dataclass(frozen=True)
class RowProbeConfig(StageConfig):
    columns: str = "{}"  #: JSON object: the columns ``process`` returns


class RowProbe(Stage):
    """Returns the columns its config gives, whatever they are."""

    name = "rowprobe"
    Config = RowProbeConfig
    schema = ROWPROBE

    def process(self, clip, upstream, ctx):
        return StageResult(columns=json.loads(self.config.columns))


CASES = {
    "ok": ({"n": 3, "x": 0.5, "label": "a"}, None),
    "whole float in an int column": ({"n": 4.0}, None),
    "unknown column": ({"n": 3, "extra": 1}, "extra"),
    "string in a float column": ({"x": "half"}, "'x'"),
    "fraction in an int column": ({"n": 1.5}, "'n'"),
    "number in a string column": ({"label": 7}, "'label'"),
    "list in an int column": ({"n": [1, 2]}, "'n'"),
}


def run_probe(tmp_path, case: str, columns: dict) -> dict:
    stage = RowProbe(RowProbeConfig(columns=json.dumps(columns)))
    clip = ClipInput(clip_id=f"clip-{case.replace(' ', '-')}", source=str(tmp_path / f"{case}.mp4"))
    return execute(Task(clip, stage, config_hash=f"h-{case.replace(' ', '-')}", workdir=str(tmp_path)))


@pytest.mark.parametrize("case", list(CASES))
def test_a_row_is_checked_against_its_schema_where_the_stage_returns_it(tmp_path, case):
    columns, named = CASES[case]
    row = run_probe(tmp_path, case, columns)
    if named is None:
        assert row["status"] == "ok" and row["error"] is None, row
        assert {k: row[k] for k in columns} == columns
    else:
        assert row["status"] == "failed", row
        assert row["error_type"] == "SchemaError" and row["reason_code"] == "rowprobe.schema_error"
        assert "'rowprobe'" in row["error"] and named in row["error"], row["error"]
        assert row["n"] is None and row["x"] is None and row["label"] is None
    write_part(tmp_path, "rowprobe", [row])  # either row is a valid manifest row
    assert read_latest(tmp_path, "rowprobe")["status"].to_pylist() == [row["status"]]


def test_writing_a_row_of_the_wrong_type_names_the_stage_and_the_column(tmp_path):
    row = run_probe(tmp_path, "plain", {"n": 3})
    with pytest.raises(SchemaError, match=r"stage 'rowprobe': column 'x' \(double\) cannot hold 'half'"):
        write_part(tmp_path, "rowprobe", [row, {**row, "clip_id": "other", "x": "half"}])
    with pytest.raises(SchemaError, match=r"stage 'rowprobe': column 'n' \(int64\) cannot hold 2\.5"):
        write_part(tmp_path, "rowprobe", [{**row, "n": 2.5}])


def test_a_stage_class_whose_schema_is_not_the_declared_one_is_refused():
    class Retyped(RowProbe):
        schema = stage_schema("rowprobe", [pa.field("n", pa.float64()), pa.field("x", pa.float64())])

    class OwnMasks(RowProbe):  # a built-in's name, with other columns than stages/masks/schema.py declares
        name = "masks"
        schema = stage_schema("masks", [pa.field("backend", pa.string())])

    with pytest.raises(SchemaError, match=r"'rowprobe'.*'label' dropped.*'n' is double, not int64"):
        build_pipeline(["rowprobe"], {}, {"rowprobe": Retyped})
    with pytest.raises(SchemaError, match=r"'masks'.*column 'masked_fraction' dropped"):
        build_pipeline(["masks"], {}, {"masks": OwnMasks})
    assert list(build_pipeline(["rowprobe"], {}, {"rowprobe": RowProbe})) == ["rowprobe"]
