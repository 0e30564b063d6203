"""Keep numba's disk cache honest about the code a compiled function calls.

numba's ``cache=True`` keys a function's cached machine code on its own source file's
time stamp only.  A kernel in ``kernels.py`` that calls the laws of ``laws.py`` (compiled
into it) therefore loaded its old code after ``laws.py`` changed: a stale cache once made
the implicit step look ten times slower than it was.  :func:`drop_stale` removes the cache
index of every function of a module that is older than any source it depends on, before
anything is loaded, so numba compiles again and writes a fresh one.

:func:`without_blas_probe` keeps numba's first load in a process from importing scipy
(:mod:`controller.jit` runs numba's registry loading inside it).
"""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path


def drop_stale(module_file: str, sources: list[str]) -> int:
    """Remove the numba cache indexes (``__pycache__/<module>.*.nbi``) of ``module_file``
    older than the newest of ``sources`` (the module itself among them); returns how many."""
    here = Path(module_file)
    try:
        newest = max(os.stat(s).st_mtime for s in sources)
    except OSError:
        return 0
    dropped = 0
    for index in (here.parent / "__pycache__").glob(f"{here.stem}.*.nbi"):
        try:
            if index.stat().st_mtime < newest:
                index.unlink()
                dropped += 1
        except OSError:  # another process dropped or rewrote it first
            pass
    return dropped


@contextlib.contextmanager
def without_blas_probe():
    """numba's first compile or cache load in a process imports its array-math registry,
    which asks whether a BLAS is there for ``np.dot`` by importing ``scipy.linalg``: 0.6 s
    of a controller's 1.0 s first kernel load here (cProfile), when scipy is installed.
    The kernels use no BLAS; inside this block ``scipy.linalg`` cannot be imported, so the
    probe answers "none" at once.  Afterwards scipy imports as usual (only numba's
    ``np.dot`` and ``np.linalg`` stay unavailable to code compiled in the process)."""
    if "numba.np.arraymath" in sys.modules or "scipy.linalg" in sys.modules:
        yield  # probed already, or scipy.linalg is loaded anyway
        return
    sys.modules["scipy.linalg"] = None  # type: ignore[assignment]
    try:
        yield
    finally:
        if "scipy.linalg" in sys.modules and sys.modules["scipy.linalg"] is None:
            del sys.modules["scipy.linalg"]
