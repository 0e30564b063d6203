"""The command line's commands (``smdob.cli`` imports this module on first use): ``sim``
runs a scenario in virtual time, ``run`` as processes over zenoh (``plant``,
``controller`` and ``recorder`` are those processes), ``demo`` the paper's Section 4 over
zenoh, ``bench`` the benchmarks.

A bad scenario or argument is one line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys

from ..scenario import ScenarioError
from .args import PROCESS_ROLES, parse, sweep_options
from .commands import (
    expand_scenario,
    run_monitor_command,
    run_networked,
    run_process,
    run_replay,
    run_sim,
)
from .ros2 import run_bridge_command, run_export
from .spread import run_plan

PAPER = pathlib.Path(__file__).resolve().parent.parent.parent / "scenarios" / "paper.toml"
RING = PAPER.parent / "ring1000.toml"
# What smdob run's six processes need at each rate, all together (CPU seconds per second, the
# paper scenario, after issue 10's cuts).  200 and 100 Hz measured on 2 cores (`smdob run
# --set controller.rate_hz=R`, `smdob bench --network`): 1.45 and 0.8-0.9.  500 Hz and 1 kHz
# saturate 2 cores (1.9 measured), so their need is estimated as the zenoh floor measured
# beside them (1.1-1.3 and 1.7-1.8) plus the processes' Python work per tick (about 150 and
# 300 us of CPU a tick in each of six processes).  The CPU does not scale with the rate:
# zenoh's threads cost most per wake-up.  The loops keep their deadlines up to about
# USABLE_SHARE of the cores: on 2 cores 1.45 (72 %) missed 0.0-0.1 %, 1.75 at 250 Hz
# (87 %) 0.5-1.3 %.
CPU_NEEDED = {1000.0: 3.6, 500.0: 2.1, 200.0: 1.45, 100.0: 0.85}
USABLE_SHARE = 0.75
DEMO_RATES = tuple(CPU_NEEDED)


def demo_rate(cores: int, say=True) -> float:
    """The highest of DEMO_RATES whose CPU need fits USABLE_SHARE of ``cores``; says why."""
    for rate in DEMO_RATES:
        if CPU_NEEDED[rate] <= USABLE_SHARE * cores:
            break
    if say:
        print(
            f"smdob demo: {rate:g} Hz. Six processes need about {CPU_NEEDED[rate]:.2g} CPU-s/s at this rate "
            f"({CPU_NEEDED[1000.0]:g} at 1 kHz), and their loops keep their deadlines up to about "
            f"{USABLE_SHARE:.0%} of this host's {cores} cores; --rate HZ overrides.",
            file=sys.stderr,
        )
    return rate


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    try:
        if args.command == "sim":
            figures = not args.no_figures
            return run_sim(
                args.scenario, args.overrides, args.out, figures=figures, every=args.record_every, mcap=args.mcap
            )
        if args.command == "demo":
            scenario = args.scenario if args.scenario is not None else PAPER
            if args.in_process:
                return run_sim(scenario, [], args.out)
            rate = args.rate if args.rate is not None else demo_rate(os.cpu_count() or 1)
            return run_networked(
                argparse.Namespace(
                    scenario=scenario,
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
        if args.command == "plan":
            return run_plan(args)
        if args.command == "replay":
            return run_replay(args)
        if args.command == "monitor":
            return run_monitor_command(args)
        if args.command == "export":
            return run_export(args)
        if args.command == "bridge":
            return run_bridge_command(args)
        if args.command == "scenario":
            return expand_scenario(args)
        if args.command == "sweep":
            from ..sweep.run import run_sweep

            return run_sweep(sweep_options(args))
        if args.command in PROCESS_ROLES:
            return run_process(args)
        if args.command == "bench":
            return _bench(args)
        if args.command == "firmware":
            from .firmware import run_firmware

            return run_firmware(args)
    except ScenarioError as exc:
        print(f"smdob: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("smdob: interrupted", file=sys.stderr)
        return 130
    return 2


def _bench(args) -> int:
    """``smdob bench``: the section its flag names, or the default one."""
    if args.soak:
        from ..bench.soak import run_soak

        return run_soak(PAPER, minutes=args.minutes)
    if args.sweep:
        from ..bench.sweep import run_sweep_bench

        return run_sweep_bench(PAPER, repeat=args.repeat if args.repeat != 5 else 3, quick=args.quick)
    if args.scale:
        from ..bench.scale import run_scale_bench

        return run_scale_bench(PAPER, quick=args.quick)
    if args.restart:
        from ..bench.restart import run_restart_bench

        rate = args.rate if args.rate is not None else 1000.0
        return run_restart_bench(PAPER, rate=rate, runs=args.runs, figure=args.figure)
    if args.tick:
        from ..bench.tick import run_tick_bench

        return run_tick_bench(PAPER)
    if args.swarm:
        from ..bench.swarm import run_swarm_bench

        return run_swarm_bench(
            RING, seconds=args.seconds, repeat=args.repeat if args.repeat != 5 else 3, followers=args.followers
        )
    if args.network:
        from ..bench.network import run_network_bench

        return run_network_bench(PAPER, seconds=args.seconds, repeat=args.repeat if args.repeat != 5 else 3)
    from ..bench.core import run_bench

    return run_bench(PAPER, repeat=args.repeat, quick=args.quick)
