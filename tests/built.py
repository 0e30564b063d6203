"""The kernels built ahead of time (``python -m smdob.nodes.aot``, as the install step builds
them) for the tests that run them: built here unless they are, one build at a time across
the test workers."""

import fcntl
import subprocess
import sys
import tempfile
from pathlib import Path


def built_ahead_of_time() -> None:
    from controller import aot

    with open(Path(tempfile.gettempdir()) / "smdob-aot-build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if aot.why_not() is not None:
            r = subprocess.run([sys.executable, "-m", "smdob.nodes.aot"], capture_output=True, text=True, timeout=600)
            assert r.returncode == 0 and aot.why_not() is None, r.stderr
