"""The Ray executor on a real local Ray instance (loopback only, no dashboard) gives the same
manifests and artifacts as the local executor."""

from __future__ import annotations

import os
from pathlib import Path

import plugin_stages  # noqa: F401
import pytest
from runner_helpers import make_image_folder, workdir_snapshot, write_list

from annotate.inputs import parse_list
from annotate.pipeline import RunConfig, configured_pipeline, make_executor, select
from annotate.runner.budget import available_cpus
from annotate.runner.driver import Driver
from manifests.parquet_io import read_latest

pytestmark = pytest.mark.ray


def _run(workdir: Path, lst: Path, kind: str, config: dict) -> None:
    pipeline = configured_pipeline(RunConfig(stages=config, plugins=("plugin_stages",)))
    executor = make_executor(kind, 2)
    try:
        if kind == "ray":
            import ray

            assert {n["NodeManagerAddress"] for n in ray.nodes()} == {"127.0.0.1"}
        Driver(pipeline, select("ingest,colorstats,summary", pipeline), workdir, executor).run(parse_list(lst))
    finally:
        executor.close()


def test_ray_equals_local(tmp_path, shared_data, monkeypatch):
    # Ray workers must find the test plugin module; the variable below keeps Ray on 127.0.0.1.
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    folders = [make_image_folder(tmp_path / "in" / f"c{i}", n=3 + i, seed=i) for i in range(3)]
    sources = [*folders, shared_data / "video_shot_cuts_bikes" / "bikes.mp4", tmp_path / "in" / "missing.mp4"]
    lst = write_list(tmp_path / "videos.txt", sources)
    config = {"ingest": {"max_side": 96}, "colorstats": {"fail_on": "c1"}}
    _run(tmp_path / "local", lst, "local", config)
    _run(tmp_path / "ray", lst, "ray", config)
    local, ray_snap = workdir_snapshot(tmp_path / "local"), workdir_snapshot(tmp_path / "ray")
    assert ray_snap == local
    statuses = sorted(r["status"] for r in read_latest(tmp_path / "ray", "ingest").to_pylist())
    assert statuses == ["failed", "ok", "ok", "ok", "ok"]
    assert len(read_latest(tmp_path / "ray", "summary").to_pylist()) == 3  # c1 failed in colorstats


@pytest.mark.slow
def test_ray_gets_the_stages_requests_and_no_more(tmp_path, monkeypatch):
    """Ray schedules each task by its stage's request; the idle CPUs the local pool adds are its own."""
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    lst = write_list(tmp_path / "videos.txt", [make_image_folder(tmp_path / "in" / "c0", n=3)])
    log_file = tmp_path / "times"
    config = {"ingest": {"max_side": 64}, "colorstats": {"cpus": 1.0, "most": 4.0, "times_log": str(log_file)}}
    for kind in ("ray", "local"):
        _run(tmp_path / kind, lst, kind, config)
    cpus = [line.split()[-1] for line in log_file.read_text().splitlines()]
    assert cpus[0] == "1.0"  # ray: the request
    assert float(cpus[1]) == min(4.0, available_cpus())  # local: every idle CPU, up to the stage's most
