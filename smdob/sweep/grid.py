"""The grid of ``smdob sweep``: its options, its points, and the scenario overrides of a point."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..scenario import CHANNELS, ScenarioError

PROTOCOLS = ("theorem11", "theorem7", "none")
# what a results row takes from a run's summary.json, in the row's order
SUMMARY_KEYS = ("stable", "tracking_rms_tail", "tracking_max_tail", "unmatched_estimation_rms_tail", "diverged_at_s")


@dataclass(frozen=True)
class SweepOptions:
    """What ``smdob sweep`` is asked to do; the command line's defaults are these."""

    scenario: str
    delay_ms: str = "0,5,10,20,50"  # comma-separated, as on the command line
    drop: str = "0,0.1,0.2,0.4"
    jitter_ms: str = "0"
    seeds: int = 3
    seed0: int = 0
    protocols: str | None = None  # default: the scenario's
    channels: str | None = None  # default: all four
    jobs: int | None = None  # default: one per core
    threshold: float | None = None
    threshold_factor: float = 2.0
    bisect_steps: int = 6
    no_thresholds: bool = False
    transport: str = "virtual"  # or zenoh: --zenoh-points over real processes too
    zenoh_points: str = ""
    overrides: tuple[str, ...] = ()
    out: str | None = None
    no_figures: bool = False
    rates: str | None = None  # with schemes: the accuracy-against-rate experiment (sweep/rates.py)
    schemes: str | None = None
    executor: str = "local"  # or dask: the points on a dask.distributed cluster (sweep/cluster.py)
    scheduler: str | None = None  # with dask: a running scheduler's address; none: a LocalCluster here
    axis: tuple[str, ...] = ()  # KEY=V1,V2,...: the grid of any scenario keys instead (sweep/axes.py)
    against: str | None = None  # with axis, KEY=VALUE: each point's errors over those at VALUE of that axis


@dataclass(frozen=True)
class Point:
    protocol: str
    delay_ms: float
    drop: float
    jitter_ms: float
    seed: int
    kind: str = "grid"  # grid, bisect-delay, bisect-drop


def point_overrides(p: Point, channels: tuple[str, ...]) -> list[str]:
    over = [f"controller.protocol={p.protocol}", f"network.seed={p.seed}"]
    for ch in channels:
        over += [
            f"network.{ch}.delay_ms={p.delay_ms!r}",
            f"network.{ch}.loss={p.drop!r}",
            f"network.{ch}.jitter_ms={p.jitter_ms!r}",
        ]
    return over


def channel_prefixes(channels: tuple[str, ...]) -> tuple[str, ...]:
    return ("default",) if channels == CHANNELS else channels


def floats(name: str, text: str, lo: float, hi: float | None = None) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ScenarioError(f"{name} {text!r}: expected comma-separated numbers") from None
    bad = [v for v in vals if not math.isfinite(v) or v < lo or (hi is not None and v > hi)]
    if not vals or bad:
        rng = f"in [{lo:g}, {hi:g}]" if hi is not None else f">= {lo:g}"
        raise ScenarioError(f"{name} {text!r}: expected numbers {rng}")
    return sorted(set(vals))


def parse_grid(args: SweepOptions, protocol_default: str) -> dict:
    protocols = [p for p in (args.protocols or protocol_default).split(",") if p]
    unknown = [p for p in protocols if p not in PROTOCOLS]
    if unknown:
        raise ScenarioError(f"--protocols: unknown protocol {unknown[0]!r} (theorem11, theorem7, none)")
    channels = tuple(c for c in args.channels.split(",") if c) if args.channels else CHANNELS
    bad = [c for c in channels if c not in CHANNELS]
    if bad or not channels:
        raise ScenarioError(
            f"--channels: unknown channel {bad[0] if bad else ''!r} (sensor, neighbour, command, leader)"
        )
    if args.seeds < 1:
        raise ScenarioError("--seeds: must be >= 1")
    if args.jobs is not None and args.jobs < 1:
        raise ScenarioError("--jobs: must be >= 1")
    return {
        "protocols": protocols,
        "delays": floats("--delay-ms", args.delay_ms, 0.0),
        "drops": floats("--drop", args.drop, 0.0, 1.0),
        "jitters": floats("--jitter-ms", args.jitter_ms, 0.0),
        "seeds": list(range(args.seed0, args.seed0 + args.seeds)),
        "channels": channels,
    }
