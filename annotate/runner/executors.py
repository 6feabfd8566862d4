"""Executors: where tasks run. Both speak the same tiny interface, so the driver (and the stages)
cannot tell them apart and both produce the same manifests.

- :class:`InlineExecutor`: in the calling process, one task at a time (``--workers 0``; debugging).
- :class:`LocalExecutor`: a process pool on this machine (``spawn`` start method, so no thread pool
  state of torch/OpenMP is inherited across fork). A worker that dies (segfault, OOM kill) breaks the
  pool; the pool is rebuilt and the task is reported as lost so the driver can retry it. Its
  :class:`~annotate.runner.budget.Budget` (the machine's CPUs and memory unless given) caps what the tasks
  in flight hold together; the driver starts a task when its memory and a CPU are free, on the CPUs that
  are (at most what it asks for, or its share of the idle ones up to its stage's ``max_cpus``).
- :class:`RayExecutor`: Ray tasks with per-stage resource requests (cpus, gpus, memory).
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing as mp
import os
from collections.abc import Iterable
from typing import Any, Protocol

from annotate.logging_setup import setup_logging
from annotate.runner.budget import Budget
from annotate.runner.task import Task, execute

log = logging.getLogger(__name__)


class WorkerLost(RuntimeError):
    """The process running a task died before returning a row."""


class Executor(Protocol):
    #: most tasks in flight at once
    slots: int
    #: what the tasks in flight may ask for together (``Stage.task_resources``); None: the executor
    #: schedules by the requests itself (Ray) or runs one task at a time (inline)
    budget: Budget | None

    def submit(self, task: Task) -> Any: ...
    def wait(self, handles: Iterable[Any], timeout: float) -> list[Any]: ...
    def result(self, handle: Any) -> dict[str, Any]: ...
    def close(self) -> None: ...


class _Done:
    def __init__(self, row: dict[str, Any]) -> None:
        self.row = row


class InlineExecutor:
    """Runs each task at submit time in this process."""

    slots = 1
    budget = None

    def submit(self, task: Task) -> _Done:
        return _Done(execute(task))

    def wait(self, handles: Iterable[Any], timeout: float) -> list[Any]:
        return list(handles)

    def result(self, handle: _Done) -> dict[str, Any]:
        return handle.row

    def close(self) -> None:
        pass


def _init_worker(verbosity: int) -> None:
    setup_logging(verbosity)
    # One task per core: keep numeric libraries from oversubscribing the machine.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:  # pragma: no cover
        pass


class LocalExecutor:
    """A pool of ``workers`` processes whose tasks together ask for at most ``budget`` (default: this
    machine's CPUs and memory)."""

    def __init__(self, workers: int, verbosity: int = -1, budget: Budget | None = None) -> None:
        if workers < 1:
            raise ValueError("LocalExecutor needs at least one worker")
        self.slots = workers
        self.budget = budget or Budget.of_machine()
        self._verbosity = verbosity
        self._pool: cf.ProcessPoolExecutor | None = None

    def _get_pool(self) -> cf.ProcessPoolExecutor:
        if self._pool is None:
            self._pool = cf.ProcessPoolExecutor(
                max_workers=self.slots,
                mp_context=mp.get_context("spawn"),
                initializer=_init_worker,
                initargs=(self._verbosity,),
            )
        return self._pool

    def submit(self, task: Task) -> cf.Future:
        try:
            return self._get_pool().submit(execute, task)
        except cf.process.BrokenProcessPool:
            self._reset()
            return self._get_pool().submit(execute, task)

    def wait(self, handles: Iterable[Any], timeout: float) -> list[Any]:
        done, _ = cf.wait(list(handles), timeout=timeout, return_when=cf.FIRST_COMPLETED)
        return list(done)

    def result(self, handle: cf.Future) -> dict[str, Any]:
        try:
            return handle.result()
        except cf.process.BrokenProcessPool as exc:
            self._reset()
            raise WorkerLost(f"worker process died: {exc}") from exc

    def _reset(self) -> None:
        if self._pool is not None:
            log.warning("a worker process died; restarting the pool")
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class RayExecutor:
    """Ray tasks; connects to ``address`` or starts a private local instance bound to loopback. Each task
    asks Ray for its stage's :meth:`~stages.base.Stage.task_resources`."""

    budget = None

    def __init__(self, address: str | None = None, workers: int | None = None) -> None:
        import ray

        self._ray = ray
        self._owns_instance = False
        if not ray.is_initialized():
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                # A private single-node instance: loopback only, no dashboard.
                os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
                ray.init(
                    num_cpus=workers or os.cpu_count(),
                    include_dashboard=False,
                    _node_ip_address="127.0.0.1",
                    log_to_driver=False,
                    configure_logging=False,
                )
                self._owns_instance = True
        self.slots = max(1, int(ray.cluster_resources().get("CPU", 1)) * 2)
        self._remote = ray.remote(execute)

    def submit(self, task: Task) -> Any:
        res = task.stage.task_resources()
        return self._remote.options(
            num_cpus=res.cpus,
            num_gpus=res.gpus,
            memory=int(res.memory_mb) * 1024 * 1024,
            max_retries=0,
            name=f"{task.stage.name}:{task.clip.clip_id[:8]}",
        ).remote(task)

    def wait(self, handles: Iterable[Any], timeout: float) -> list[Any]:
        refs = list(handles)
        if not refs:
            return []
        ready, _ = self._ray.wait(refs, num_returns=1, timeout=timeout)
        if ready:
            more, _ = self._ray.wait(refs, num_returns=len(refs), timeout=0)
            ready = list({id(r): r for r in [*ready, *more]}.values())
        return ready

    def result(self, handle: Any) -> dict[str, Any]:
        from ray.exceptions import RayError

        try:
            return self._ray.get(handle)
        except RayError as exc:
            raise WorkerLost(f"ray task lost: {type(exc).__name__}: {exc}") from exc

    def close(self) -> None:
        if self._owns_instance:
            self._ray.shutdown()
