"""``smdob``: the command line.  ``sim`` runs a scenario in virtual time, ``run`` as
processes over zenoh (``plant``, ``controller`` and ``recorder`` are those processes),
``demo`` the paper's Section 4 over zenoh, ``bench`` the benchmarks (:mod:`.entry`).

A bad scenario or argument is one line on stderr and exit status 2, never a traceback.

The package imports nothing until it is used, so that ``python -m smdob.cli`` (the
launcher's processes) can start opening its zenoh session before numpy is imported
(:mod:`.early`).
"""

from __future__ import annotations

import importlib


def main(argv: list[str] | None = None) -> int:
    from .entry import main as run

    return run(argv)


def __getattr__(name: str):  # the rest of the command line's names (demo_rate, PAPER, ...), on first use
    entry = importlib.import_module(f"{__name__}.entry")  # not "from . import": that asks this hook again
    try:
        return getattr(entry, name)
    except AttributeError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
