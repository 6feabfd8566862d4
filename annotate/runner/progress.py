"""Progress of a run, per selected stage: on a terminal one tqdm bar per stage with ok/rejected/failed
counts; otherwise (a log file, a batch job) one log line per stage every ``interval`` seconds and at the
end: done/total, the counts, the rate since the run started and the time left at that rate."""

from __future__ import annotations

import logging
import sys
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence

from tqdm import tqdm

log = logging.getLogger("annotate.progress")


def _duration(seconds: float) -> str:
    if seconds < 1:
        return "<1s"
    seconds = round(seconds)
    if seconds < 60:
        return f"{seconds}s"
    if seconds < 3600:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"


class Progress:
    def __init__(
        self,
        stages: Sequence[str],
        totals: Mapping[str, int],
        *,
        enabled: bool,
        interval: float = 30.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.stages = list(stages)
        self.totals = {s: int(totals.get(s, 0)) for s in self.stages}
        self.counts: dict[str, Counter] = {s: Counter() for s in self.stages}
        self.bars: dict[str, tqdm] = {}
        self.logging = enabled and not sys.stderr.isatty()
        self.interval = interval
        self.clock = clock
        self.started = self.last_line = clock()
        if enabled and not self.logging:
            width = max(len(s) for s in self.stages)
            for i, s in enumerate(self.stages):
                self.bars[s] = tqdm(total=self.totals[s], desc=s.ljust(width), position=i, leave=True, unit="clip")

    def update(self, stage: str, status: str) -> None:
        self.counts[stage][status] += 1
        bar = self.bars.get(stage)
        if bar is not None:
            c = self.counts[stage]
            bar.set_postfix_str(f"ok={c['ok']} rejected={c['rejected']} failed={c['failed']}", refresh=False)
            bar.update(1)
        self.tick()

    def drop_downstream(self, stage: str) -> None:
        """A clip stopped at ``stage``: it will not reach the stages after it."""
        for s in self.stages[self.stages.index(stage) + 1 :]:
            self.totals[s] = max(0, self.totals[s] - 1)
            bar = self.bars.get(s)
            if bar is not None and bar.total:
                bar.total -= 1
                bar.refresh()

    def tick(self) -> None:
        """Log the progress lines when ``interval`` seconds have passed since the last ones."""
        now = self.clock()
        if self.logging and now - self.last_line >= self.interval:
            self.last_line = now
            self._log(now)

    def line(self, stage: str, now: float | None = None) -> str:
        """``sfm: 12/40 done (ok 10, rejected 1, failed 1), 0.25 clip/s, ETA 1m52s``."""
        now = self.clock() if now is None else now
        c, total = self.counts[stage], self.totals[stage]
        done = sum(c.values())
        rate = done / max(now - self.started, 1e-9)
        left = max(total - done, 0)
        eta = "0s" if left == 0 else _duration(left / rate) if rate > 0 else "?"
        return (
            f"{stage}: {done}/{total} done (ok {c['ok']}, rejected {c['rejected']}, failed {c['failed']}), "
            f"{rate:.3g} clip/s, ETA {eta}"
        )

    def _log(self, now: float) -> None:
        for s in self.stages:
            if self.totals[s] or self.counts[s]:
                log.info("%s", self.line(s, now))

    def close(self) -> None:
        for bar in self.bars.values():
            bar.close()
        if self.logging:
            self._log(self.clock())
