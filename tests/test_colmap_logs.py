"""COLMAP's glog writes no files: a clip's messages land in its colmap.log, nothing under the temp dir."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from tests.conftest import REPO_ROOT

_CHILD = """
import sys
from pathlib import Path
import pycolmap
from stages.common.colmap_logs import colmap_log, route_colmap_logs
mode, log_path, db = sys.argv[1:4]
pycolmap.Database.open(db).close()
if mode == "routed":
    route_colmap_logs()
    pycolmap.logging.info("outside the block")  # errors only out here: dropped
    with colmap_log(Path(log_path)):
        pycolmap.logging.info("inside the block")
        pycolmap.incremental_mapping(db, str(Path(db).parent), str(Path(db).parent / "out"))
    pycolmap.logging.info("after the block")
else:
    pycolmap.logging.info("inside the block")
    pycolmap.incremental_mapping(db, str(Path(db).parent), str(Path(db).parent / "out"))
"""


def _run(mode: str, tmp: Path) -> tuple[list[str], str, str]:
    glog_dir = tmp / "tmpdir"
    glog_dir.mkdir()
    log_path = tmp / "colmap.log"
    env = {**os.environ, "TMPDIR": str(glog_dir), "PYTHONPATH": str(REPO_ROOT)}
    done = subprocess.run(
        [sys.executable, "-c", _CHILD, mode, str(log_path), str(tmp / "db.db")],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    clip_log = log_path.read_text() if log_path.exists() else ""
    return sorted(p.name for p in glog_dir.iterdir()), clip_log, done.stderr


def test_unrouted_pycolmap_writes_glog_files(tmp_path: Path) -> None:
    """The control: without routing, glog opens files in the temp dir (what filled the disk)."""
    files, _, _ = _run("plain", tmp_path)
    assert any(".log.INFO." in f for f in files), files


def test_routed_pycolmap_writes_only_the_clip_log(tmp_path: Path) -> None:
    files, clip_log, stderr = _run("routed", tmp_path)
    assert files == []
    assert "inside the block" in clip_log
    assert "No images with matches" in clip_log  # the mapper's own warning, captured
    assert "outside the block" not in clip_log + stderr
    assert "after the block" not in clip_log + stderr


def test_bundle_adjustment_does_not_turn_the_files_back_on(tmp_path: Path) -> None:
    """pycolmap.bundle_adjustment resets glog's logtostderr flag; the files stay off all the same."""
    child = """
import sys
from pathlib import Path
import pycolmap
from stages.common.colmap_logs import colmap_log
with colmap_log(Path(sys.argv[1])):
    pycolmap.bundle_adjustment(pycolmap.Reconstruction(), pycolmap.BundleAdjustmentOptions())
    pycolmap.logging.info("after the adjustment")
"""
    glog_dir = tmp_path / "tmpdir"
    glog_dir.mkdir()
    env = {**os.environ, "TMPDIR": str(glog_dir), "PYTHONPATH": str(REPO_ROOT)}
    subprocess.run([sys.executable, "-c", child, str(tmp_path / "colmap.log")], env=env, timeout=60, check=True)
    assert list(glog_dir.iterdir()) == []
    text = (tmp_path / "colmap.log").read_text()
    assert "Global bundle adjustment" in text and "after the adjustment" in text
