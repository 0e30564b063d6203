"""``python -m smdob.cli.standby``: a warm standby for a controller's restart.

``smdob run --restart-with standby`` starts one such process beside the run for each
controller restart its faults plan.  It is a fresh interpreter like every other process of
the run (never a fork: zenoh sessions are not fork-safe), which does a controller's imports
and then waits, asleep, for one line on its stdin: the order to become a process of the
run,

    {"argv": ["controller", "scenario.json", "--run", ...], "log": "logs/controller-2-restart1.log"}

It then writes to that log and runs the command line as ``python -m smdob.cli ARGV`` would,
its start counted from the order (:func:`transport.usage.start_here`), not from its exec.
An empty stdin (the launcher closed it unused, or died) ends it with status 0; an order it
cannot read is one line on stderr and status 2.

What it stands in for: a supervisor that keeps a warm process for a role, as a redundant
controller does, not a computer that reboots.  A reboot has to exec, import and start, and
a restart that does (the default, ``--restart-with exec``) takes 0.35-0.6 s here, most of it
the interpreter and numpy (docs/results.md, "Restarts").
"""

from __future__ import annotations

import json
import os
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


def read_order(line: str) -> tuple[list[str], str]:
    """``(argv, log)`` of an order line; ValueError naming what is wrong."""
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
    return argv, log


def main() -> int:
    line = sys.stdin.readline()
    if not line.strip():
        return 0  # not needed
    try:
        argv, log = read_order(line)
        fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    except (ValueError, OSError) as exc:
        print(f"smdob standby: {exc}", file=sys.stderr)
        return 2
    usage.start_here()
    sys.stdout.flush()
    sys.stderr.flush()
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    return cli_main(argv)


if __name__ == "__main__":
    sys.exit(main())
