"""The driver and the local executors: failures become rows, resume does only missing work, a
config change reruns only that stage and downstream, and SIGKILL at any point loses nothing."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import plugin_stages  # noqa: F401  (registers colorstats and summary)
import pytest
from runner_helpers import make_image_folder, run_pipeline, workdir_snapshot, write_list

from annotate.runner.driver import WorkdirLocked, workdir_lock
from manifests.parquet_io import read_latest, read_parts

TESTS = Path(__file__).parent
SMALL = {"ingest": {"max_side": 64}}  # also run_pipeline's default


@pytest.fixture()
def clips(tmp_path):
    folders = [make_image_folder(tmp_path / "in" / f"clip{i}", n=4 + i, seed=i) for i in range(4)]
    return write_list(tmp_path / "videos.txt", folders)


def test_full_run_then_unchanged_rerun_does_nothing(tmp_path, clips):
    wd = tmp_path / "w"
    s1 = run_pipeline(wd, clips)
    assert s1.tasks_run == 12
    assert {st: dict(c) for st, c in s1.counts.items()} == {s: {"ok": 4} for s in ("ingest", "colorstats", "summary")}
    n = [r["n"] for r in read_latest(wd, "colorstats").to_pylist()]
    assert sorted(n) == [4, 5, 6, 7]
    s2 = run_pipeline(wd, clips)
    assert s2.tasks_run == 0
    assert read_parts(wd, "ingest").num_rows == 4  # no duplicate rows


def test_failures_are_rows_and_are_retried_rejections_are_not(tmp_path, clips):
    wd = tmp_path / "w"
    cfg = {**SMALL, "colorstats": {"fail_on": "clip1", "reject_on": "clip2"}}
    s1 = run_pipeline(wd, clips, config=cfg)
    assert dict(s1.counts["colorstats"]) == {"ok": 2, "failed": 1, "rejected": 1}
    assert dict(s1.counts["summary"]) == {"ok": 2}
    rows = {Path(r["source"]).name: r for r in read_latest(wd, "colorstats").to_pylist()}
    assert rows["clip1"]["error_type"] == "PlantedError" and "planted failure" in rows["clip1"]["error"]
    assert rows["clip2"]["reason"] == "planted rejection" and rows["clip2"]["error"] is None
    # The failure's traceback is kept next to the clip's artifacts.
    assert list((wd / "clips" / rows["clip1"]["clip_id"] / "logs").glob("colorstats-*.error.txt"))
    # Next run (same config): only the failed clip is retried, and fails again; nothing else runs.
    s2 = run_pipeline(wd, clips, config=cfg)
    assert s2.tasks_run == 1 and dict(s2.counts["colorstats"]) == {"failed": 1}


def test_config_change_reruns_that_stage_and_downstream_only(tmp_path, clips):
    wd = tmp_path / "w"
    run_pipeline(wd, clips)
    s = run_pipeline(wd, clips, config={**SMALL, "colorstats": {"gain": 2.0}})
    assert {st: sum(c.values()) for st, c in s.counts.items()} == {"colorstats": 4, "summary": 4}
    s = run_pipeline(wd, clips, config={**SMALL, "colorstats": {"gain": 2.0}, "summary": {"offset": 1.0}})
    assert {st: sum(c.values()) for st, c in s.counts.items()} == {"summary": 4}
    # Both configs' rows coexist; each has its own artifact directory.
    assert len({r["config_hash"] for r in read_latest(wd, "colorstats").to_pylist()}) == 2
    b1 = sorted(r["brightness"] for r in read_latest(wd, "summary").to_pylist())
    assert len(b1) == 12


def test_optional_dependency_takes_part_only_when_run(tmp_path, clips):
    wd = tmp_path / "w"
    s = run_pipeline(wd, clips, stages="ingest,colorstats")  # the gate does not take part
    assert {st: dict(c) for st, c in s.counts.items()} == {"ingest": {"ok": 4}, "colorstats": {"ok": 4}}
    gated = {**SMALL, "gate": {"reject_on": "clip2"}}
    s = run_pipeline(
        wd, clips, stages="ingest,gate,colorstats,summary", config=gated
    )  # now it does: rejects clip2, colorstats reruns
    assert dict(s.counts["gate"]) == {"ok": 3, "rejected": 1}
    assert dict(s.counts["colorstats"]) == {"ok": 3} and dict(s.counts["summary"]) == {"ok": 3}
    assert "ingest" not in s.counts
    # The gate has rows now, so it stays in force for a run that selects colorstats alone.
    assert run_pipeline(wd, clips, stages="colorstats", config=gated).tasks_run == 0
    hashes = {r["config_hash"] for r in read_latest(wd, "colorstats").to_pylist()}
    assert len(hashes) == 2  # with and without the gate


def test_selected_stage_without_upstream_is_not_started(tmp_path, clips):
    s = run_pipeline(tmp_path / "w", clips, stages="colorstats")
    assert s.tasks_run == 0 and len(s.blocked) == 4
    assert all("needs ingest" in why for why in s.blocked.values())
    s = run_pipeline(tmp_path / "w", clips, stages="ingest,colorstats")
    assert {st: sum(c.values()) for st, c in s.counts.items()} == {"ingest": 4, "colorstats": 4}
    s = run_pipeline(tmp_path / "w", clips, stages="colorstats+")
    assert {st: sum(c.values()) for st, c in s.counts.items()} == {"summary": 4}


def test_process_pool_equals_inline_and_survives_a_dying_worker(tmp_path, clips):
    inline = tmp_path / "inline"
    run_pipeline(inline, clips)
    pool = tmp_path / "pool"
    run_pipeline(pool, clips, workers=2)
    assert workdir_snapshot(pool) == workdir_snapshot(inline)
    crash = tmp_path / "crash"
    s = run_pipeline(crash, clips, workers=2, config={**SMALL, "colorstats": {"crash_on": "clip3"}})
    assert dict(s.counts["colorstats"]) == {"ok": 3, "failed": 1}
    bad = [r for r in read_latest(crash, "colorstats").to_pylist() if r["status"] == "failed"]
    assert bad[0]["error_type"] == "WorkerLost" and bad[0]["source"].endswith("clip3")
    assert bad[0]["reason_code"] == "colorstats.worker_lost"


def test_one_run_per_workdir(tmp_path):
    with workdir_lock(tmp_path), pytest.raises(WorkdirLocked), workdir_lock(tmp_path):
        pass


def _cli(list_file, wd, *extra):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    cmd = [
        sys.executable,
        "-m",
        "annotate",
        "-q",
        "run",
        str(list_file),
        "-w",
        str(wd),
        "--plugin",
        "plugin_stages",
        "--stage",
        "ingest,colorstats,summary",
        "--set",
        "ingest.max_side=64",
        "--no-progress",
        "--flush-seconds",
        "0",
        "-j",
        "2",
        *extra,
    ]
    return cmd, env


def _kill_when(cmd, env, condition, timeout=120.0):
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < timeout:
            if condition():
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                return True
            if proc.poll() is not None:
                return False
            time.sleep(0.02)
        raise AssertionError("kill condition never met")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.mark.slow
def test_sigkill_at_three_points_then_rerun_equals_uninterrupted(tmp_path):
    folders = [make_image_folder(tmp_path / "in" / f"clip{i}", n=3 + i % 3, seed=i) for i in range(6)]
    lst = write_list(tmp_path / "videos.txt", folders)
    slow = ["--set", "colorstats.sleep=0.3", "--set", "summary.sleep=0.3"]
    ref = tmp_path / "ref"
    cmd, env = _cli(lst, ref, *slow)
    subprocess.run(cmd, env=env, check=True)
    expected = workdir_snapshot(ref)
    assert len(expected["rows"]["summary"]) == 6 and "__stale__" not in expected["files"]

    def parts(wd, stage):
        d = wd / "manifests" / stage
        return len(list(d.glob("part-*.parquet"))) if d.is_dir() else 0

    wd = tmp_path / "killed"
    cmd, env = _cli(lst, wd, *slow)
    points = [
        lambda: parts(wd, "ingest") >= 1,  # early: during ingest
        lambda: parts(wd, "colorstats") >= 2,  # in the middle stage
        lambda: parts(wd, "summary") >= 2,  # late: some clips finished, others in flight
    ]
    killed = [_kill_when(cmd, env, cond) for cond in points]
    assert killed == [True, True, True]  # each run was killed before it could finish
    mid = workdir_snapshot(wd)
    assert len(mid["rows"]["summary"]) < 6  # the killed runs really left work undone
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    assert done.returncode == 0
    got = workdir_snapshot(wd)
    assert got == expected
    # And a further rerun does nothing and says so.
    again = subprocess.run(cmd[: cmd.index("-q")] + cmd[cmd.index("-q") + 1 :], env=env, capture_output=True, text=True)
    assert "nothing to do" in again.stdout
