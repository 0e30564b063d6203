"""``smdob``: the command line.  ``sim`` runs a scenario in virtual time, ``run`` as
processes over zenoh (``plant``, ``controller`` and ``recorder`` are those processes),
``demo`` the paper's Section 4 over zenoh, ``bench`` the benchmarks (:mod:`.entry`).

A bad scenario or argument is one line on stderr and exit status 2, never a traceback.

The package imports nothing until it is used: a submodule asked for alone imports what
it needs and no more.
"""

from __future__ import annotations

import importlib

# what smdob.cli.entry lends this package on first use; anything else (a submodule asked for
# alone, a dunder a tool probes) is not looked for there, so that it imports nothing heavy
LENT = ("PAPER", "RING", "CPU_NEEDED", "USABLE_SHARE", "DEMO_RATES", "demo_rate")


def main(argv: list[str] | None = None) -> int:
    from .entry import main as run

    return run(argv)


def __getattr__(name: str):
    if name not in LENT:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.entry"), name)  # not "from . import": that asks this hook


def __dir__() -> list[str]:
    return sorted({*globals(), *LENT})
