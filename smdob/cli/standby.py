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

With ``--warm SCENARIO`` and compiled kernels (``smdob run --restart-kernels``, ``auto``
for a standby) it loads the run's kernels before it waits (:func:`warm`).

What it stands in for: a supervisor that keeps a warm process for a role, as a redundant
controller does, not a computer that reboots.  A reboot has to exec, import and start, and
a restart that does (the default, ``--restart-with exec``) takes about 0.21 s here from exec
to its first command, most of it the interpreter and numpy (docs/results.md, "Restarts").
"""

from __future__ import annotations

import gc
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
from .entry import main as cli_main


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


def warm(scenario_path: str) -> None:
    """With compiled kernels (``SMDOB_KERNELS=compiled``): load the run's, as a controller's
    start would (:meth:`smdob.nodes.pack.Pack.warm_up`, the kernels' cache: about 0.5 s of
    CPU), before the order comes, so that the controller it becomes starts as fast as with
    the interpreted ones and steps as fast as the others.  Any follower will do: the kernels'
    types do not depend on which.  A scenario it cannot use is one line on stderr; the order
    then finds what is wrong with it."""
    from controller import jit

    if jit.INTERPRETED:
        return
    from ..follower import Follower
    from ..nodes.pack import Pack
    from ..scenario import ScenarioError, load

    try:
        sc = load(scenario_path)
    except (OSError, ScenarioError) as exc:
        print(f"smdob standby: --warm: {exc}", file=sys.stderr)
        return
    Pack(sc, [Follower(sc, "warm", 0)]).warm_up()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if argv[:1] == ["--warm"] and len(argv) == 2:
        warm(argv[1])
    elif argv:
        print(f"smdob standby: expected no arguments or --warm SCENARIO, got {' '.join(argv)}", file=sys.stderr)
        return 2
    gc.collect()  # what it imported and loaded, while the run has no need of the CPU, then frozen:
    gc.freeze()  # no collection after the takeover scans it (smdob.nodes.spawn.collect_again)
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
