"""The local executor's machine budget: how many CPUs and how much memory the tasks in flight may ask for
together, so that ``--workers`` processes whose stages each start several threads do not oversubscribe the
machine (two ``sfm`` tasks of 2 threads each on 2 cores), and tasks that each hold GBs do not run the
machine out of memory. Ray does the same from the same requests (:meth:`stages.base.Stage.task_resources`).

A task starts when its memory fits beside what is in flight (or nothing is in flight: a task that asks for
more memory than the machine has runs alone rather than never) and at least one CPU is free. It is granted
the CPUs it asks for, or the whole CPUs that are free when fewer are: a stage asking for 2 threads while a
1-CPU task holds one of 2 cores runs on 1 thread rather than leaving that core idle until both are free
(waiting for the whole request is much slower: docs/benchmarks.md). The thread count
is not part of what a task computes: the matches stage writes identical matches on 1 and 2 threads (tested),
and COLMAP's models on 2 threads vary from run to run anyway. A stage set to 1 thread always gets 1 and
stays bit-reproducible.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path

from stages.base import Resources


def available_cpus(cgroup: Path = Path("/sys/fs/cgroup")) -> int:
    """CPUs this process may run on: its affinity mask (which container CPU sets narrow), or the cgroup (v2)
    CPU quota when that is lower (``docker --cpus 2``: ``cpu.max`` reads "200000 100000"); at least 1."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover  (not Linux)
        n = os.cpu_count() or 1
    try:
        quota, period = (cgroup / "cpu.max").read_text().split()[:2]
    except (OSError, ValueError):
        return max(1, n)
    if quota.isdigit() and period.isdigit() and int(period) > 0:
        n = min(n, math.ceil(int(quota) / int(period)))
    return max(1, n)


def available_memory_mb(cgroup: Path = Path("/sys/fs/cgroup")) -> int:
    """Physical memory in MiB, or the cgroup (v2) limit of this process's container when that is lower."""
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2**20
    limit = cgroup / "memory.max"
    try:
        text = limit.read_text().strip()
    except OSError:
        return int(total)
    return int(min(total, int(text) // 2**20)) if text.isdigit() else int(total)


@dataclass(frozen=True)
class Budget:
    """What the tasks in flight may use together: ``cpus`` (cores) and ``memory_mb`` (MiB)."""

    cpus: float
    memory_mb: float

    def __post_init__(self) -> None:
        if self.cpus <= 0 or self.memory_mb <= 0:
            raise ValueError(f"a budget needs positive cpus and memory, got {self}")

    @classmethod
    def of_machine(cls, cpus: float | None = None, memory_mb: float | None = None) -> Budget:
        """This machine's CPUs and memory, or the figures given."""
        return cls(
            float(available_cpus() if cpus is None else cpus),
            float(available_memory_mb() if memory_mb is None else memory_mb),
        )

    def grant(self, in_use: Resources, request: Resources, alone: bool) -> Resources | None:
        """What a task asking for ``request`` gets if it starts now, while ``in_use`` is taken (``alone``:
        nothing is), or None when it must wait: its request, with ``cpus`` cut to the whole CPUs free
        when fewer are free (at least one must be)."""
        free = self.cpus - in_use.cpus
        if not alone and in_use.memory_mb + request.memory_mb > self.memory_mb + 1e-9:
            return None
        if request.cpus <= free + 1e-9:
            return request
        whole = math.floor(free + 1e-9)
        if whole >= 1:
            return replace(request, cpus=float(whole))
        return replace(request, cpus=min(request.cpus, self.cpus)) if alone else None

    def exceeded_by(self, request: Resources) -> bool:
        """Whether ``request`` alone is more memory than the budget (such a task runs alone)."""
        return request.memory_mb > self.memory_mb + 1e-9


def add(a: Resources, b: Resources, sign: int = 1) -> Resources:
    """``a + b`` (``sign = -1``: ``a - b``), field by field."""
    return Resources(
        cpus=a.cpus + sign * b.cpus, gpus=a.gpus + sign * b.gpus, memory_mb=int(a.memory_mb + sign * b.memory_mb)
    )
