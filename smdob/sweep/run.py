"""``smdob sweep``: tracking under a grid of network impairments, in virtual time.

Every grid point (protocol x delay x drop rate x jitter x seed) is one run of
:func:`smdob.sim.network.simulate_network` with ``network.default`` (or the channels given by
``--channels``) set to that delay, jitter and Bernoulli loss and ``network.seed`` to the
seed.  Runs go to ``--jobs`` worker processes.  The outputs:

- ``results.csv`` and ``results.json``: one row per run;
- ``heatmap_<protocol>.png``: median tail tracking RMS over the seeds, delay x drop;
- ``error_vs_delay.png`` and ``error_vs_drop.png``: the same medians as curves, with the
  seeds' range;
- two thresholds per protocol, by bisection on the median over the seeds: the largest
  tolerable delay (at no loss) and the critical drop rate (at no delay), where the tail
  tracking RMS first exceeds ``--threshold`` (default: ``--threshold-factor`` times the
  protocol's error on an ideal network) or the run is not stable.  Bisection assumes the
  error grows with the impairment; the grid's points bracket the search and the JSON
  keeps every bisection run.

Because each channel draws its random numbers per message, independently of the model's
parameters (:class:`transport.impairment.Channel`), points with the same seed share
their randomness: a lost message at drop 0.1 is lost at 0.2 too.  The curves differ by
the impairment, not by luck.
"""

from __future__ import annotations

import json
import os
import pathlib
import sys
import time
import warnings

from ..scenario import ScenarioError, load
from .grid import Point, SweepOptions, channel_prefixes, parse_grid, point_overrides
from .pool import Progress, Runner
from .report import headline, write_csv, write_figures
from .thresholds import thresholds
from .zenoh import parse_points, run_zenoh_points


def run_sweep(args: SweepOptions) -> int:
    if args.scheduler is not None and args.executor != "dask":
        raise ScenarioError("--scheduler: only with --executor dask")
    if args.axis:
        if args.rates or args.schemes or args.executor != "local" or args.transport != "virtual":
            raise ScenarioError("--axis: on its own, not with --rates, --schemes, --executor dask or --transport zenoh")
        from .axes import run_axes

        return run_axes(args)
    if args.against is not None:
        raise ScenarioError("--against: only with --axis")
    if args.rates or args.schemes:
        if args.executor != "local":
            raise ScenarioError("--executor dask: the network grid only, not --rates")
        from .rates import run_rates

        return run_rates(args)
    base, grid, out = _prepare(args)
    jobs = args.jobs or os.cpu_count() or 1
    points = [
        Point(p, d, q, j, s)
        for p in grid["protocols"]
        for j in grid["jitters"]
        for d in grid["delays"]
        for q in grid["drops"]
        for s in grid["seeds"]
    ]
    if args.executor == "dask":
        from .cluster import DaskRunner

        runner = DaskRunner(str(args.scenario), list(args.overrides), jobs, grid["channels"], args.scheduler)
    else:
        runner = Runner(str(args.scenario), list(args.overrides), jobs, grid["channels"])
    print(
        f"smdob sweep: {len(points)} runs of {base.duration_s:g} s ({base.name}) on "
        + (f"the dask scheduler at {args.scheduler}" if args.scheduler else f"{jobs} processes")
        + (" (dask)" if args.executor == "dask" else ""),
        file=sys.stderr,
    )
    wall0 = time.perf_counter()
    try:
        rows = runner.run(points, Progress(len(points)))
        grid_wall = time.perf_counter() - wall0
        limits, log = {}, []
        if not args.no_thresholds:
            for proto in grid["protocols"]:
                limits[proto] = thresholds(
                    runner, rows, proto, grid["delays"], grid["drops"], grid["jitters"][0], grid["seeds"],
                    args.threshold, args.threshold_factor, args.bisect_steps, log,
                )  # fmt: skip
    finally:
        runner.close()
    zenoh_rows = run_zenoh_points(args, base, grid, rows, out) if args.transport == "zenoh" else []
    all_rows = rows + log + zenoh_rows
    result = {
        "scenario": base.name,
        "duration_s": base.duration_s,
        "rate_hz": base.rate_hz,
        "channels": list(grid["channels"]),
        "grid": {k: grid[k] for k in ("protocols", "delays", "drops", "jitters", "seeds")},
        "runs": len(points),
        "jobs": jobs,
        "grid_wall_s": grid_wall,
        "runs_per_s": len(points) / grid_wall if grid_wall > 0 else None,
        "thresholds": limits,
        "rows": all_rows,
    }
    written = _write(args, out, grid, rows, all_rows, result)
    print(
        f"{len(points)} runs in {grid_wall:.1f} s ({len(points) / grid_wall:.2f} runs/s on {jobs} processes)"
        + (f", {len(log)} bisection runs" if log else "")
    )
    print(f"wrote {out}/: " + ", ".join(p.name for p in written))
    return 0


def _prepare(args: SweepOptions):
    """The base scenario (its warnings printed), the grid and the output folder; every bad
    option or grid extreme is a one-line error now, not in a worker after the grid."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        base = load(args.scenario, args.overrides)
    for w in caught:
        print(f"smdob: warning: {w.message}", file=sys.stderr)
    grid = parse_grid(args, base.protocol.protocol)
    if args.transport == "zenoh":
        parse_points(args.zenoh_points, grid)
    for d in (grid["delays"][0], grid["delays"][-1]):
        extreme = Point(grid["protocols"][0], d, grid["drops"][-1], grid["jitters"][-1], grid["seeds"][0])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            load(args.scenario, [*args.overrides, *point_overrides(extreme, channel_prefixes(grid["channels"]))])
    out = pathlib.Path(args.out or f"runs/sweep-{base.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScenarioError(f"--out {out}: cannot create the output folder ({exc.strerror})") from None
    return base, grid, out


def _write(args: SweepOptions, out: pathlib.Path, grid: dict, rows, all_rows, result: dict) -> list[pathlib.Path]:
    """results.csv, results.json, the figures, and the headline table on stdout; the files written."""
    jitter0 = grid["jitters"][0]
    write_csv(all_rows, out / "results.csv")
    (out / "results.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    written = [out / "results.csv", out / "results.json"]
    if not args.no_figures:
        written += write_figures(rows, grid["protocols"], grid["delays"], grid["drops"], jitter0, out)
    print(headline(rows, grid["protocols"], grid["delays"], grid["drops"], jitter0, result["thresholds"]))
    return written
