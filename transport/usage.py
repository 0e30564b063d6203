"""What a process costs the host, from the operating system: CPU seconds (user and system,
every thread of the process, zenoh's included) per second of run, and resident memory."""

from __future__ import annotations

import os
import resource
import time


def _rss_mib() -> float | None:
    """The resident set now (``/proc/self/statm``, Linux), or None where there is none."""
    try:
        with open("/proc/self/statm", encoding="ascii") as fh:
            pages = int(fh.read().split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return pages * resource.getpagesize() / 2**20


class ProcessUsage:
    """CPU and memory of this process from :meth:`start` (or construction) to :meth:`report`."""

    def __init__(self):
        self.start()

    def start(self) -> None:
        self._wall0 = time.perf_counter()
        self._ru0 = resource.getrusage(resource.RUSAGE_SELF)

    def report(self) -> dict:
        """``cpu_user_s``, ``cpu_system_s``, ``cpu_per_s`` (their sum per second of wall time
        since the start), ``peak_rss_mib`` (the process's high-water mark) and ``rss_mib`` (now)."""
        ru = resource.getrusage(resource.RUSAGE_SELF)
        wall = time.perf_counter() - self._wall0
        user, system = ru.ru_utime - self._ru0.ru_utime, ru.ru_stime - self._ru0.ru_stime
        return {
            "cpu_user_s": user,
            "cpu_system_s": system,
            "cpu_per_s": (user + system) / wall if wall > 0 else None,
            "peak_rss_mib": ru.ru_maxrss / 1024.0,  # KiB on Linux
            "rss_mib": _rss_mib(),
        }


def process_age_s() -> float | None:
    """Seconds since this process was exec'd (``/proc/self/stat`` against ``/proc/uptime``,
    Linux, to the kernel's 10 ms clock tick), or None where there is no ``/proc``."""
    try:
        with open("/proc/self/stat", encoding="ascii") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        with open("/proc/uptime", encoding="ascii") as fh:
            uptime = float(fh.read().split()[0])
    except (OSError, ValueError, IndexError):
        return None
    start_ticks = int(fields[19])  # field 22 of stat(5); fields[0] is field 3
    return uptime - start_ticks / os.sysconf("SC_CLK_TCK")


class StartClock:
    """When a process's start-up phases ended, in seconds since its exec (``marks``);
    ``mark`` costs a clock read, so the
    first command's mark can sit on the hot path.  ``step_down``: what :meth:`started` adds
    to the process's niceness."""

    def __init__(self, step_down: int = 0):
        age = process_age_s()
        self.exec_wall = time.time() - (age if age is not None else 0.0)
        self.marks: dict[str, float] = {}
        self.step_down = step_down
        self.nice_at_start = _niceness()

    def niceness(self) -> dict:
        """The main thread's niceness when the clock started and now (None: unknown)."""
        return {"at_start": self.nice_at_start, "now": _niceness()}

    def started(self) -> None:
        """The start is over: step down by ``step_down`` (once)."""
        if self.step_down:
            lower_priority(self.step_down)
            self.step_down = 0

    def mark(self, phase: str) -> None:
        if phase not in self.marks:
            self.marks[phase] = round(time.time() - self.exec_wall, 4)


def _niceness() -> int | None:
    try:
        return os.getpriority(os.PRIO_PROCESS, 0)  # Linux: the calling thread's
    except OSError:
        return None


def lower_priority(by: int) -> None:
    """Add ``by`` to the niceness of every thread of this process.  Linux keeps a niceness
    per thread, so ``os.nice`` would leave the threads zenoh started before; raising one's
    own niceness needs no privilege.  Threads that end meanwhile are skipped."""
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except (OSError, ValueError):
        tids = [0]  # no /proc: this thread only
    for tid in tids:
        try:
            os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + by))
        except OSError:
            pass
