"""Progress display for the local runner: one tqdm bar per selected stage with ok/rejected/failed
counts. Disabled (no output) when stderr is not a terminal or when asked to be quiet."""

from __future__ import annotations

import sys
from collections import Counter
from collections.abc import Mapping, Sequence

from tqdm import tqdm


class Progress:
    def __init__(self, stages: Sequence[str], totals: Mapping[str, int], *, enabled: bool) -> None:
        self.stages = list(stages)
        self.enabled = enabled and sys.stderr.isatty()
        self.counts: dict[str, Counter] = {s: Counter() for s in self.stages}
        self.bars: dict[str, tqdm] = {}
        if self.enabled:
            width = max(len(s) for s in self.stages)
            for i, s in enumerate(self.stages):
                self.bars[s] = tqdm(total=totals.get(s, 0), desc=s.ljust(width), position=i, leave=True, unit="clip")

    def update(self, stage: str, status: str) -> None:
        self.counts[stage][status] += 1
        bar = self.bars.get(stage)
        if bar is not None:
            c = self.counts[stage]
            bar.set_postfix_str(f"ok={c['ok']} rejected={c['rejected']} failed={c['failed']}", refresh=False)
            bar.update(1)

    def drop_downstream(self, stage: str) -> None:
        """A clip stopped at ``stage``: it will not reach the stages after it."""
        for s in self.stages[self.stages.index(stage) + 1 :]:
            bar = self.bars.get(s)
            if bar is not None and bar.total:
                bar.total -= 1
                bar.refresh()

    def close(self) -> None:
        for bar in self.bars.values():
            bar.close()
