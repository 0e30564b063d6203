"""Bounded statistics for processes that run for hours: nothing here grows with the run."""

from __future__ import annotations

import numpy as np


class Recent:
    """The most recent ``size`` values (a ring), with the count and maximum of all of them.

    ``quantiles`` are over the kept values: for a 1 kHz signal and the default size,
    about the last 65 s.  Memory is ``8 * size`` bytes, whatever the run's length."""

    def __init__(self, size: int = 1 << 16):
        self._buf = np.empty(size)
        self._i = 0
        self.count = 0
        self.max = -np.inf

    def append(self, value: float) -> None:
        self._buf[self._i] = value
        self._i = (self._i + 1) % self._buf.size
        self.count += 1
        if value > self.max:
            self.max = value

    def values(self) -> np.ndarray:
        return self._buf[: min(self.count, self._buf.size)]

    def __len__(self) -> int:
        return self.count
