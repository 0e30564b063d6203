"""The project's tests in one command (``python tests/run.py``; what CI runs): the in-process
tests on two cores, then the real-time ones alone, since they keep deadlines and nothing may run
beside them.  Arguments are passed to both pytest runs (``-k``, ``-x`` ...); the status is the
first failing run's, or 0."""

from __future__ import annotations

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
RUNS = (["-n", "2", "--dist", "loadfile", "-m", "not realtime"], ["-m", "realtime"])
NONE_COLLECTED = 5  # pytest's status when a selection leaves a run no test: not a failure here


def main(argv: list[str] | None = None) -> int:
    extra = sys.argv[1:] if argv is None else argv
    status = 0
    for args in RUNS:
        code = subprocess.call([sys.executable, "-m", "pytest", "-q", *args, *extra], cwd=ROOT)
        if code not in (0, NONE_COLLECTED) and status == 0:
            status = code
    return status


if __name__ == "__main__":
    sys.exit(main())
