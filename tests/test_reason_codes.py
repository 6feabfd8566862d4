"""Reason codes: every rejected and failed row carries a stable ``<stage>.<what>`` code, from the stage
(its own, or derived from its deciding check), from the error class, or from the runner's boundary."""

from __future__ import annotations

from pathlib import Path

import plugin_stages  # registers colorstats, summary and gate
import pytest
from runner_helpers import make_image_folder, run_pipeline, write_list

from manifests.inspect import current_rows
from manifests.parquet_io import read_latest
from manifests.schema import get_schema
from stages.base import REASON_CODE, StageResult, failure_code
from stages.registry import load_builtin_stages, registered
from stages.sfm import checks as chk


@pytest.fixture()
def clips(tmp_path):
    folders = [make_image_folder(tmp_path / "in" / f"clip{i}", n=3, seed=i) for i in range(4)]
    return write_list(tmp_path / "videos.txt", folders)


def _rows(wd: Path, stage: str) -> dict[str, dict]:
    return {Path(r["source"]).name: r for r in current_rows(wd, stage).to_pylist()}


def test_every_non_ok_row_of_a_run_has_a_code(tmp_path, clips):
    wd = tmp_path / "w"
    cfg = {
        "ingest": {"max_side": 64},
        "gate": {"reject_on": "clip3"},
        "colorstats": {"fail_on": "clip1", "reject_on": "clip2"},
    }
    run_pipeline(wd, clips, stages="ingest,gate,colorstats,summary", config=cfg)
    gate, color = _rows(wd, "gate"), _rows(wd, "colorstats")
    assert gate["clip3"]["status"] == "rejected" and gate["clip3"]["reason_code"] == "gate.rejected"
    assert color["clip1"]["status"] == "failed" and color["clip1"]["reason_code"] == "colorstats.planted"
    assert color["clip2"]["status"] == "rejected" and color["clip2"]["reason_code"] == "colorstats.rejected"
    for stage in ("ingest", "gate", "colorstats", "summary"):
        for r in read_latest(wd, stage).to_pylist():
            assert (r["reason_code"] is None) == (r["status"] == "ok"), (stage, r["source"], r["reason_code"])
    # a stage's own code replaces the fallback, and reruns the rejected clip under the new config
    cfg["colorstats"]["reject_code"] = "colorstats.planted_rejection"
    run_pipeline(wd, clips, stages="ingest,gate,colorstats", config=cfg)
    assert _rows(wd, "colorstats")["clip2"]["reason_code"] == "colorstats.planted_rejection"


def test_a_code_of_another_stage_or_of_bad_form_fails_the_row(tmp_path, clips):
    for bad in ("summary.planted", "colorstats.Bad Code"):
        wd = tmp_path / bad.replace(" ", "_")
        cfg = {"ingest": {"max_side": 64}, "colorstats": {"reject_on": "clip2", "reject_code": bad}}
        run_pipeline(wd, clips, stages="ingest,colorstats", config=cfg)
        row = _rows(wd, "colorstats")["clip2"]
        assert row["status"] == "failed" and row["error_type"] == "SchemaError", row
        assert row["reason_code"] == "colorstats.schema_error" and bad in row["error"]


def test_failure_codes_come_from_the_error_class():
    from stages.ingest.media import CorruptMedia, MediaNotFound

    assert failure_code("ingest", CorruptMedia("truncated", "/x.mp4")) == "ingest.corrupt_media"
    assert failure_code("ingest", MediaNotFound("no such file", "/x.mp4")) == "ingest.media_not_found"
    assert failure_code("sfm", RuntimeError("boom")) == "sfm.error"
    assert failure_code("gate", plugin_stages.PlantedError("x")) == "gate.planted"


def test_built_in_stages_declare_well_formed_codes_and_every_row_has_the_column():
    load_builtin_stages()
    stages = registered(())
    assert list(stages)[:2] == ["ingest", "prefilter"]
    for name, cls in stages.items():
        assert "reason_code" in get_schema(name).names, name
        for code, meaning in cls.reason_codes.items():
            assert REASON_CODE.fullmatch(code) and code.startswith(f"{name}."), code
            assert meaning and "\n" not in meaning, code
    assert {"sfm.focal_sensitivity", "ingest.duplicate", "prefilter.shot_cut"} <= {
        c for cls in stages.values() for c in cls.reason_codes
    }


def test_sfm_codes_name_the_failed_check():
    from stages.sfm.stage import SfmStage

    stage = SfmStage()
    result = StageResult.rejected("check focal_sensitivity failed: 1.02", failed_check="focal_sensitivity")
    assert stage.reason_code(result) == "sfm.focal_sensitivity"
    assert stage.reason_code(StageResult(columns={"failed_check": None})) is None
    # every check first_failure can reject on (each fails on a non-finite value) has a code
    strict = chk.Thresholds(**{f: 1.0 for f in chk.Thresholds.__dataclass_fields__})
    for name in set(chk.CHECKS) - {"uniform_size"}:
        failed = chk.first_failure({name: float("nan")}, strict)
        assert failed is not None and failed[0] == name, name


def test_quality_rules_carry_codes():
    from stages.quality.stage import REASON_CODES, Config, rule_failures

    nan = float("nan")
    feats = {"sfm_registered_ratio": 0.5, "sfm_fov_deg": 150.0, "fov_deg": nan, "sfm_distortion_ratio": 0.5}
    got = rule_failures(feats, Config())
    assert [code for code, _ in got] == ["quality.registered_ratio", "quality.fov", "quality.distortion_ratio"]
    assert all(code in REASON_CODES for code, _ in got) and "registered ratio 0.5" in got[0][1]


def test_status_lists_stages_in_dag_order_with_codes(tmp_path, clips, capsys):
    import json

    from annotate.cli import main

    wd = tmp_path / "w"
    cfg = {"ingest": {"max_side": 64}, "gate": {"reject_on": "clip3"}, "colorstats": {"fail_on": "clip1"}}
    run_pipeline(wd, clips, stages="ingest,gate,colorstats,summary", config=cfg)
    capsys.readouterr()
    assert main(["status", "-w", str(wd), "--plugin", "plugin_stages", "--json"]) == 0
    status = json.loads(capsys.readouterr().out)
    assert list(status) == ["ingest", "gate", "colorstats", "summary"]  # alphabetical would put colorstats first
    assert status["gate"]["reasons"] == [
        {"code": "gate.rejected", "status": "rejected", "count": 1, "example": "gate says no"}
    ]
    assert [(r["code"], r["count"]) for r in status["colorstats"]["reasons"]] == [("colorstats.planted", 1)]
    assert status["summary"]["reasons"] == [] and status["summary"]["ok"] == 2


def test_every_prefilter_reason_is_documented():
    from stages.prefilter.reasons import REASON_CODES, ReasonCode

    assert {str(c) for c in ReasonCode if c is not ReasonCode.ACCEPT} == set(REASON_CODES)
