"""Shared fixtures. Real test cases are read by path from ../shared/data (never copied into the repo);
ANNOTATE_SHARED_DATA overrides the location."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    return Path(os.environ.get("ANNOTATE_SHARED_DATA", REPO_ROOT.parent / "shared" / "data")).resolve()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    root = shared_data_dir()
    if not root.is_dir():
        pytest.skip(f"shared test data not found at {root} (set ANNOTATE_SHARED_DATA)")
    return root
