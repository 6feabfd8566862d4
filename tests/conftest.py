"""Shared fixtures. Real test cases are read by path from ../shared/data (never copied into the repo);
ANNOTATE_SHARED_DATA overrides the location."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from stages.common.colmap_logs import route_colmap_logs

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session", autouse=True)
def _colmap_logs_to_stderr() -> None:
    """Tests call pycolmap directly too: no glog files under /tmp from them either."""
    route_colmap_logs()


def shared_data_dir() -> Path:
    return Path(os.environ.get("ANNOTATE_SHARED_DATA", REPO_ROOT.parent / "shared" / "data")).resolve()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    root = shared_data_dir()
    if not root.is_dir():
        pytest.skip(f"shared test data not found at {root} (set ANNOTATE_SHARED_DATA)")
    return root


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(workdir, GT root) of a whole-pipeline run (every stage, light settings, ~1 min) on two synthetic
    clips: static-orbit, accepted and exported with depth, and a small textureless room that sfm rejects."""
    from annotate.cli import main
    from annotate.synth.writer import synth_clip, write_lists

    root = tmp_path_factory.mktemp("tiny_run")
    synth_clip(root / "s", "static-orbit")
    synth_clip(root / "s", "textureless", n_frames=12, size=(160, 120))
    write_lists(root / "s")
    settings = ["ingest.max_frames=12", "ingest.max_side=192", "mvs.window_radius=3", "mvs.num_sources=3"]
    args = ["-q", "run", "--stage", "all", str(root / "s" / "videos.txt"), "-w", str(root / "w"), "-j", "0"]
    assert main([*args, "--no-progress", *(a for kv in settings for a in ("--set", kv))]) == 0
    return root / "w", root / "s" / "gt"
