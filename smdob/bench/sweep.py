"""``smdob bench --sweep``: the impaired virtual network, each figure beside a baseline of the same command.

1. One 30 s paper-scenario run over an impaired virtual network (20 ms, 20 % loss on
   every link): the fast path of :func:`smdob.sim.network.simulate_network`, median of
   ``repeat`` runs, against the message-by-message reference path through the
   controllers' own code (median of 2), and against ``smdob sim`` without a network.
2. The 60-run grid of the issue (delays 0, 5, 10, 20, 50 ms x drop rates 0, 0.1, 0.2,
   0.4 x 3 seeds, 30 s each) on ``jobs`` worker processes, as ``smdob sweep`` runs it:
   wall time and runs per second (targets: within 2 minutes, issue 4; within 10 s, issue 12).
"""

from __future__ import annotations

import os
import tempfile
import time
import warnings

from ..scenario import load
from ..sim.network import simulate_network, simulate_network_reference
from ..sim.runner import simulate
from ..sweep.grid import SweepOptions
from ..sweep.run import run_sweep
from .core import median_wall

IMPAIRED = ["network.default.delay_ms=20", "network.default.loss=0.2"]  # section 1's run: every link


def run_sweep_bench(paper_path, repeat: int = 3, quick: bool = False, jobs: int | None = None) -> int:
    extra = ["duration_s=3", "metrics.tail_s=1"] if quick else []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plain = load(paper_path, extra)
        sc = load(paper_path, extra + IMPAIRED)
    simulate(plain)
    simulate_network(sc)  # kernel loads
    print(f"smdob bench --sweep: paper scenario, {sc.duration_s:g} s at {sc.rate_hz:g} Hz")
    fast, _ = median_wall(lambda: simulate_network(sc), repeat)
    ref, _ = median_wall(lambda: simulate_network_reference(sc), min(repeat, 2))
    base, _ = median_wall(lambda: simulate(plain), repeat)
    print("\n1. one run, 20 ms delay and 20 % loss on every link")
    print(f"  smdob sim, impaired (fast path)        {fast:8.3f} s   (median of {repeat})")
    print(f"  reference, message by message          {ref:8.3f} s   ({ref / fast:.1f}x the fast path)")
    print(f"  smdob sim, no network                  {base:8.3f} s   (the network costs {fast / base:.1f}x)")

    jobs = jobs or os.cpu_count() or 1
    wall = grid_wall(paper_path, jobs, extra)
    print(
        f"\n2. the 60-run grid on {jobs} processes: {wall:.1f} s, including the workers' start "
        f"({60 / wall:.2f} runs/s; targets: within 120 s, issue 4, and within 10 s, issue 12)"
    )
    return 0


def grid_wall(paper_path, jobs: int, extra: list[str] = ()) -> float:
    """Seconds of the issue's 60-run grid on ``jobs`` worker processes, as ``smdob sweep``
    runs it (the workers' start included, no figures, no thresholds)."""
    with tempfile.TemporaryDirectory() as out:
        args = SweepOptions(
            str(paper_path),
            delay_ms="0,5,10,20,50",
            drop="0,0.1,0.2,0.4",
            seeds=3,
            jobs=jobs,
            no_thresholds=True,
            no_figures=True,
            out=out,
            overrides=tuple(extra),
        )
        t0 = time.perf_counter()
        run_sweep(args)
        return time.perf_counter() - t0
