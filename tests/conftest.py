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
