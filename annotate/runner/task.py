"""One unit of work: a stage on a clip. :func:`execute` runs in a worker process (local pool or Ray)
and always returns a manifest row: exceptions become ``failed`` rows here, at the stage boundary.
"""

from __future__ import annotations

import datetime as dt
import logging
import shutil
import socket
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from annotate.runner.provenance import hash_payload, settings_record, write_settings
from manifests.parquet_io import rows_to_table
from manifests.schema import SchemaError, Status, schema_version
from stages.base import REASON_CODE, ClipInput, Stage, StageContext, StageResult, failure_code
from stages.common.layout import commit_dir

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Task:
    """A stage to run on a clip, with everything the worker needs (picklable, no open handles)."""

    clip: ClipInput
    stage: Stage
    config_hash: str
    workdir: str
    upstream_rows: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: what ``config_hash`` covers (annotate.runner.provenance.hash_payload); None: the stage's, without upstream
    settings: dict[str, Any] | None = None
    #: CPU threads granted when other than the stage asks for (the local budget); None: as configured
    threads: int | None = None

    @property
    def key(self) -> tuple[str, str]:
        return (self.clip.clip_id, self.stage.name)


def artifact_relpath(clip_id: str, stage: str, config_hash: str) -> str:
    """Artifact directory of a (clip, stage, config), relative to the workdir."""
    return f"clips/{clip_id}/{stage}-{config_hash}"


# Stage instances that have run setup() in this process, keyed by (stage name, config hash).
_READY: dict[tuple[str, str], Stage] = {}


def _ready_stage(task: Task) -> Stage:
    key = (task.stage.name, task.config_hash)
    stage = _READY.get(key)
    if stage is None:
        stage = task.stage
        stage.setup()
        _READY[key] = stage
    return stage


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


def base_row(task: Task, started: dt.datetime, seconds: float) -> dict[str, Any]:
    return {
        "schema_version": schema_version(task.stage.schema),
        "clip_id": task.clip.clip_id,
        "stage": task.stage.name,
        "stage_version": task.stage.version,
        "config_hash": task.config_hash,
        "source": task.clip.source,
        "status": Status.OK.value,
        "reason": None,
        "reason_code": None,
        "error_type": None,
        "error": None,
        "artifact_dir": None,
        "started_at": started,
        "seconds": float(seconds),
        "host": socket.gethostname(),
    }


def failed_row(
    task: Task,
    error_type: str,
    message: str,
    started: dt.datetime | None = None,
    seconds: float = 0.0,
    reason_code: str | None = None,
):
    """A ``failed`` row with every stage column null; ``reason_code`` defaults to ``<stage>.error``."""
    started = started or dt.datetime.now(dt.UTC)
    row = base_row(task, started, seconds)
    code = reason_code or f"{task.stage.name}.error"
    row.update(status=Status.FAILED.value, error_type=error_type, error=message or error_type, reason_code=code)
    for name in task.stage.schema.names:
        row.setdefault(name, None)
    return row


def execute(task: Task) -> dict[str, Any]:
    """Run ``task`` and return its manifest row (never raises for a stage error)."""
    started = dt.datetime.now(dt.UTC)
    t0 = time.perf_counter()
    workdir = Path(task.workdir)
    clip_dir = workdir / "clips" / task.clip.clip_id
    clip_dir.mkdir(parents=True, exist_ok=True)
    _remove_stale(clip_dir, task.stage.name)
    rel = artifact_relpath(task.clip.clip_id, task.stage.name, task.config_hash)
    tmp = clip_dir / f".tmp-{task.stage.name}-{task.config_hash}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    upstream_dirs = {
        name: workdir / row["artifact_dir"] for name, row in task.upstream_rows.items() if row.get("artifact_dir")
    }
    try:
        stage = _ready_stage(task)
        if task.threads is not None:
            stage = stage.with_threads(task.threads)
        result = stage.process(task.clip, task.upstream_rows, StageContext(workdir, tmp, upstream_dirs))
        if not isinstance(result, StageResult):
            raise TypeError(f"stage {task.stage.name!r} returned {type(result).__name__}, not StageResult")
        row = base_row(task, started, time.perf_counter() - t0)
        row.update({k: _plain(v) for k, v in result.columns.items()})
        for name in task.stage.schema.names:
            row.setdefault(name, None)
        row["status"] = Status(result.status).value
        row["reason"] = result.reason
        row["reason_code"] = _checked_code(task.stage.name, stage.reason_code(result))
        rows_to_table([row], task.stage.schema)  # validates names and types inside the worker
        if any(tmp.iterdir()):
            payload = task.settings if task.settings is not None else hash_payload(task.stage, {})
            record = settings_record(payload, task.config_hash, task.clip.clip_id, task.clip.source, task.upstream_rows)
            write_settings(tmp, record)
            commit_dir(tmp, workdir / rel)
            row["artifact_dir"] = rel
        return row
    except SchemaError as exc:
        code = f"{task.stage.name}.schema_error"
        return failed_row(task, "SchemaError", str(exc), started, time.perf_counter() - t0, code)
    except Exception as exc:  # the stage boundary: any error becomes a failed row
        _write_traceback(clip_dir, task, exc)
        message = str(exc).strip().splitlines()[0] if str(exc).strip() else repr(exc)
        code = failure_code(task.stage.name, exc)
        return failed_row(task, type(exc).__name__, message[:2000], started, time.perf_counter() - t0, code)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _checked_code(stage: str, code: str | None) -> str | None:
    """``code`` when it is None or a well-formed code of ``stage``; else a SchemaError."""
    if code is not None and not (REASON_CODE.fullmatch(code) and code.startswith(f"{stage}.")):
        raise SchemaError(f"stage {stage!r} gave reason code {code!r}; codes are '{stage}.<lower_case_words>'")
    return code


def _remove_stale(clip_dir: Path, stage: str) -> None:
    """Drop temp / trash directories a killed run left for this (clip, stage). Safe because the
    workdir lock admits one run, and a run has at most one task per (clip, stage) in flight."""
    for pattern in (f".tmp-{stage}-*", f".trash-{stage}-*"):
        for stale in clip_dir.glob(pattern):
            shutil.rmtree(stale, ignore_errors=True)


def _write_traceback(clip_dir: Path, task: Task, exc: BaseException) -> None:
    try:
        logs = clip_dir / "logs"
        logs.mkdir(exist_ok=True)
        text = "".join(traceback.format_exception(exc))
        (logs / f"{task.stage.name}-{task.config_hash}.error.txt").write_text(text)
    except OSError:
        log.debug("could not write traceback for %s", task.key, exc_info=True)
