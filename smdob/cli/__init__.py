"""``smdob``: the command line.  ``sim`` runs a scenario in virtual time, ``run`` as
processes over zenoh (``plant``, ``controller`` and ``recorder`` are those processes),
``demo`` the paper's Section 4 over zenoh, ``bench`` the benchmarks.

A bad scenario or argument is one line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys

from ..scenario import ScenarioError
from .args import parser, sweep_options
from .commands import run_networked, run_process, run_sim

PAPER = pathlib.Path(__file__).resolve().parent.parent.parent / "scenarios" / "paper.toml"
# What smdob run's six processes cost at 1 kHz, all together (CPU seconds per second; measured
# on the paper scenario, `smdob bench --network`), and the share of a host's cores up to
# which their loops keep their deadlines (measured on 2 cores: 1.9 of 2 misses a third, 0.4
# of 2 at 200 Hz misses 0.1 %, 0.95 at 500 Hz 7 %).
CPU_AT_1KHZ = 1.9
USABLE_SHARE = 0.4
DEMO_RATES = (1000.0, 500.0, 200.0, 100.0)


def demo_rate(cores: int, say=True) -> float:
    """The highest of DEMO_RATES whose expected CPU fits USABLE_SHARE of ``cores``; says why."""
    for rate in DEMO_RATES:
        if CPU_AT_1KHZ * rate / 1000.0 <= USABLE_SHARE * cores:
            break
    if say:
        print(
            f"smdob demo: {rate:g} Hz. Six processes need about {CPU_AT_1KHZ * rate / 1000:.2g} CPU-s/s at this rate "
            f"({CPU_AT_1KHZ:g} at 1 kHz), and their loops keep their deadlines up to about "
            f"{USABLE_SHARE:.0%} of this host's {cores} cores; --rate HZ overrides.",
            file=sys.stderr,
        )
    return rate


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        if args.command == "sim":
            return run_sim(args.scenario, args.overrides, args.out, figures=not args.no_figures)
        if args.command == "demo":
            if args.in_process:
                return run_sim(PAPER, [], args.out)
            rate = args.rate if args.rate is not None else demo_rate(os.cpu_count() or 1)
            return run_networked(
                argparse.Namespace(
                    scenario=PAPER,
                    overrides=[f"controller.rate_hz={rate!r}"],
                    lockstep=False,
                    duration=None,
                    out=args.out,
                    agents_per_process=1,
                    zenoh_config=None,
                    no_figures=False,
                    access_control=None,
                    tls=None,
                    fault=[],
                )
            )
        if args.command == "run":
            return run_networked(args)
        if args.command == "sweep":
            from ..sweep.run import run_sweep

            return run_sweep(sweep_options(args))
        if args.command in ("plant", "controller", "recorder"):
            return run_process(args)
        if args.command == "bench":
            if args.soak:
                from ..bench.soak import run_soak

                return run_soak(PAPER, minutes=args.minutes)
            if args.sweep:
                from ..bench.sweep import run_sweep_bench

                return run_sweep_bench(PAPER, repeat=args.repeat if args.repeat != 5 else 3, quick=args.quick)
            if args.tick:
                from ..bench.tick import run_tick_bench

                return run_tick_bench(PAPER)
            if args.network:
                from ..bench.network import run_network_bench

                return run_network_bench(PAPER, seconds=args.seconds, repeat=args.repeat if args.repeat != 5 else 3)
            from ..bench.core import run_bench

            return run_bench(PAPER, repeat=args.repeat, quick=args.quick)
    except ScenarioError as exc:
        print(f"smdob: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("smdob: interrupted", file=sys.stderr)
        return 130
    return 2
