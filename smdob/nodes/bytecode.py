"""The project's bytecode, compiled once by the launcher instead of in every process.

Python compiles a module's source at each import unless a current ``.pyc`` of it is cached
in ``__pycache__``.  An editable install (``pip install -e``) writes none, and where
``PYTHONDONTWRITEBYTECODE`` is set (it is on these machines) the interpreter never writes
one either: every process of a run compiled the project's modules from source, 0.10-0.15 s
of each process's start here (a restarted controller, alone: 0.61 s from exec to its
handshake without them, 0.49 s with them, median of 5).  :func:`refresh` writes the missing
and stale ones (``compileall``, which leaves current files alone: 17 ms here when nothing
changed) before the processes of a run (and a sweep's pool workers) start, which then only
read them.  A read-only install (a wheel, whose installer compiled it already) is left as
it is.
"""

from __future__ import annotations

import compileall
import importlib.util
import py_compile

PACKAGES = ("controller", "plant_sim", "transport", "smdob")


def package_dirs() -> list[str]:
    """The folders of the project's packages, wherever they are installed."""
    dirs = []
    for name in PACKAGES:
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.submodule_search_locations:
            dirs.extend(spec.submodule_search_locations)
    return dirs


def refresh() -> bool:
    """Compile the project's missing or stale ``.pyc`` files; False when some could not be
    written (a read-only folder), which only costs those modules' compile at import."""
    ok = True
    for folder in package_dirs():
        # time stamps, as the interpreter writes them (SOURCE_DATE_EPOCH would make them hashes,
        # which compileall then rewrites at every launch)
        ok = compileall.compile_dir(folder, quiet=2, invalidation_mode=py_compile.PycInvalidationMode.TIMESTAMP) and ok
    return ok
