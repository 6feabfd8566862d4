"""The driver: plans what is left to do from the manifests, feeds tasks to an executor clip by clip
(a clip moves to its next stage as soon as the previous one is done), and is the only writer of
manifests. Rows are buffered briefly and flushed as atomic part files, so a killed run loses at most
the clips in flight and the last few seconds of finished rows (whose artifacts are simply redone).
"""

from __future__ import annotations

import contextlib
import fcntl
import heapq
import logging
import time
from collections import Counter, defaultdict, deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from annotate.runner.budget import add as add_resources
from annotate.runner.executors import Executor, WorkerLost
from annotate.runner.progress import Progress
from annotate.runner.provenance import hash_payload
from annotate.runner.task import Task, failed_row
from manifests.parquet_io import read_latest, write_part
from manifests.schema import Status, declare_stage_schema
from stages.base import ClipInput, Resources, Stage, stable_hash
from stages.registry import ancestors

log = logging.getLogger(__name__)


class WorkdirLocked(RuntimeError):
    """Another run holds the workdir."""


@contextlib.contextmanager
def workdir_lock(workdir: Path) -> Iterator[None]:
    workdir.mkdir(parents=True, exist_ok=True)
    with open(workdir / ".annotate.lock", "w") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise WorkdirLocked(f"another annotate run is using {workdir}") from None
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def stage_hash(stage: Stage, upstream_hashes: Mapping[str, str]) -> str:
    """Config identity: the hash of :func:`~annotate.runner.provenance.hash_payload` (the stage's name,
    version, config, :meth:`~stages.base.Stage.identity` and the hashes of the stages it uses)."""
    return stable_hash(hash_payload(stage, upstream_hashes))


def resolve_dependencies(
    pipeline: Mapping[str, Stage], selected: Sequence[str], has_rows: Callable[[str, str], bool] | None = None
) -> tuple[dict[str, tuple[str, ...]], dict[str, str]]:
    """Dependencies in force and config hashes for a run.

    A stage's required dependencies are always in force; an optional one is when it takes part in the
    run: it is selected, or ``has_rows(stage, hash)`` says the workdir holds rows for its current config.
    ``pipeline`` must be in topological order. Returns (deps per stage, config hash per stage).
    """
    selected_set = set(selected)
    deps: dict[str, tuple[str, ...]] = {}
    hashes: dict[str, str] = {}
    active: set[str] = set()
    for name, stage in pipeline.items():
        opt = tuple(d for d in stage.optional if d in pipeline and d in active)
        deps[name] = (*stage.requires, *opt)
        hashes[name] = stage_hash(stage, {d: hashes[d] for d in deps[name]})
        if name in selected_set or (has_rows is not None and has_rows(name, hashes[name])):
            active.add(name)
    return deps, hashes


def config_hashes(pipeline: Mapping[str, Stage]) -> dict[str, str]:
    """Config hashes when only required dependencies are in force."""
    return resolve_dependencies(pipeline, ())[1]


@dataclass
class RunSummary:
    """What a run did: per stage, counts of the rows it wrote by status; plus clips it could not start."""

    counts: dict[str, Counter] = field(default_factory=lambda: defaultdict(Counter))
    blocked: dict[str, str] = field(default_factory=dict)  # clip_id -> why
    tasks_run: int = 0
    seconds: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "tasks_run": self.tasks_run,
            "seconds": round(self.seconds, 3),
            "stages": {s: dict(c) for s, c in self.counts.items()},
            "blocked": len(self.blocked),
        }


class _ManifestWriter:
    def __init__(self, workdir: Path, flush_seconds: float, flush_rows: int) -> None:
        self.workdir = workdir
        self.flush_seconds = flush_seconds
        self.flush_rows = flush_rows
        self.buffer: dict[str, list[dict[str, Any]]] = defaultdict(list)
        self.last_flush = time.monotonic()

    def add(self, row: dict[str, Any]) -> None:
        self.buffer[row["stage"]].append(row)
        n = sum(len(v) for v in self.buffer.values())
        if n >= self.flush_rows or time.monotonic() - self.last_flush >= self.flush_seconds:
            self.flush()

    def flush(self) -> None:
        for stage, rows in self.buffer.items():
            if rows:
                write_part(self.workdir, stage, rows)
        self.buffer.clear()
        self.last_flush = time.monotonic()


class Driver:
    """Runs ``selected`` stages of ``pipeline`` over clips.

    ``pipeline``: every stage instance (configured), in topological order, including unselected
    upstream stages (whose rows are read, not produced).
    """

    def __init__(
        self,
        pipeline: Mapping[str, Stage],
        selected: Sequence[str],
        workdir: Path,
        executor: Executor,
        *,
        flush_seconds: float = 5.0,
        flush_rows: int = 256,
        progress: bool = False,
        progress_interval: float = 30.0,
    ) -> None:
        self.pipeline = dict(pipeline)
        self.selected = list(selected)
        self.workdir = Path(workdir).resolve()
        self.executor = executor
        classes = {n: type(s) for n, s in self.pipeline.items()}
        self.deps, self.hashes = resolve_dependencies(self.pipeline, self.selected, self._has_rows)
        # what each selected stage's hash covers, for the settings.json of its artifact folders
        self.payloads = {
            name: hash_payload(self.pipeline[name], {d: self.hashes[d] for d in self.deps[name]})
            for name in self.selected
        }
        self.ancestors = {name: ancestors(name, classes, self.deps) for name in self.pipeline}
        self.writer = _ManifestWriter(self.workdir, flush_seconds, flush_rows)
        self.progress_enabled = progress
        self.progress_interval = progress_interval
        for name, stage in self.pipeline.items():
            declare_stage_schema(name, stage.schema)

    def _has_rows(self, stage: str, config_hash: str) -> bool:
        return read_latest(self.workdir, stage, config_hash).num_rows > 0

    # -- planning -----------------------------------------------------------------------------------
    def _load_rows(self, clip_ids: set[str]) -> dict[str, dict[str, dict[str, Any]]]:
        rows: dict[str, dict[str, dict[str, Any]]] = {}
        for name in self.pipeline:
            table = read_latest(self.workdir, name, self.hashes[name])
            rows[name] = {r["clip_id"]: r for r in table.to_pylist() if r["clip_id"] in clip_ids}
            stage = self.pipeline[name]
            for clip_id, row in list(rows[name].items()):
                if row["status"] == Status.OK.value and not stage.outputs_present(self.workdir, row):
                    log.info("%s: %s's outputs are gone; it runs again", clip_id[:8], name)
                    del rows[name][clip_id]
        return rows

    def _next_stage(self, clip_id: str, rows: Mapping[str, Mapping[str, dict[str, Any]]]) -> tuple[str | None, str]:
        """The next selected stage this clip needs, or (None, why-not)."""
        for name in self.selected:
            own = rows[name].get(clip_id)
            if own is not None and own["status"] == Status.OK.value:
                continue
            if own is not None and own["status"] == Status.REJECTED.value:
                return None, f"rejected by {name}"
            for dep in self.ancestors[name]:
                dep_row = rows[dep].get(clip_id)
                if dep_row is None:
                    return None, f"{name} needs {dep}, which has no row for the current config"
                if dep_row["status"] != Status.OK.value:
                    return None, f"stopped at {dep} ({dep_row['status']})"
            return name, ""
        return None, "done"

    def _task(self, clip: ClipInput, name: str, rows: Mapping[str, Mapping[str, dict[str, Any]]]) -> Task:
        upstream = {dep: rows[dep][clip.clip_id] for dep in self.ancestors[name]}
        return Task(clip, self.pipeline[name], self.hashes[name], str(self.workdir), upstream, self.payloads[name])

    # -- running ------------------------------------------------------------------------------------
    def run(self, clips: Sequence[ClipInput]) -> RunSummary:
        t0 = time.monotonic()
        summary = RunSummary()
        by_id = {c.clip_id: c for c in clips}
        order = {c.clip_id: i for i, c in enumerate(clips)}
        rows = self._load_rows(set(by_id))
        stage_index = {n: i for i, n in enumerate(self.selected)}

        ready: list[tuple[int, int, str, str]] = []  # (-stage index, clip order, clip_id, stage)
        todo = Counter()
        for clip in clips:
            nxt, why = self._next_stage(clip.clip_id, rows)
            if nxt is None:
                if why not in ("done",) and not why.startswith(("rejected", "stopped")):
                    summary.blocked[clip.clip_id] = why
                continue
            heapq.heappush(ready, (-stage_index[nxt], order[clip.clip_id], clip.clip_id, nxt))
            for name in self.selected[stage_index[nxt] :]:
                todo[name] += 1

        if not ready:
            self._finalize(rows, by_id)
            summary.seconds = time.monotonic() - t0
            return summary

        progress = Progress(self.selected, todo, enabled=self.progress_enabled, interval=self.progress_interval)
        in_flight: dict[Any, Task] = {}
        # What each stage's task asks for, and what the tasks in flight were granted together: under a
        # budget (the local pool) a task starts only with its memory and a CPU free, on the threads that
        # are free, up to its share of them when fewer tasks are ready than CPUs free (most: its stage's
        # max_cpus; annotate.runner.budget), so the workers neither oversubscribe the machine nor leave it idle.
        budget = self.executor.budget
        needs = {name: self.pipeline[name].task_resources() for name in self.selected}
        most = {name: self.pipeline[name].max_cpus() for name in self.selected}
        granted: dict[Any, Resources] = {}
        in_use = Resources(cpus=0.0, gpus=0.0, memory_mb=0)
        if budget is not None:
            for name, need in needs.items():
                if budget.exceeded_by(need):
                    log.warning(
                        "%s asks for %d MiB, more than the budget's %d MiB: its tasks run alone",
                        name,
                        need.memory_mb,
                        budget.memory_mb,
                    )

        def start(task: Task, grant: Resources | None = None) -> Task:
            """Submit ``task`` on ``grant`` (None: its whole request); returns the task as submitted."""
            nonlocal in_use
            grant = grant or needs[task.stage.name]
            task = replace(task, threads=max(1, int(grant.cpus)) if grant.cpus != needs[task.stage.name].cpus else None)
            handle = self.executor.submit(task)
            in_flight[handle] = task
            granted[handle] = grant
            in_use = add_resources(in_use, grant)
            return task

        # Tasks whose worker died. When a pool worker dies every task in flight is lost with it, so the
        # culprit is unknown: suspects are rerun one at a time, alone; a task lost while alone failed.
        suspects: deque[Task] = deque()
        solo: Task | None = None

        def push(clip_id: str, name: str) -> None:
            heapq.heappush(ready, (-stage_index[name], order[clip_id], clip_id, name))

        try:
            while ready or in_flight or suspects:
                if suspects and not in_flight:
                    suspect = suspects.popleft()
                    name = suspect.stage.name
                    alone = None if budget is None else budget.grant(in_use, needs[name], True, most[name])
                    solo = start(suspect, alone)
                while solo is None and not suspects and ready and len(in_flight) < self.executor.slots:
                    _, _, clip_id, name = ready[0]
                    sharers = min(len(ready), self.executor.slots - len(in_flight))
                    grant = (
                        None
                        if budget is None
                        else budget.grant(in_use, needs[name], not in_flight, most[name], sharers)
                    )
                    if budget is not None and grant is None:
                        break  # the head waits for room: no smaller task overtakes it, so none starves
                    heapq.heappop(ready)
                    start(self._task(by_id[clip_id], name, rows), grant)
                progress.tick()
                for handle in self.executor.wait(in_flight.keys(), timeout=1.0):
                    task = in_flight.pop(handle)
                    in_use = add_resources(in_use, granted.pop(handle), -1)
                    was_solo, solo = task is solo, None if task is solo else solo
                    try:
                        row = self.executor.result(handle)
                    except WorkerLost as exc:
                        if not was_solo:
                            log.warning("%s on %s: %s; will retry it alone", task.stage.name, task.clip.source, exc)
                            suspects.append(task)
                            continue
                        row = failed_row(
                            task,
                            "WorkerLost",
                            f"{exc} (the task was running alone)",
                            reason_code=f"{task.stage.name}.worker_lost",
                        )
                    self._record(row, rows, summary, progress)
                    if row["status"] == Status.OK.value:
                        nxt, _ = self._next_stage(task.clip.clip_id, rows)
                        if nxt is not None:
                            push(task.clip.clip_id, nxt)
                    else:
                        progress.drop_downstream(task.stage.name)
        finally:
            self.writer.flush()
            progress.close()
            for handle in list(in_flight):
                with contextlib.suppress(Exception):
                    handle.cancel()
        self._finalize(rows, by_id)
        summary.seconds = time.monotonic() - t0
        return summary

    def _finalize(self, rows: Mapping[str, Mapping[str, dict[str, Any]]], clip_ids: Iterable[str]) -> None:
        """Each selected stage's end-of-run hook (after the manifests are flushed), with this run's
        clips and their current rows."""
        for name in self.selected:
            stage = self.pipeline[name]
            stage.finalize(self.workdir, {c: rows[name].get(c) for c in clip_ids})

    def _record(self, row: dict[str, Any], rows: dict, summary: RunSummary, progress: Progress) -> None:
        stage = row["stage"]
        self.writer.add(row)
        rows[stage][row["clip_id"]] = row
        summary.counts[stage][row["status"]] += 1
        summary.tasks_run += 1
        progress.update(stage, row["status"])
        if row["status"] == Status.FAILED.value:
            log.warning("%s failed on %s: %s: %s", stage, row["source"], row["error_type"], row["error"])
