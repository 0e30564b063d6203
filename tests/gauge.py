"""The host's gauge for a real-time test, measured in that test, beside its run.

A real-time run misses deadlines for two kinds of reasons: its own (the project got slower)
and the host's (other work took the cores, or the machine stalled).  Only the second may
skip a test.  :class:`HostGauge`, around the run, measures the host alone:

- ``other_cores``: the CPU that work outside this test took while the run lasted, in cores
  (``/proc/stat``'s busy time, steal included, less this process's and its children's
  CPU: the run's processes are its descendants, waited for when it ends);
- ``bare_miss``: the deadline misses of a bare fixed-rate loop at the run's rate, a thread
  of this process at this process's priority (above the run's processes, which run at
  niceness +19), so that the run's own CPU does not delay it: it misses only when the
  machine stalls or other work at that priority holds both cores.

``busy()`` names what of the two exceeds its limit, with the figures; a test that finds real
time did not hold skips with that reason, and fails when the gauge says the host was free.
"""

from __future__ import annotations

import os
import resource
import threading
import time

import pytest

from transport.loop import FixedRateLoop

# Other work's CPU that leaves the run less than it needs.  Nine 5 s runs of the paper scenario
# at 200 Hz on this 2-core host, each inside this gauge: with other work at 0.00-0.36 cores the
# worst process missed 0.1-1.4 % of its deadlines, at 0.64-1.37 cores 3.3-19.7 % (the run itself
# took 0.6-0.9 of a core, summary.json's timing.cpu_total_per_s).
OTHER_CORES_SHARE = 0.25  # of the host's cores
# A bare loop misses next to nothing at 200 Hz on an idle host (0 of 1,000 in the issue's
# measurement); 1 % of its ticks is a stall of the machine of at least that share of the run.
BARE_MISS_LIMIT = 0.01


def _busy_seconds() -> float:
    """The time every core spent on anything but idling and waiting for I/O, in seconds."""
    with open("/proc/stat", encoding="ascii") as f:
        fields = [int(x) for x in f.readline().split()[1:]]
    user, nice, system, idle, iowait, irq, softirq, steal = (fields + [0] * 8)[:8]
    return (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")


def _ours() -> float:
    """This process's CPU and that of its children it has waited for, in seconds."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


class HostGauge:
    """``with HostGauge(rate_hz) as gauge: <the run>``; then ``gauge.busy()``, or
    ``gauge.did_not_hold(what)`` where the run fell short."""

    def __init__(self, rate_hz: float):
        self.rate_hz = rate_hz
        self.cores = len(os.sched_getaffinity(0))
        self._stop = threading.Event()
        self._loop = FixedRateLoop(rate_hz)
        self._thread = threading.Thread(target=self._bare, daemon=True)

    def _bare(self) -> None:
        while not self._stop.is_set():
            self._loop.wait()

    def __enter__(self) -> HostGauge:
        self._t0, self._busy0, self._ours0 = time.monotonic(), _busy_seconds(), _ours()
        self._loop.start()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        wall = time.monotonic() - self._t0
        self.wall_s = wall
        self.other_cores = max(0.0, (_busy_seconds() - self._busy0) - (_ours() - self._ours0)) / wall
        due = self._loop.ticks_run + self._loop.missed
        self.bare_miss = self._loop.missed / due if due else 0.0

    def figures(self) -> str:
        return (
            f"other work took {self.other_cores:.2f} of {self.cores} cores over {self.wall_s:.1f} s, "
            f"a bare {self.rate_hz:g} Hz loop beside the run missed {100 * self.bare_miss:.2f} %"
        )

    def busy(self) -> str | None:
        """Why the host was too busy for the run to be judged, with the figures, or None."""
        over = []
        if self.other_cores > OTHER_CORES_SHARE * self.cores:
            over.append(f"other work over {OTHER_CORES_SHARE * self.cores:.2f} cores")
        if self.bare_miss > BARE_MISS_LIMIT:
            over.append(f"the bare loop over {100 * BARE_MISS_LIMIT:g} %")
        return f"the host was busy ({', '.join(over)}): {self.figures()}" if over else None

    def did_not_hold(self, what: str, detail: str = "") -> None:
        """The run fell short (``what``): skip the test on a busy host, with the reason; fail it on
        a free one, with the figures and ``detail``."""
        busy = self.busy()
        if busy is not None:
            pytest.skip(f"{what}: {busy}")
        pytest.fail(f"{what} on a free host: {self.figures()}{detail}")
