"""Starting a node process: a fresh interpreter that runs at the niceness the launcher
chooses and gets SIGTERM when the launcher dies.

This module imports nothing heavy at its top.
"""

from __future__ import annotations

import os
import signal
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from subprocess import Popen

# numpy's OpenBLAS starts a pool of threads at import, one per core, that a node process
# never uses (no BLAS call on any node's path). A value in the environment wins.
NODE_ENV = {"OPENBLAS_NUM_THREADS": "1"}
PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """Linux: SIGTERM when the process that started this one dies.  As a ``preexec_fn``,
    import ``ctypes`` before the fork (an import in the forked child can deadlock), as
    :func:`spawn_logged` and the zenoh floor's bench do."""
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


def spawn_logged(argv: list[str], log_path, env: dict | None = None, nice: int = 0) -> Popen:
    """A fresh interpreter (never a fork of this one: zenoh sessions are not fork-safe)
    writing to ``log_path``, unbuffered and without colour codes, with one BLAS thread
    (:data:`NODE_ENV`), that gets SIGTERM if we die (``env``: more environment variables;
    ``nice``: added to its niceness, before its exec)."""
    import ctypes  # noqa: F401 - here, not in the forked child: an import there can deadlock
    import subprocess

    env = {**NODE_ENV, **os.environ, "PYTHONUNBUFFERED": "1", "NO_COLOR": "1", **(env or {})}

    def prepare():
        die_with_parent()
        if nice:
            _renice(nice)

    with open(log_path, "w") as log:
        return subprocess.Popen(
            argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, preexec_fn=prepare, env=env
        )
