"""Keep numba's disk cache honest about the code a compiled function calls.

numba's ``cache=True`` keys a function's cached machine code on its own source file's
time stamp only.  A kernel in ``kernels.py`` that calls the laws of ``laws.py`` (compiled
into it) therefore loaded its old code after ``laws.py`` changed: a stale cache once made
the implicit step look ten times slower than it was.  :func:`drop_stale` removes the cache
index of every function of a module that is older than any source it depends on, before
anything is loaded, so numba compiles again and writes a fresh one.
"""

from __future__ import annotations

import os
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
