"""``annotate eval --workdir``: every clip's outcome and the labels of accepted clips against GT,
on a real run (ingest → matches → sfm) of a synthetic clip plus a clip that cannot be read."""

from __future__ import annotations

import json
import shutil

import pytest
from runner_helpers import write_list

from annotate.cli import main
from annotate.synth.writer import synth_clip
from manifests.parquet_io import read_latest


@pytest.mark.slow
def test_workdir_eval_reports_yield_and_camera_accuracy(tmp_path, capsys):
    synth_clip(tmp_path / "s", "static-orbit", seed=1)
    lst = write_list(tmp_path / "videos.txt", ["s/videos/static-orbit.mp4", "s/videos/missing.mp4"])
    wd = tmp_path / "w"
    args = ["-q", "run", str(lst), "-w", str(wd), "-j", "0", "--no-progress", "--stage", "ingest,matches,sfm"]
    assert main([*args, "--set", "ingest.max_frames=16"]) == 1  # the missing clip failed
    capsys.readouterr()
    assert main(["-q", "eval", "--workdir", str(wd), "--gt", str(tmp_path / "s" / "gt"), "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(rows) == 2, rows
    assert any(r["accepted"] for r in rows), rows
    ok = next(r for r in rows if r["accepted"])
    bad = next(r for r in rows if not r["accepted"])
    assert ok["stage"] == "sfm" and ok["registered_fraction"] == pytest.approx(1.0)
    assert ok["auc30"] >= 95 and ok["auc3"] >= 60
    assert ok["delta125"] is None  # sfm gives no depth
    assert bad["stage"] == "ingest" and bad["auc3"] is None
    for stage in ("ingest", "matches", "sfm"):
        for r in read_latest(wd, stage).to_pylist():
            assert (r["reason_code"] is None) == (r["status"] == "ok"), (stage, r["status"], r["reason"])
    assert main(["-q", "eval", "--workdir", str(wd), "--gt", str(tmp_path / "s" / "gt")]) == 0
    out = capsys.readouterr().out
    assert "yield: 1 of 2 clips accepted; stopped at ingest: 1" in out and "MediaNotFound" in out
    # ingest's artifacts deleted by hand: the clip is still reported (and scored against the GT's frames)
    ingest_dir = next((wd / "clips").glob("*/ingest-*"))
    shutil.rmtree(ingest_dir)
    assert main(["-q", "eval", "--workdir", str(wd), "--gt", str(tmp_path / "s" / "gt"), "--json"]) == 0
    again = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(again) == 2 and sum(r["accepted"] for r in again) == 1
