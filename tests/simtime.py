"""Simulated time for the loops under test: a clock that only a sleep moves on."""

from __future__ import annotations


class SimClock:
    """Call it for the time; :meth:`sleep` moves it on at once (a test's stall is a sleep too)."""

    def __init__(self, now: float = 0.0):
        self.now = now

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds
