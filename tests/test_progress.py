"""The run's progress log lines (stderr not a terminal): one per stage at a fixed interval and at the end,
with done/total, counts, rate and ETA."""

from __future__ import annotations

import logging

import pytest

from annotate.runner.progress import Progress


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_lines_come_at_the_interval_with_rate_and_eta(caplog: pytest.LogCaptureFixture) -> None:
    clock = Clock()
    p = Progress(["ingest", "sfm"], {"ingest": 10, "sfm": 10}, enabled=True, interval=30.0, clock=clock)
    assert p.logging  # pytest's captured stderr is not a terminal
    caplog.set_level(logging.INFO, logger="annotate.progress")
    for t, stage, status in ((5, "ingest", "ok"), (20, "ingest", "rejected"), (29, "ingest", "ok")):
        clock.now = 100.0 + t
        p.update(stage, status)
    assert caplog.messages == []  # under 30 s since the start: nothing yet
    p.drop_downstream("ingest")  # the rejected clip never reaches sfm
    clock.now = 140.0
    p.tick()
    assert caplog.messages == [
        "ingest: 3/10 done (ok 2, rejected 1, failed 0), 0.075 clip/s, ETA 1m33s",  # 7 left at 3 / 40 s
        "sfm: 0/9 done (ok 0, rejected 0, failed 0), 0 clip/s, ETA ?",
    ]
    clock.now = 150.0
    p.update("sfm", "failed")  # 10 s after the last lines: none
    assert len(caplog.messages) == 2
    p.close()  # the end: every stage once more
    assert caplog.messages[2:] == [
        "ingest: 3/10 done (ok 2, rejected 1, failed 0), 0.06 clip/s, ETA 1m57s",
        "sfm: 1/9 done (ok 0, rejected 0, failed 1), 0.02 clip/s, ETA 6m40s",
    ]


def test_disabled_progress_says_nothing(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="annotate.progress")
    p = Progress(["ingest"], {"ingest": 2}, enabled=False, interval=0.0)
    p.update("ingest", "ok")
    p.close()
    assert caplog.messages == [] and not p.bars
