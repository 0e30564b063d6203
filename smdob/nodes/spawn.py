"""Starting a node process, and what the node does first: both sides of the launcher's spawn.

The launcher (:func:`spawn_logged`) starts each process of a run as a fresh interpreter that
gets SIGTERM when the launcher dies and runs at a niceness the launcher chooses.  Setting
both between ``fork`` and ``exec`` (a ``preexec_fn``) makes ``subprocess`` fork the whole
launcher, 100 MB resident during a run, instead of ``vfork``: 2.3 against 0.2 ms a spawn
here, which a restarted controller's follower waits through on its safe command.  So a node
started as ``python -m smdob.cli ...`` (the launcher's command line for every process of the
run) is told both in its environment and sets them itself: the niceness first thing, before its
zenoh session's threads start, so that they inherit it (:func:`adopt_niceness`), the death
signal right after (:func:`adopt_death_signal`; ``smdob.cli``'s ``__main__`` calls both).
Any other command keeps the ``preexec_fn``.

This module imports nothing heavy at its top: a node imports it for those two before it
imports numpy.
"""

from __future__ import annotations

import gc
import os
import pathlib
import signal
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from subprocess import Popen

# numpy's OpenBLAS starts a pool of threads at import, one per core, that a node process
# never uses (no BLAS call on any node's path): with one thread, a controller's imports took
# 0.30 against 0.44 s of CPU (medians, alternating; docs/results.md, "Eighth pass"), which a
# run's start on a full host pays once per process.  An exec'd restart's first command it
# moves by less than this host's noise (0.355 against 0.360 s, medians of 6).  A value in the
# environment wins.
NODE_ENV = {"OPENBLAS_NUM_THREADS": "1"}
PARENT_ENV, NICE_ENV = "SMDOB_LAUNCHER_PID", "SMDOB_NICE"  # what a node adopts (adopt_niceness, ...)
NODE_COMMAND = ["-m", "smdob.cli"]  # the launcher's command line of a node: it adopts them itself
PR_SET_PDEATHSIG = 1


def node_path() -> str:
    """``PYTHONPATH`` of a node process, which starts without ``site`` (``python -S``):
    the launcher's own ``sys.path`` in its order (the user's ``PYTHONPATH``, the standard
    library, then the site-packages and what their ``.pth`` files added), and the folder that
    holds the project's packages if it is not on it (an editable install finds them by a hook
    that ``site`` installs).  ``site`` is 38 ms of a restarted controller's imports under
    ``python -X importtime`` here (setuptools' editable-install hook 17 ms, a ``.pth`` file's
    certifi 13 ms), which a node needs neither of; measured whole, idle, the start to the
    step objects ready took 0.204 against 0.219 s (docs/results.md, "Tenth pass")."""
    root = str(pathlib.Path(__file__).resolve().parents[2])  # above smdob/, beside controller/ and the rest
    path = [p for p in sys.path if p]
    return os.pathsep.join([*path, root] if root not in path else path)


def die_with_parent() -> None:
    """Linux: SIGTERM when the process that started this one dies.  As a ``preexec_fn``,
    import ``ctypes`` before the fork (an import in the forked child can deadlock), as
    :func:`spawn_logged` and the zenoh floor's bench do; a node imports it here."""
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)  # glibc or musl
    except (OSError, AttributeError):  # not Linux: the launcher's own stop still reaches it
        pass


def _renice(by: int) -> None:
    try:
        os.nice(by)
    except OSError:  # a host that refuses it: the process runs at the launcher's priority
        pass


def _number(name: str) -> int | None:
    """The integer in environment variable ``name`` (removed from the environment, so that
    nothing the node starts inherits it), or None; anything else is one line on stderr."""
    value = os.environ.pop(name, None)
    if value is None:
        return None
    try:
        return int(value)
    except ValueError:
        print(f"smdob: {name}={value!r} is not an integer: ignored", file=sys.stderr)
        return None


def adopt_niceness() -> None:
    """A node's first act, when the launcher started it: the niceness it was given
    (:data:`NICE_ENV`), before its zenoh session's threads start, which inherit it.  Until
    then (its exec and the interpreter's start, some 20 ms) it ran at the launcher's."""
    nice = _number(NICE_ENV)
    if nice:
        _renice(nice)


def adopt_death_signal() -> None:
    """SIGTERM when the launcher (:data:`PARENT_ENV`) dies, as the launcher used to set
    before the exec; a launcher gone before that (the node is no longer its child) is
    answered at once, with one line on stderr and the SIGTERM it would have sent.  Called
    right after the session has started opening (the ``ctypes`` import is 2 ms)."""
    parent = _number(PARENT_ENV)
    if parent is None:
        return
    die_with_parent()
    if os.getppid() != parent:
        print(f"smdob: the launcher (pid {parent}) is gone: stopping", file=sys.stderr, flush=True)
        os.kill(os.getpid(), signal.SIGTERM)


def collect_again() -> None:
    """A node's start is over (a controller's first command; a plant's or recorder's session
    open): the cyclic garbage collector, which ``python -m smdob.cli`` turned off for it,
    on again, with every object the start made frozen (:func:`gc.freeze`), so that no
    collection of the run scans them again.  Off, the start runs none of the 50-odd
    collections its imports' allocations trigger, one of them of the whole heap; frozen, a
    full collection of the run costs what its own objects cost, not the 6-10 ms (idle; 45-65
    ms in a run's start on this host) of a node's heap.  The start's few cycles of garbage
    are never freed.  Does nothing where the collector is on (a process started otherwise,
    a standby among them).  A lockstep controller's start is over when its session is open
    too (:func:`smdob.cli.commands.run_process`)."""
    if not gc.isenabled():
        gc.freeze()
        gc.enable()


def collect_again_within(seconds: float) -> None:
    """:func:`collect_again` after ``seconds`` at the latest, from a timer's thread: for a
    start that never ends (a controller that gets no sample to command on); no timer where
    the collector is on already."""
    if gc.isenabled():
        return
    import threading

    timer = threading.Timer(seconds, collect_again)
    timer.daemon = True
    timer.start()


def collector() -> dict:
    """The collector as a node's report gives it: on, and how many objects are frozen."""
    return {"on": gc.isenabled(), "frozen": gc.get_freeze_count()}


def spawn_logged(argv: list[str], log_path, env: dict | None = None, nice: int = 0, stdin=None) -> Popen:
    """A fresh interpreter (never a fork: zenoh sessions are not fork-safe) writing to
    ``log_path``, unbuffered and without colour codes, with one BLAS thread
    (:data:`NODE_ENV`), that gets SIGTERM if we die (``env``: more environment variables;
    ``nice``: added to its niceness; ``stdin``: ``subprocess.PIPE`` for a standby's order,
    else nothing).  A Python ``argv`` (``sys.executable ...``) runs without ``site``, on
    :func:`node_path`; ``SMDOB_NODE_SITE=1`` runs it with ``site``, for what only that sets up
    (code in ``.pth`` files, ``sitecustomize``: coverage of subprocesses, a debugger's or a
    tracer's hooks).  A node's command line (:data:`NODE_COMMAND`) adopts the niceness and
    the death signal itself (:func:`adopt_niceness`, :func:`adopt_death_signal`); any other
    (a standby's, ``-m smdob.cli.standby``, among them) gets them before its exec."""
    import subprocess

    python = bool(argv) and argv[0] == sys.executable
    node = python and argv[1:3] == NODE_COMMAND
    extra = dict(env or {})
    if python and os.environ.get("SMDOB_NODE_SITE") != "1":
        argv, extra = [argv[0], "-S", *argv[1:]], {"PYTHONPATH": node_path(), **extra}
    if node:
        extra.update({PARENT_ENV: str(os.getpid()), **({NICE_ENV: str(nice)} if nice else {})})
    else:
        import ctypes  # noqa: F401 - here, not in the forked child: an import there can deadlock
    env = {**NODE_ENV, **os.environ, "PYTHONUNBUFFERED": "1", "NO_COLOR": "1", **extra}

    def prepare():
        die_with_parent()
        if nice:
            _renice(nice)

    with open(log_path, "w") as log:
        return subprocess.Popen(
            argv,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL if stdin is None else stdin,
            preexec_fn=None if node else prepare,
            env=env,
        )
