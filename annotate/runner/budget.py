"""The local executor's machine budget: how many CPUs and how much memory the tasks in flight may ask for
together, so that ``--workers`` processes whose stages each start several threads neither oversubscribe the
machine nor run it out of memory. Ray schedules by the same requests (:meth:`stages.base.Stage.task_resources`).

A task starts when its memory fits beside what is in flight (or nothing is in flight: a task that asks for
more memory than the machine has runs alone rather than never) and at least one CPU is free. It is granted
the CPUs it asks for, or the whole CPUs that are free when fewer are (a 2-thread stage beside a 1-CPU task on
2 cores runs on 1 thread rather than waiting, which is much slower: docs/benchmarks.md). When fewer tasks are
ready to start than CPUs are free, each gets its share of the free CPUs, up to its stage's
:meth:`~stages.base.Stage.max_cpus`, so one clip, or the last clip of a run, uses every core.

Threads are not part of what a task computes: mvs's depths and matches' matches are the same on any number
(tested), and COLMAP's models on 2 threads vary from run to run anyway. A stage whose output depends on its
threads and is set to 1 always gets 1 and stays bit-reproducible (``--reproducible``).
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

    def grant(
        self, in_use: Resources, request: Resources, alone: bool, most: float | None = None, sharers: int = 1
    ) -> Resources | None:
        """What a task asking for ``request`` gets if it starts now, while ``in_use`` is taken (``alone``:
        nothing is), or None when it must wait: its request, with ``cpus`` cut to the whole CPUs free
        when fewer are free (at least one must be), or raised towards ``most`` (the stage's
        :meth:`~stages.base.Stage.max_cpus`; None: the request) when its share of the free CPUs is larger:
        the whole free CPUs divided among the ``sharers`` tasks ready to start now, itself included."""
        free = self.cpus - in_use.cpus
        if not alone and in_use.memory_mb + request.memory_mb > self.memory_mb + 1e-9:
            return None
        if request.cpus <= free + 1e-9:
            share = math.floor((free + 1e-9) / max(1, sharers))
            if most is not None and most > request.cpus and share > request.cpus:
                return replace(request, cpus=float(min(most, share)))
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
