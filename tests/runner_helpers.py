"""Helpers for runner tests: tiny deterministic clips and a comparable snapshot of a workdir."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from annotate.inputs import parse_list
from annotate.pipeline import RunConfig, configured_pipeline, make_executor, select
from annotate.runner.driver import Driver, RunSummary
from annotate.runner.executors import Executor
from manifests.inspect import comparable, stages_in
from manifests.parquet_io import read_latest


def make_image_folder(path: Path, n: int, size: tuple[int, int] = (64, 48), seed: int = 0) -> Path:
    """n random-texture PNG frames of size (w, h), shifted a little per frame."""
    path.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (size[1] + 8, size[0] + 8 * n, 3), dtype=np.uint8)
    for i in range(n):
        cv2.imwrite(str(path / f"frame{i:03d}.png"), base[4 : 4 + size[1], 2 * i : 2 * i + size[0]])
    return path


def workdir_snapshot(workdir: Path) -> dict[str, Any]:
    """Manifest rows (timing columns dropped) and sha256 of every artifact file, by relative path."""
    rows = {s: comparable(read_latest(workdir, s)) for s in stages_in(workdir)}
    files = {}
    clips = workdir / "clips"
    if clips.is_dir():
        for f in sorted(clips.rglob("*")):
            rel = f.relative_to(workdir)
            if f.is_file() and not any(part.startswith(".") for part in rel.parts) and "logs" not in rel.parts:
                files[str(rel)] = hashlib.sha256(f.read_bytes()).hexdigest()
            if any(part.startswith((".tmp-", ".trash-")) for part in rel.parts):
                files.setdefault("__stale__", []).append(str(rel))
    return {"rows": rows, "files": files}


def write_list(path: Path, sources: list[Path | str], header: str = "# test clips") -> Path:
    path.write_text(header + "\n\n" + "\n".join(str(s) for s in sources) + "\n")
    return path


def write_video(path: Path, frames: list[np.ndarray], fps: int = 10, codec: str = "mpeg4") -> Path:
    """Encode RGB uint8 frames (even sizes) with PyAV."""
    import av

    with av.open(str(path), "w") as out:
        stream = out.add_stream(codec, rate=fps)
        stream.width, stream.height = frames[0].shape[1], frames[0].shape[0]
        stream.pix_fmt = "yuv420p"
        for f in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return path


def run_pipeline(
    workdir: Path,
    list_file: Path,
    stages: str = "ingest,colorstats,summary",
    config: dict | None = None,
    workers: int = 0,
    executor: Executor | None = None,
    **driver_kw: Any,
) -> RunSummary:
    """The driver over ``list_file`` with the test plugin stages (``config``: per-stage settings, default
    small ingest frames); on ``executor`` (closed afterwards) or a local one of ``workers`` processes."""
    config = {"ingest": {"max_side": 64}} if config is None else config
    pipeline = configured_pipeline(RunConfig(stages=config, plugins=("plugin_stages",)))
    executor = executor or make_executor("local", workers)
    try:
        driver = Driver(pipeline, select(stages, pipeline), workdir, executor, **driver_kw)
        return driver.run(parse_list(list_file))
    finally:
        executor.close()
