"""A fixed-rate loop on absolute deadlines, and the timing figures it keeps.

Tick k is due at ``t0 + k / rate``.  ``wait()`` sleeps to the next due tick and
returns its index.  When the process was held up past the next deadline (a stall of
the machine, a slow step), the loop does not run the missed ticks back to back: it
goes on with the newest due tick and counts the ones skipped as missed, so nothing
piles up after a stall.  A tick also counts as missed when it started after the next
tick's deadline.  The clock and the sleep are parameters, so tests run on simulated
time.

A loop may keep a clock of its own that is not its host's (a controller's board, modelled):
``stretch`` scales its period, and ``lateness`` (seconds, each in [0, period)) delays each
tick's deadline, tick k by ``lateness[k % len(lateness)]``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .stats import Recent

WINDOW_S = 10.0  # deadline misses are also counted per window of this many seconds


class FixedRateLoop:
    def __init__(
        self,
        rate_hz: float,
        clock=time.perf_counter,
        sleep=time.sleep,
        max_ticks: int | None = None,
        stretch: float = 1.0,
        lateness: np.ndarray | None = None,
    ):
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz: expected a positive number, got {rate_hz!r}")
        self.period = 1.0 / float(rate_hz) * stretch
        self._lateness = None if lateness is None or not np.any(lateness) else np.asarray(lateness, dtype=float)
        self._clock, self._sleep = clock, sleep
        self.t0: float | None = None
        self.tick = -1
        self._k0 = 0  # the first tick run (a sample-clocked loop starts at its sender's tick)
        self.ticks_run = 0
        self.missed = 0
        self._last: tuple[int, float] | None = None  # (tick, start) of the previous tick
        self._jitter = Recent()
        self._work = Recent()  # per tick: from waking to the next wait(), the loop's own work
        self._woke: float | None = None
        self._window_ticks = max(1, int(round(WINDOW_S * rate_hz)))
        self.missed_per_window: list[int] = []

    def start(self, t0: float | None = None) -> None:
        self.t0 = self._clock() if t0 is None else t0
        self.started_wall = time.time() - (self._clock() - self.t0)  # for lining up with other loops

    def due(self, k: int) -> float:
        if self._lateness is not None:
            return self.t0 + k * self.period + float(self._lateness[k % self._lateness.size])
        return self.t0 + k * self.period

    def wait(self) -> int:
        """Sleep until the next due tick; return its index (ticks skipped by a stall are missed)."""
        if self.t0 is None:
            self.start()
        k = self.tick + 1
        now = self._clock()
        if self._woke is not None:
            self._work.append(now - self._woke)
        latest_due = int(math.floor((now - self.t0) / self.period))
        if latest_due > k:  # held up past tick k's window: skip to the newest
            self._miss(k, latest_due - k)
            k = latest_due
        delay = self.due(k) - now
        if delay > 0:
            self._sleep(delay)
            now = self._clock()
        if now > self.due(k + 1):  # started after the next deadline
            self._miss(k, 1)
        return self._ran(k, now)

    def _ran(self, k: int, now: float) -> int:
        """Tick k started at ``now``: its jitter, |interval - period|, against the previous tick
        when that one ran too (an interval across skipped ticks is a miss, not a jitter)."""
        if self._last is not None and self._last[0] == k - 1:
            self._jitter.append(abs(now - self._last[1] - self.period))
        self._last = (k, now)
        self._woke = now
        self.tick = k
        self.ticks_run += 1
        return k

    def _miss(self, k: int, count: int) -> None:
        self.missed += count
        w = (k - self._k0) // self._window_ticks
        while len(self.missed_per_window) <= w:
            self.missed_per_window.append(0)
        self.missed_per_window[w] += count

    def report(self) -> dict:
        """``ticks``, ``deadline_miss_fraction`` over the ticks due, period jitter p50/p99 [s],
        and the work per tick p50/p99 [s] (from waking up to the next :meth:`wait`)."""
        due = self.tick + 1 - self._k0 if self.tick >= 0 else 0
        jitter, work = self._jitter.values(), self._work.values()
        windows = self.missed_per_window + [0] * (-(-due // self._window_ticks) - len(self.missed_per_window))
        return {
            "rate_hz": 1.0 / self.period,
            "started_wall": getattr(self, "started_wall", None),
            "ticks_due": due,
            "ticks_run": self.ticks_run,
            "missed": self.missed,
            "deadline_miss_fraction": self.missed / due if due else 0.0,
            "jitter_p50_s": float(np.percentile(jitter, 50)) if jitter.size else None,
            "jitter_p99_s": float(np.percentile(jitter, 99)) if jitter.size else None,
            "work_p50_s": float(np.percentile(work, 50)) if work.size else None,
            "work_p99_s": float(np.percentile(work, 99)) if work.size else None,
            "window_s": WINDOW_S,
            "missed_per_window": windows,
        }


class SampleLoop(FixedRateLoop):
    """The same figures for a loop the samples clock: tick k is the period of the k-th sample
    (its sender's tick), not a deadline of its own.

    :meth:`arrived` takes the place of :meth:`FixedRateLoop.wait`: it is called, without
    sleeping, when the sample of tick k has come.  A tick that never came, or came after the
    next one was due, is missed as the fixed-rate loop counts it; a sample of an older tick
    (the sender restarted, from a snapshot) starts the count again from it.  The jitter is
    between consecutive samples' arrivals, as between two fixed-rate ticks' starts, and the
    work per tick from an arrival to the next :meth:`waiting`."""

    def arrived(self, k: int) -> int:
        now = self._clock()
        if self.t0 is None or k <= self.tick:  # the first sample, or a sender gone back
            self._k0 += k - (self.tick + 1)  # the ticks due go on counting from here
            self.t0, self.tick, self._last = now - k * self.period, k - 1, None
            self.started_wall = time.time() - (now - self.t0)
        if k > self.tick + 1:  # the ticks in between never came
            self._miss(self.tick + 1, k - self.tick - 1)
        elif self._last is not None and now > self._last[1] + 2 * self.period:
            self._miss(k, 1)  # came after the next one was due (a stall of ours or the sender's)
        return self._ran(k, now)

    def waiting(self) -> None:
        """The tick's work is done: the loop waits for the next sample."""
        if self._woke is not None:
            self._work.append(self._clock() - self._woke)
            self._woke = None


def quantiles(values, qs=(50, 99)) -> dict:
    """``{"p50": .., "p99": .., "max": .., "n": ..}`` of ``values`` (None when empty); a
    :class:`transport.stats.Recent` gives its quantiles over the kept values and the max
    and count over all."""
    if isinstance(values, Recent):
        a, n, top = values.values(), values.count, values.max
    else:
        a = np.asarray(values, dtype=float)
        n, top = int(a.size), (float(a.max()) if a.size else None)
    out = {f"p{q}": (float(np.percentile(a, q)) if a.size else None) for q in qs}
    out["max"] = float(top) if n else None
    out["n"] = int(n)
    return out
