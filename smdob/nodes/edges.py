"""A controller process's edge figures: per key, the age, network time and waiting time of
the samples its steps used, bounded.  A tick stores its samples' stamps and arrival times
for all keys in one row; the times are worked out when the report asks."""

from __future__ import annotations

import numpy as np

from transport.loop import quantiles

BUDGET = 1 << 20  # stamps kept in all: rows x keys x 2
UNUSED = -1  # the stamp of a key no step used that tick (an idle row's)


class EdgeTimes:
    """One row a tick of every key's publish stamp and arrival time (wall-clock ns), and
    the tick's time, in a ring of at most :data:`BUDGET` values (65 536 ticks for a single
    follower's five keys, 4 993 for a process of 50 followers' 105 keys); each key's
    count, and its maxima over the whole run (folded in whenever the ring wraps).

    Noting key by key into rings of seconds cost 14 us a key here (three appends); a
    process of 50 followers at 100 Hz spent 1.5 ms of every tick on it.  A row now costs
    two list-to-row copies."""

    def __init__(self, keys, size: int | None = None):
        self.keys = list(keys)
        n = max(1, len(self.keys))
        self.size = size or int(min(1 << 16, max(1024, BUDGET // (2 * n))))
        self._stamps = np.full((self.size, n), UNUSED, dtype=np.int64)
        self._arrivals = np.zeros((self.size, n), dtype=np.int64)
        self._now = np.zeros(self.size, dtype=np.int64)
        self._i = 0
        self.count = np.zeros(n, dtype=np.int64)
        self._max = np.full((3, n), -np.inf)  # of the rows the ring has overwritten

    def note(self, items, now: int, used: np.ndarray | None = None) -> None:
        """``items[c]`` is key c's ``(message, arrival_ns)``; ``now`` wall-clock ns;
        ``used`` (booleans per key) the keys the tick's steps used, all when None."""
        i = self._i
        if i == 0 and self.count.any():
            self._fold()
        self._stamps[i] = [item[0].stamp_ns for item in items]
        self._arrivals[i] = [item[1] for item in items]
        self._now[i] = now
        if used is None:
            self.count += 1
        else:
            self._stamps[i, ~used] = UNUSED
            self.count += used
        self._i = (i + 1) % self.size

    def _times(self) -> np.ndarray:
        """``(3, rows, keys)`` seconds: age, network, waiting; NaN where unused or unwritten."""
        stamps, arrivals, now = self._stamps, self._arrivals, self._now[:, None]
        out = np.stack((now - stamps, arrivals - stamps, now - arrivals)).astype(float) * 1e-9
        out[:, stamps == UNUSED] = np.nan
        return out

    def _fold(self) -> None:
        self._max = np.fmax(self._max, np.nanmax(self._times(), axis=1, initial=-np.inf))

    def report(self) -> dict[str, dict]:
        """Per key, ``{"age_s", "network_s", "waiting_s"}``: quantiles over the kept rows,
        the count and the maximum over the whole run."""
        times = self._times()  # once for every key: (3, rows, keys)
        out = {}
        for c, key in enumerate(self.keys):
            n = int(self.count[c])
            figures = {}
            for d, name in enumerate(("age_s", "network_s", "waiting_s")):
                col = times[d, :, c]
                col = col[~np.isnan(col)]
                q = quantiles(col)
                top = max(float(self._max[d, c]), float(col.max()) if col.size else -np.inf)
                q["max"], q["n"] = (top if n else None), n
                figures[name] = q
            out[key] = figures
        return out
