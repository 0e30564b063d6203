"""Warm standbys for a run's controller restarts (``smdob run --restart-with standby``).

One waiting process (``python -m smdob.cli.standby``) for each controller restart the run's
faults plan, at most :data:`MAX_STANDBYS`; later restarts exec.  A standby is started with
the run at the launcher's priority, as a restarted controller starts: its imports
(0.3-0.4 s of CPU) go ahead of the run's processes while they start, and then it sleeps on
its stdin.  With compiled kernels (``--restart-kernels auto``, the default for a standby,
or ``compiled``) it also loads the run's kernels first (``--warm``: about 0.5 s of CPU more,
a few seconds on a cold cache), about 103 MB resident; about 38 MB with interpreted ones.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

MAX_STANDBYS = 4
PREFIX = ["-m", "smdob.cli"]  # what a process's command line runs, after the interpreter


class Standbys:
    """The run's waiting standbys, in the order they were started (``standby-1`` ...)."""

    def __init__(self):
        self.waiting: list[tuple[str, subprocess.Popen]] = []
        self.pids: list[int] = []  # every standby started, for run.json

    def start(self, count: int, spawn) -> None:
        """``count`` standbys (at most MAX_STANDBYS); ``spawn(argv, name)`` starts one with its
        stdin a pipe and its output in ``logs/NAME.log``."""
        for k in range(min(count, MAX_STANDBYS)):
            name = f"standby-{k + 1}"
            self.waiting.append((name, spawn([sys.executable, "-m", "smdob.cli.standby"], name)))
        self.pids = [p.pid for _, p in self.waiting]

    def take(self, argv: list[str], log) -> subprocess.Popen | None:
        """A waiting standby ordered to run ``argv`` (``python -m smdob.cli ARGS``) into
        ``log``, or None when none is left alive; one found dead has its pipe closed."""
        if argv[1:3] != PREFIX:
            raise ValueError(f"a standby runs smdob.cli command lines, not {argv[:3]}")
        while self.waiting:
            _, sb = self.waiting.pop(0)
            if sb.poll() is None:
                order = {"argv": argv[3:], "log": str(log), "sent": time.time()}
                try:
                    sb.stdin.write((json.dumps(order) + "\n").encode())
                    sb.stdin.close()
                    return sb
                except OSError:  # it died meanwhile
                    pass
            _close(sb)
            sb.wait()
        return None

    def release(self) -> dict[str, subprocess.Popen]:
        """The unused standbys, told there is no order (their stdin closed), by name: for the
        launcher to stop with the run's processes."""
        left = dict(self.waiting)
        for sb in left.values():
            _close(sb)
        self.waiting = []
        return left


def _close(sb: subprocess.Popen) -> None:
    """Close a standby's stdin, whatever state its reader is in (gone: the flush fails)."""
    try:
        sb.stdin.close()
    except OSError:
        pass
