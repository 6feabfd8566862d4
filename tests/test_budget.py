"""The local executor's budget: the tasks in flight never hold more CPUs than it allows, a task gets the
CPUs that are free when fewer than it asks for are and its share of them, up to its stage's most, when
fewer tasks are ready than CPUs free; one asking for more memory than the budget still runs (alone), and the
stages' requests follow their thread settings."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import plugin_stages  # noqa: F401  (registers colorstats and summary)
import pytest
from runner_helpers import make_image_folder, run_pipeline, write_list

from annotate.cli import main
from annotate.pipeline import RunConfig, configured_pipeline, make_executor, select, single_threaded
from annotate.runner.budget import Budget, available_cpus, available_memory_mb
from annotate.runner.driver import Driver
from annotate.runner.executors import InlineExecutor
from manifests.parquet_io import read_latest
from stages.base import Resources
from stages.registry import load_builtin_stages, registered


def _intervals(path: Path) -> list[tuple[str, float, float, float]]:
    """(stage, start, end, cpus) per logged task."""
    out = []
    for line in path.read_text().splitlines():
        stage, _clip, start, end, cpus = line.split()
        out.append((stage, float(start), float(end), float(cpus)))
    return out


def _peak(intervals: list[tuple[str, float, float, float]]) -> tuple[float, int]:
    """Largest sum of cpus, and largest number of tasks, running at one instant."""
    events = sorted([(s, 1, c) for _, s, _, c in intervals] + [(e, -1, c) for _, _, e, c in intervals])
    cpus = peak_cpus = 0.0
    n = peak_n = 0
    for _, kind, c in events:  # at equal times an end (-1) sorts before a start (+1)
        cpus += kind * c
        n += kind
        peak_cpus, peak_n = max(peak_cpus, cpus), max(peak_n, n)
    return peak_cpus, peak_n


def _run(
    tmp_path: Path, name: str, colorstats: dict, workers: int = 3, cpus: float = 2.0, memory_gb=None, clips: int = 4
):
    folders = [make_image_folder(tmp_path / "in" / f"clip{i}", n=3, seed=i) for i in range(clips)]
    lst = write_list(tmp_path / "videos.txt", folders)
    log_file = tmp_path / f"{name}.times"
    config = {
        "ingest": {"max_side": 64},
        "colorstats": {**colorstats, "sleep": 0.4, "times_log": str(log_file)},
        "summary": {"sleep": 0.4, "times_log": str(log_file)},
    }
    executor = make_executor("local", workers, cpus=cpus, memory_gb=memory_gb)
    assert executor.budget.cpus == cpus
    summary = run_pipeline(tmp_path / name, lst, config=config, executor=executor)
    assert {st: dict(c) for st, c in summary.counts.items()} == {
        s: {"ok": clips} for s in ("ingest", "colorstats", "summary")
    }
    return _intervals(log_file)


def test_three_workers_on_a_two_cpu_budget_run_two_one_cpu_tasks_at_a_time(tmp_path):
    intervals = _run(tmp_path, "one", {"cpus": 1.0})
    assert len(intervals) == 8
    peak_cpus, peak_n = _peak(intervals)
    assert peak_n == 2  # in parallel, but not three at once though there are three workers
    assert peak_cpus == pytest.approx(2.0)


def test_a_task_gets_the_cpus_that_are_free_and_never_more_than_the_budget(tmp_path):
    # colorstats asks for 3 threads on a 2-cpu budget: alone it gets 2, beside a 1-cpu task 1
    intervals = _run(tmp_path, "big", {"cpus": 3.0})
    grants = [c for stage, _, _, c in intervals if stage == "colorstats"]
    assert len(grants) == 4 and set(grants) <= {1.0, 2.0}
    assert 1.0 in grants  # one started beside a summary task instead of waiting for both cores
    peak_cpus, peak_n = _peak(intervals)
    assert peak_cpus <= 2.0 + 1e-9 and peak_n == 2


def test_a_task_alone_gets_the_idle_cpus_up_to_its_stages_most(tmp_path):
    # colorstats asks for 1 cpu and puts up to 4 to use: one clip's task has the whole 2-cpu budget; four
    # clips on 3 cpus share them, never holding more together
    intervals = _run(tmp_path / "a", "one", {"cpus": 1.0, "most": 4.0}, clips=1)
    assert [c for st, _, _, c in intervals if st == "colorstats"] == [2.0]
    assert [c for st, _, _, c in intervals if st == "summary"] == [1.0]  # its stage puts no more to use
    intervals = _run(tmp_path / "b", "four", {"cpus": 1.0, "most": 4.0}, cpus=3.0)
    grants = [c for st, _, _, c in intervals if st == "colorstats"]
    assert len(grants) == 4 and set(grants) <= {1.0, 2.0, 3.0}
    peak_cpus, _ = _peak(intervals)
    assert peak_cpus <= 3.0 + 1e-9


def test_a_task_asking_for_more_memory_than_the_budget_runs_alone(tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="annotate.runner.driver"):
        intervals = _run(tmp_path, "mem", {"memory_mb": 4000}, memory_gb=3.0)
    assert any("colorstats asks for 4000 MiB" in r.getMessage() for r in caplog.records)
    big = [(s, e) for stage, s, e, _ in intervals if stage == "colorstats"]
    assert len(big) == 4
    for s, e in big:  # nothing else logged runs while a colorstats task does
        others = [(s2, e2) for stage, s2, e2, _ in intervals if (s2, e2) != (s, e)]
        assert all(e2 <= s or s2 >= e for s2, e2 in others)


def test_budget_grants():
    b = Budget(cpus=2, memory_mb=4096)
    two = Resources(cpus=2, memory_mb=1000)
    one = Resources(cpus=1, memory_mb=1000)
    none = Resources(cpus=0, memory_mb=0)
    assert b.grant(none, two, alone=False) == two
    assert b.grant(one, two, alone=False) == Resources(cpus=1, memory_mb=1000)  # the one free cpu
    assert b.grant(two, one, alone=False) is None  # no cpu free
    assert b.grant(Resources(cpus=0, memory_mb=3500), one, alone=False) is None  # memory
    huge = Resources(cpus=8, memory_mb=5000)
    assert b.exceeded_by(huge) and b.grant(none, huge, alone=False) is None
    assert b.grant(none, huge, alone=True) == Resources(cpus=2, memory_mb=5000)
    half = Resources(cpus=0.5, memory_mb=10)
    assert b.grant(Resources(cpus=1.5, memory_mb=0), half, alone=False) == half
    assert b.grant(Resources(cpus=1.8, memory_mb=0), half, alone=False) is None
    # more than the request when fewer tasks are ready than cpus free: the share, up to the most
    eight = Budget(cpus=8, memory_mb=4096)
    assert eight.grant(none, one, alone=True, most=float("inf")) == Resources(cpus=8, memory_mb=1000)
    assert eight.grant(none, one, alone=True, most=3.0) == Resources(cpus=3, memory_mb=1000)
    assert eight.grant(none, one, alone=True, most=float("inf"), sharers=3) == Resources(cpus=2, memory_mb=1000)
    assert eight.grant(one, two, alone=False, most=float("inf"), sharers=2) == Resources(cpus=3, memory_mb=1000)
    assert eight.grant(none, two, alone=True, most=float("inf"), sharers=8) == two  # never under the request
    assert eight.grant(none, one, alone=True) == one  # without a most, the request
    with pytest.raises(ValueError):
        Budget(cpus=0, memory_mb=10)
    machine = Budget.of_machine()
    assert machine.cpus == available_cpus() >= 1
    assert 256 < machine.memory_mb == available_memory_mb()


def test_stage_requests_follow_their_thread_settings():
    load_builtin_stages()
    stages = registered()
    sfm, matches, mvs = stages["sfm"], stages["matches"], stages["mvs"]
    assert sfm().task_resources().cpus == 2.0
    assert sfm().with_threads(1).config == sfm.Config(num_threads=1)
    assert sfm(sfm.Config(num_threads=1)).with_threads(2).config.num_threads == 1  # never raised
    assert sfm(sfm.Config(num_threads=1)).max_cpus() == 1.0 and sfm().max_cpus() == float("inf")
    assert sfm().with_threads(6).config.num_threads == 6
    assert matches().with_threads(1).config.threads == 1 and mvs().with_threads(4).config.threads == 4
    assert matches().max_cpus() == float("inf") and matches().with_threads(5).config.threads == 5
    assert mvs(mvs.Config(device="cuda")).max_cpus() == 1.0 and mvs(mvs.Config(compile=True)).max_cpus() == 1.0
    assert sfm(sfm.Config(num_threads=1)).task_resources().cpus == 1.0
    assert sfm(sfm.Config(num_threads=1)).task_resources().memory_mb == sfm.resources.memory_mb
    assert matches(matches.Config(threads=3)).task_resources().cpus == 3.0
    assert mvs().task_resources() == Resources(cpus=1.0, gpus=0.0, memory_mb=mvs.resources.memory_mb)
    assert mvs(mvs.Config(threads=0)).task_resources().cpus == mvs.resources.cpus
    assert mvs(mvs.Config(device="cuda")).task_resources().gpus == 1.0
    assert mvs(mvs.Config(backend="colmap")).task_resources().gpus == 1.0


def test_cli_budget_flags(tmp_path):
    folder = make_image_folder(tmp_path / "in" / "c0", n=3)
    lst = write_list(tmp_path / "videos.txt", [folder])
    base = ["-q", "run", str(lst), "-w", str(tmp_path / "w"), "--no-progress", "--stage", "ingest"]
    assert main([*base, "--cpus", "0"]) == 2
    assert main([*base, "--memory-gb", "-1"]) == 2
    assert main([*base, "-j", "2", "--cpus", "1", "--memory-gb", "4", "--set", "ingest.max_side=32"]) == 0
    assert read_latest(tmp_path / "w", "ingest").num_rows == 1


def test_container_limits_narrow_the_machine_budget(tmp_path):
    (tmp_path / "cpu.max").write_text("150000 100000\n")  # docker --cpus 1.5
    (tmp_path / "memory.max").write_text(f"{512 * 2**20}\n")
    affinity = len(os.sched_getaffinity(0))
    assert available_cpus(tmp_path) == min(2, affinity)  # the quota, rounded up
    assert available_memory_mb(tmp_path) == 512
    (tmp_path / "cpu.max").write_text("max 100000\n")
    (tmp_path / "memory.max").write_text("max\n")
    physical = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2**20
    assert available_cpus(tmp_path) == affinity and available_memory_mb(tmp_path) == physical


def test_single_threaded_sets_every_thread_setting_to_one():
    pipeline = single_threaded(configured_pipeline(RunConfig()))
    assert pipeline["sfm"].config.num_threads == 1 and pipeline["matches"].config.threads == 1
    assert pipeline["mvs"].config.threads == 1
    assert all(stage.task_resources().cpus <= 1 for stage in pipeline.values())


def test_reproducible_runs_on_the_pool_write_identical_outputs(tmp_path):
    """``--reproducible`` on 2 workers: the stages run on their one-thread configs (their config hashes
    say so; matches, whose output does not depend on its threads, may take the idle CPU) and ingest,
    matches and sfm write the same bytes twice. (This small clip's models happen to be
    identical on 2 threads too; fox's, whose adjustments run multi-threaded, are not: docs/benchmarks.md,
    "Reproducibility".)"""
    from annotate.synth.writer import synth_clip

    video = synth_clip(tmp_path / "synth", "static-orbit", seed=0, n_frames=16).video
    snapshots = []
    for name in ("a", "b"):
        wd = tmp_path / name
        argv = ["-q", "run", str(video), "-w", str(wd), "-j", "2", "--no-progress", "--reproducible"]
        assert main([*argv, "--stage", "ingest,matches,sfm"]) == 0
        (row,) = read_latest(wd, "sfm").to_pylist()
        assert row["status"] == "ok", row["reason"]
        files = sorted(f for f in (wd / "clips").rglob("*") if f.is_file() and f.suffix != ".log")
        files = [f for f in files if "logs" not in f.relative_to(wd).parts]
        snapshots.append({str(f.relative_to(wd)): f.read_bytes() for f in files})
    assert len(snapshots[0]) > 20 and any(k.endswith("images.bin") for k in snapshots[0])
    assert snapshots[0] == snapshots[1]
    stages = "ingest,matches,sfm"
    default = configured_pipeline(RunConfig())
    hashes = [
        Driver(p, select(stages, p), tmp_path / "a", InlineExecutor()).hashes["sfm"]
        for p in (single_threaded(default), default)
    ]
    assert row["config_hash"] == hashes[0] != hashes[1]
