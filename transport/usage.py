"""What a process costs the host, from the operating system: CPU seconds (user and system,
every thread of the process, zenoh's included) per second of run, and resident memory."""

from __future__ import annotations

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
