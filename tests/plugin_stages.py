"""Two small stages that tests register as a plugin (``--plugin plugin_stages``), to exercise the
runner on a DAG deeper than ingest: ``colorstats`` (requires ingest) and ``summary`` (requires
colorstats). Both are deterministic, so resumed and uninterrupted runs must agree byte for byte.

Both can append their start and end times to ``times_log`` (one line per task, ``stage clip start end
cpus``, the cpus granted), for tests of the executor's budget; ``colorstats.cpus`` and ``.memory_mb`` are
its task's request, ``.most`` the most cpus it takes."""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass

import cv2
import numpy as np
import pyarrow as pa

from manifests.schema import register_schema
from stages.base import Resources, Stage, StageConfig, StageError, StageResult
from stages.registry import register

COLORSTATS = register_schema("colorstats", [pa.field("mean_value", pa.float64()), pa.field("n", pa.int64())])
SUMMARY = register_schema("summary", [pa.field("brightness", pa.float64())])
GATE = register_schema("gate", [pa.field("passed", pa.bool_())])


class PlantedError(StageError):
    """Raised on purpose for sources whose path contains ``fail_on``."""

    code = "planted"


@dataclass(frozen=True)
class ColorConfig(StageConfig):
    gain: float = 1.0
    sleep: float = 0.0  #: seconds per clip, to make runs long enough to kill
    fail_on: str = ""
    reject_on: str = ""
    reject_code: str = ""  #: the rejection's reason code (empty: none given)
    crash_on: str = ""  #: kill the worker process (as a segfault in native code would)
    cpus: float = 1.0  #: the task's cpus request
    most: float = 0.0  #: the most cpus its task puts to use when they would sit idle (0: its request)
    memory_mb: int = 100  #: the task's memory request
    times_log: str = ""  #: append "stage clip start end cpus" here


@dataclass(frozen=True)
class GateConfig(StageConfig):
    reject_on: str = ""


@register
class Gate(Stage):
    """An optional gate (like the pre-filter): rejects clips whose path contains ``reject_on``."""

    name = "gate"
    requires = ("ingest",)
    Config = GateConfig
    schema = GATE

    def process(self, clip, upstream, ctx):
        if self.config.reject_on and self.config.reject_on in clip.source:
            return StageResult.rejected("gate says no", passed=False)
        return StageResult(columns={"passed": True})


@register
class ColorStats(Stage):
    name = "colorstats"
    requires = ("ingest",)
    optional = ("gate",)
    Config = ColorConfig
    schema = COLORSTATS

    def task_resources(self):
        return Resources(cpus=self.config.cpus, memory_mb=self.config.memory_mb)

    def max_cpus(self):
        return self.config.most or self.config.cpus

    def with_threads(self, threads):
        return self._with_config(cpus=float(min(threads, self.max_cpus())))

    def process(self, clip, upstream, ctx):
        cfg = self.config
        start = time.time()
        if cfg.fail_on and cfg.fail_on in clip.source:
            raise PlantedError(f"planted failure for {clip.source}")
        if cfg.reject_on and cfg.reject_on in clip.source:
            return StageResult.rejected("planted rejection", reason_code=cfg.reject_code or None)
        if cfg.crash_on and cfg.crash_on in clip.source:
            os._exit(3)
        time.sleep(cfg.sleep)
        frames = sorted((ctx.upstream_dir("ingest") / "frames").glob("*.png"))
        means = np.array([cv2.imread(str(f)).mean() * cfg.gain for f in frames])
        np.save(ctx.artifact_dir / "means.npy", means)
        _log_times(cfg.times_log, self.name, clip.clip_id, start, cfg.cpus)
        return StageResult(columns={"mean_value": float(means.mean()), "n": len(frames)})


@dataclass(frozen=True)
class SummaryConfig(StageConfig):
    offset: float = 0.0
    sleep: float = 0.0
    times_log: str = ""


def _log_times(path: str, stage: str, clip_id: str, start: float, cpus: float) -> None:
    """One line per task, appended with a single write (O_APPEND keeps concurrent lines whole)."""
    if path:
        line = f"{stage} {clip_id} {start:.6f} {time.time():.6f} {cpus}\n"
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line.encode())
        finally:
            os.close(fd)


@register
class Summary(Stage):
    name = "summary"
    requires = ("colorstats",)
    Config = SummaryConfig
    schema = SUMMARY

    def process(self, clip, upstream, ctx):
        start = time.time()
        time.sleep(self.config.sleep)
        means = np.load(ctx.upstream_dir("colorstats") / "means.npy")
        value = float(means.mean() + self.config.offset)
        (ctx.artifact_dir / "summary.json").write_text(json.dumps({"brightness": value}))
        _log_times(self.config.times_log, self.name, clip.clip_id, start, self.task_resources().cpus)
        return StageResult(columns={"brightness": value})
