"""``python -m smdob.cli.standby``: a warm standby for a controller's restart.

``smdob run --restart-with standby`` starts one such process beside the run for each
controller restart its faults plan.  It is a fresh interpreter like every other process of
the run (never a fork: zenoh sessions are not fork-safe), which does a controller's imports
and then waits, asleep, for one line on its stdin: the order to become a process of the
run,

    {"argv": ["controller", "scenario.json", "--run", ...], "log": "logs/controller-2-restart1.log",
     "sent": 1797506809.66}

It then writes to that log and runs the command line as ``python -m smdob.cli ARGV`` would,
its start counted from when the order was sent (:func:`transport.usage.start_here`; an
order that came during the imports waited for them), not from its exec.  Its stdin closed
without an order ends it with status 0 (the launcher then stops it with SIGTERM anyway,
and it dies with the launcher); an order it cannot read is one line on stderr and status 2.
While it waits it ignores SIGINT: a Ctrl-C reaches the whole process group, and the
launcher stops the run itself.

What it stands in for: a supervisor that keeps a warm process for a role, as a redundant
controller does, not a computer that reboots.  A reboot has to exec, import and start, and
a restart that does (the default, ``--restart-with exec``) takes 0.3-0.6 s here from exec to
its first command, most of it the interpreter and numpy (docs/results.md, "Restarts").
"""

from __future__ import annotations

import json
import os
import signal
import sys

# What a controller's start imports (smdob.cli.commands.run_process, run_role): done while
# the run has no need of the CPU, and only once.
import zenoh  # noqa: F401

import transport.node  # noqa: F401
import transport.security  # noqa: F401
from transport import usage

from ..nodes import controller, snapshots  # noqa: F401
from . import commands  # noqa: F401
from . import main as cli_main


def read_order(line: str) -> tuple[list[str], str, float | None]:
    """``(argv, log, sent)`` of an order line; ValueError naming what is wrong."""
    try:
        order = json.loads(line)
    except ValueError as exc:
        raise ValueError(f"the order is not JSON ({exc})") from None
    if not isinstance(order, dict):
        raise ValueError("the order is not an object with argv and log")
    argv, log = order.get("argv"), order.get("log")
    if not isinstance(argv, list) or not argv or not all(isinstance(a, str) for a in argv):
        raise ValueError("the order's argv is not a non-empty list of strings")
    if not isinstance(log, str) or not log:
        raise ValueError("the order's log is not a path")
    sent = order.get("sent")
    if sent is not None and (isinstance(sent, bool) or not isinstance(sent, (int, float))):
        raise ValueError("the order's sent is not a time")
    return argv, log, sent


def main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    line = sys.stdin.readline() if sys.stdin is not None else ""
    if not line.strip():
        return 0  # not needed
    try:
        argv, log, sent = read_order(line)
        fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    except (ValueError, OSError) as exc:
        print(f"smdob standby: {exc}", file=sys.stderr)
        return 2
    usage.start_here(sent)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # as in any process of the run
    sys.stdout.flush()
    sys.stderr.flush()
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    return cli_main(argv)


if __name__ == "__main__":
    sys.exit(main())
