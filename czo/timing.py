"""Per-stage wall-clock timers: the ``seconds`` dictionaries of results and summaries."""

from __future__ import annotations

import time

__all__ = ["Stopwatch"]


class Stopwatch:
    """Seconds spent in consecutive stages of a computation.

    The watch starts when it is created; ``lap("encode")`` adds the time since the start,
    the previous lap or :meth:`restart` to ``seconds["encode"]`` (a stage met again adds up).

    Attributes
    ----------
    seconds : stage name -> seconds (``time.perf_counter`` differences), in the order the
        stages were first recorded.
    """

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._last = time.perf_counter()

    def lap(self, stage: str) -> float:
        """Record the time since the previous lap under ``stage``; return it."""
        now = time.perf_counter()
        spent = now - self._last
        self.seconds[stage] = self.seconds.get(stage, 0.0) + spent
        self._last = now
        return spent

    def restart(self) -> None:
        """Start the next stage now: the time since the previous lap belongs to no stage."""
        self._last = time.perf_counter()
