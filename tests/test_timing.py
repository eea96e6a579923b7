"""The shared stage timer."""

from __future__ import annotations

import time

from czo.timing import Stopwatch


def test_laps_add_up_per_stage_in_first_recorded_order(monkeypatch):
    clock = iter([10.0, 11.5, 11.75, 12.0, 14.25])
    monkeypatch.setattr(time, "perf_counter", lambda: next(clock))
    watch = Stopwatch()  # starts at 10.0
    assert watch.lap("encode") == 1.5
    assert watch.lap("voting") == 0.25
    watch.restart()  # at 12.0: the 0.25 s since the last lap belong to no stage
    assert watch.lap("encode") == 2.25
    assert watch.seconds == {"encode": 1.5 + 2.25, "voting": 0.25}
    assert list(watch.seconds) == ["encode", "voting"]
