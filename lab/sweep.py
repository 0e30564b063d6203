"""``smdob sweep``: tracking under a grid of network impairments, in virtual time (issue 4).

Every grid point (protocol x delay x drop rate x jitter x seed) is one run of
:func:`lab.netsim.simulate_network` with ``network.default`` (or the channels given by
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

import csv
import json
import math
import multiprocessing
import os
import pathlib
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass

import numpy as np

from .scenario import ScenarioError, load

CHANNELS = ("sensor", "neighbour", "command", "leader")
COLUMNS = ("protocol", "delay_ms", "drop", "jitter_ms", "seed", "stable", "tracking_rms_tail",
           "tracking_max_tail", "unmatched_estimation_rms_tail", "diverged_at_s", "realised_loss",
           "realised_delay_p50_ms", "realised_delay_p99_ms", "stale_fraction", "idle_fraction",
           "plant_fallback_fraction", "wall_s", "kind", "twin_tracking_rms_tail", "twin_ratio")


@dataclass(frozen=True)
class Point:
    protocol: str
    delay_ms: float
    drop: float
    jitter_ms: float
    seed: int
    kind: str = "grid"            # grid, bisect-delay, bisect-drop


def point_overrides(p: Point, channels: tuple[str, ...]) -> list[str]:
    over = [f"controller.protocol={p.protocol}", f"network.seed={p.seed}"]
    for ch in channels:
        over += [f"network.{ch}.delay_ms={p.delay_ms!r}", f"network.{ch}.loss={p.drop!r}",
                 f"network.{ch}.jitter_ms={p.jitter_ms!r}"]
    return over


def channel_prefixes(channels: tuple[str, ...]) -> tuple[str, ...]:
    return ("default",) if channels == CHANNELS else channels


# -- one run (in a worker) -----------------------------------------------------------
_WORKER: dict = {}


def _init_worker(path: str, overrides: list[str]) -> None:
    import warnings

    warnings.simplefilter("ignore")             # the parent already showed the scenario's warnings
    _WORKER["path"], _WORKER["overrides"] = path, overrides


def run_point(p: Point, channels: tuple[str, ...]) -> dict:
    """One grid point: the row of results.csv."""
    import warnings

    from .metrics import summarize
    from .netsim import report, simulate_network

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = load(_WORKER["path"], [*_WORKER["overrides"], *point_overrides(p, channel_prefixes(channels))])
    tr, record = simulate_network(sc)
    s = summarize(sc, tr)
    net = report(sc, record)
    links = net["links"].values()
    sent = sum(e["sent"] for e in links)
    lost = sum(e["lost"] for e in links)
    p50 = [e["delay_p50_s"] for e in links if e["delay_p50_s"] is not None]
    p99 = [e["delay_p99_s"] for e in links if e["delay_p99_s"] is not None]
    stale = [e["stale_fraction"] for e in links if e.get("stale_fraction") is not None]
    k = max(1, record["ticks_run"])
    return {**asdict(p), "stable": s["stable"], "tracking_rms_tail": s["tracking_rms_tail"],
            "tracking_max_tail": s["tracking_max_tail"],
            "unmatched_estimation_rms_tail": s["unmatched_estimation_rms_tail"],
            "diverged_at_s": s["diverged_at_s"],
            "realised_loss": lost / sent if sent else None,
            "realised_delay_p50_ms": 1e3 * float(np.median(p50)) if p50 else None,
            "realised_delay_p99_ms": 1e3 * float(np.max(p99)) if p99 else None,
            "stale_fraction": float(np.mean(stale)) if stale else None,
            "idle_fraction": float(record["idle"][:k].mean()),
            "plant_fallback_fraction": float(record["fallback"][:k].mean()),
            "wall_s": tr.wall_s}


# -- the grid, in parallel -------------------------------------------------------------
class Progress:
    """A one-line progress bar on a terminal; elsewhere a line at every tenth."""

    def __init__(self, total: int, stream=None):
        self.total, self.done = total, 0
        self.stream = stream if stream is not None else sys.stderr    # now, not at import time
        self.t0 = time.perf_counter()
        self.tty = self.stream.isatty()
        self._last_tenth = -1

    def step(self, label: str = "") -> None:
        self.done += 1
        el = time.perf_counter() - self.t0
        eta = el / self.done * (self.total - self.done)
        bar = "#" * int(30 * self.done / self.total)
        line = f"[{bar:<30}] {self.done}/{self.total} runs  {el:5.1f} s  eta {eta:5.1f} s  {label}"
        if self.tty:
            self.stream.write("\r" + line[:120].ljust(120))
            if self.done == self.total:
                self.stream.write("\n")
        elif self.done * 10 // self.total != self._last_tenth or self.done == self.total:
            self._last_tenth = self.done * 10 // self.total
            self.stream.write(line + "\n")
        self.stream.flush()


class Runner:
    """Runs points on a pool of ``jobs`` processes (in this process when ``jobs`` is 1)."""

    def __init__(self, path: str, overrides: list[str], jobs: int, channels: tuple[str, ...]):
        self.channels, self.jobs = channels, jobs
        if jobs > 1:
            ctx = multiprocessing.get_context("spawn")   # no zenoh or numba state crosses a fork
            self.pool = ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init_worker,
                                            initargs=(path, overrides))
        else:
            self.pool = None
            _init_worker(path, overrides)

    def run(self, points: list[Point], progress: Progress | None = None) -> list[dict]:
        rows = []
        if self.pool is None:
            for p in points:
                rows.append(run_point(p, self.channels))
                if progress:
                    progress.step(_label(p))
            return rows
        futures = {self.pool.submit(run_point, p, self.channels): p for p in points}
        for fut in as_completed(futures):
            rows.append(fut.result())
            if progress:
                progress.step(_label(futures[fut]))
        order = {p: i for i, p in enumerate(points)}
        return sorted(rows, key=lambda r: order[_point_of(r)])

    def close(self):
        if self.pool is not None:
            self.pool.shutdown()


def _label(p: Point) -> str:
    return f"{p.protocol} delay {p.delay_ms:g} ms drop {p.drop:g} seed {p.seed}"


def _point_of(row: dict) -> Point:
    return Point(row["protocol"], row["delay_ms"], row["drop"], row["jitter_ms"], row["seed"], row["kind"])


def _score(rows: list[dict]) -> float:
    """Median tail tracking RMS over seeds; inf when any seed is not stable."""
    if any(not r["stable"] or r["tracking_rms_tail"] is None for r in rows):
        return math.inf
    return float(np.median([r["tracking_rms_tail"] for r in rows]))


def bisect(runner: Runner, make_point, lo: float, hi: float, threshold: float, steps: int, tol: float,
           seeds: list[int], log: list[dict]) -> float:
    """The boundary in ``[lo, hi]`` where the median error crosses ``threshold``: ``lo`` is
    known good, ``hi`` known bad; returns the last good value found."""
    for _ in range(steps):
        if hi - lo <= tol:
            break
        mid = 0.5 * (lo + hi)
        rows = runner.run([make_point(mid, s) for s in seeds])
        log.extend(rows)
        if _score(rows) <= threshold:
            lo = mid
        else:
            hi = mid
    return lo


def thresholds(runner: Runner, grid_rows: list[dict], protocol: str, delays, drops, jitter: float,
               seeds: list[int], threshold: float | None, factor: float, steps: int, log: list[dict]) -> dict:
    def cell(d, p):
        return [r for r in grid_rows if r["protocol"] == protocol and r["delay_ms"] == d and r["drop"] == p
                and r["jitter_ms"] == jitter]

    ideal = _score(cell(delays[0], drops[0])) if delays[0] == 0 and drops[0] == 0 else None
    if threshold is None:
        if ideal is None or not math.isfinite(ideal):
            return {"threshold": None, "ideal_rms": ideal, "max_delay_ms": None, "critical_drop": None,
                    "note": "no finite error on an ideal network (delay 0, drop 0) to scale the threshold by"}
        threshold = factor * ideal
    out = {"threshold": threshold, "ideal_rms": ideal}
    if ideal is not None and ideal > threshold:
        return {**out, "max_delay_ms": None, "critical_drop": None,
                "note": "the error on an ideal network is already above the threshold"}
    # delay, at the first drop rate: the last good grid delay and the first bad one bracket it
    scores = [(d, _score(cell(d, drops[0]))) for d in delays]
    out["max_delay_ms"] = _boundary(runner, scores, threshold, steps, 0.5, seeds, log,
                                    lambda v, s: Point(protocol, v, drops[0], jitter, s, "bisect-delay"),
                                    [max(delays[-1], 1.0) * 2 ** i for i in range(1, 6)])
    scores = [(p, _score(cell(delays[0], p))) for p in drops]
    out["critical_drop"] = _boundary(runner, scores, threshold, steps, 0.005, seeds, log,
                                     lambda v, s: Point(protocol, delays[0], v, jitter, s, "bisect-drop"),
                                     [0.6, 0.8, 0.9, 0.95, 0.99])
    out["delay_at_drop"] = drops[0]
    out["drop_at_delay_ms"] = delays[0]
    return out


def _boundary(runner, scores, threshold, steps, tol, seeds, log, make_point, beyond):
    """The last good value: the grid brackets it, or, when the whole grid is good, the
    values of ``beyond`` (tried in turn) do; ``None`` when the smallest grid value fails."""
    if scores[0][1] > threshold:
        return None
    lo = scores[0][0]
    for v, sc in scores[1:]:                     # the last good value before the first bad one
        if sc > threshold:
            return {"value": bisect(runner, make_point, lo, v, threshold, steps, tol, seeds, log),
                    "bound": "bisected", "first_bad": v}
        lo = v
    for v in beyond:                             # the whole grid is good: look past it
        if v <= lo:
            continue
        rows = runner.run([make_point(v, s) for s in seeds])
        log.extend(rows)
        if _score(rows) > threshold:
            return {"value": bisect(runner, make_point, lo, v, threshold, steps, tol, seeds, log),
                    "bound": "bisected", "first_bad": v}
        lo = v
    return {"value": lo, "bound": "at least"}


# -- outputs ---------------------------------------------------------------------------
def write_csv(rows: list[dict], path: pathlib.Path) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in COLUMNS})


def medians(rows, protocol, delays, drops, jitter):
    """(len(delays), len(drops)) arrays: median tail RMS over seeds (NaN if a seed is unstable), min, max."""
    med, lo, hi = (np.full((len(delays), len(drops)), np.nan) for _ in range(3))
    for a, d in enumerate(delays):
        for b, p in enumerate(drops):
            cell = [r for r in rows if r["protocol"] == protocol and r["delay_ms"] == d and r["drop"] == p
                    and r["jitter_ms"] == jitter and r["kind"] == "grid"]
            if cell and all(r["stable"] and r["tracking_rms_tail"] is not None for r in cell):
                vals = [r["tracking_rms_tail"] for r in cell]
                med[a, b], lo[a, b], hi[a, b] = np.median(vals), min(vals), max(vals)
    return med, lo, hi


def write_figures(rows, protocols, delays, drops, jitter, out: pathlib.Path) -> list[pathlib.Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for proto in protocols:
        med, _, _ = medians(rows, proto, delays, drops, jitter)
        fig, ax = plt.subplots(figsize=(6, 4.5))
        shown = np.ma.masked_invalid(med)
        im = ax.imshow(shown, origin="lower", aspect="auto", cmap="viridis",
                       norm=matplotlib.colors.LogNorm() if np.nanmin(np.where(med > 0, med, np.nan), initial=np.inf)
                       < np.inf and np.isfinite(med).sum() > 1 else None)
        ax.set_facecolor("#d62728")                  # masked (unstable) cells show red
        ax.set_xticks(range(len(drops)), [f"{p:g}" for p in drops])
        ax.set_yticks(range(len(delays)), [f"{d:g}" for d in delays])
        for a in range(len(delays)):
            for b in range(len(drops)):
                txt = "unstable" if np.isnan(med[a, b]) else f"{med[a, b]:.3g}"
                light = not np.isnan(med[a, b]) and im.norm(med[a, b]) > 0.6    # viridis is light up there
                ax.text(b, a, txt, ha="center", va="center", fontsize=8, color="black" if light else "white")
        ax.set_xlabel("drop rate (every channel)")
        ax.set_ylabel("delay [ms]")
        ax.set_title(f"{proto}: tail tracking RMS, median over seeds")
        fig.colorbar(im, ax=ax)
        fig.tight_layout()
        path = out / f"heatmap_{proto}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    for name, xs, along in (("error_vs_delay", delays, "delay"), ("error_vs_drop", drops, "drop")):
        fig, axes = plt.subplots(1, len(protocols), figsize=(5 * len(protocols), 4), squeeze=False, sharey=True)
        for ax, proto in zip(axes[0], protocols):
            med, lo, hi = medians(rows, proto, delays, drops, jitter)
            others = drops if along == "delay" else delays
            for c, other in enumerate(others):
                y, yl, yh = (a[:, c] if along == "delay" else a[c, :] for a in (med, lo, hi))
                label = f"drop {other:g}" if along == "delay" else f"delay {other:g} ms"
                line, = ax.plot(xs, y, marker="o", label=label)
                ax.fill_between(xs, yl, yh, color=line.get_color(), alpha=0.15)
            ax.set_yscale("log")
            ax.set_xlabel("delay [ms]" if along == "delay" else "drop rate")
            ax.set_title(proto)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
        axes[0][0].set_ylabel("tail tracking RMS (median, seeds' range)")
        fig.tight_layout()
        path = out / f"{name}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    return written


def headline(rows, protocols, delays, drops, jitter, limits) -> str:
    lines = []
    for proto in protocols:
        med, _, _ = medians(rows, proto, delays, drops, jitter)
        lines.append(f"{proto}: median tail tracking RMS (rows: delay ms, columns: drop rate)")
        lines.append("  delay \\ drop " + "".join(f"{p:>10g}" for p in drops))
        for a, d in enumerate(delays):
            cells = "".join(f"{'unstable':>10}" if np.isnan(v) else f"{v:>10.4g}" for v in med[a])
            lines.append(f"  {d:>12g} " + cells)
        lim = limits.get(proto, {})
        if lim.get("threshold") is None:
            lines.append(f"  thresholds: n/a ({lim.get('note', 'no threshold')})")
        else:
            lines.append(f"  threshold {lim['threshold']:.4g}: largest tolerable delay {_fmt_limit(lim['max_delay_ms'], ' ms')}"
                         f", critical drop rate {_fmt_limit(lim['critical_drop'], '')}")
    return "\n".join(lines)


def _fmt_limit(lim, unit):
    if lim is None:
        return "none (the smallest grid value already fails)"
    if lim["bound"] == "at least":
        return f">= {lim['value']:g}{unit} (nothing tried failed)"
    return f"{lim['value']:.4g}{unit}"


def _floats(name: str, text: str, lo: float, hi: float | None = None) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ScenarioError(f"{name} {text!r}: expected comma-separated numbers") from None
    bad = [v for v in vals if not math.isfinite(v) or v < lo or (hi is not None and v > hi)]
    if not vals or bad:
        rng = f"in [{lo:g}, {hi:g}]" if hi is not None else f">= {lo:g}"
        raise ScenarioError(f"{name} {text!r}: expected numbers {rng}")
    return sorted(set(vals))


def parse_grid(args, protocol_default: str) -> dict:
    protocols = [p for p in (args.protocols or protocol_default).split(",") if p]
    unknown = [p for p in protocols if p not in ("theorem11", "theorem7", "none")]
    if unknown:
        raise ScenarioError(f"--protocols: unknown protocol {unknown[0]!r} (theorem11, theorem7, none)")
    channels = tuple(c for c in args.channels.split(",") if c) if args.channels else CHANNELS
    bad = [c for c in channels if c not in CHANNELS]
    if bad or not channels:
        raise ScenarioError(f"--channels: unknown channel {bad[0] if bad else ''!r} (sensor, neighbour, command, leader)")
    if args.seeds < 1:
        raise ScenarioError("--seeds: must be >= 1")
    if args.jobs is not None and args.jobs < 1:
        raise ScenarioError("--jobs: must be >= 1")
    return {"protocols": protocols, "delays": _floats("--delay-ms", args.delay_ms, 0.0),
            "drops": _floats("--drop", args.drop, 0.0, 1.0), "jitters": _floats("--jitter-ms", args.jitter_ms, 0.0),
            "seeds": list(range(args.seed0, args.seed0 + args.seeds)), "channels": channels}


def run_sweep(args) -> int:
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        base = load(args.scenario, args.overrides)
    for w in caught:
        print(f"smdob: warning: {w.message}", file=sys.stderr)
    grid = parse_grid(args, base.protocol.protocol)
    if args.transport == "zenoh":
        from .sweep_zenoh import parse_points
        parse_points(args.zenoh_points, grid)        # a bad point is an error now, not after the grid
    # the grid's extremes must be valid scenarios: a one-line error now, not in a worker
    for d in (grid["delays"][0], grid["delays"][-1]):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            load(args.scenario, [*args.overrides, *point_overrides(
                Point(grid["protocols"][0], d, grid["drops"][-1], grid["jitters"][-1], grid["seeds"][0]),
                channel_prefixes(grid["channels"]))])
    out = pathlib.Path(args.out or f"runs/sweep-{base.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScenarioError(f"--out {out}: cannot create the output folder ({exc.strerror})") from None
    jobs = args.jobs or os.cpu_count() or 1
    points = [Point(p, d, q, j, s) for p in grid["protocols"] for j in grid["jitters"] for d in grid["delays"]
              for q in grid["drops"] for s in grid["seeds"]]
    print(f"smdob sweep: {len(points)} runs of {base.duration_s:g} s ({base.name}) on {jobs} processes",
          file=sys.stderr)
    wall0 = time.perf_counter()
    runner = Runner(str(args.scenario), list(args.overrides), jobs, grid["channels"])
    try:
        rows = runner.run(points, Progress(len(points)))
        grid_wall = time.perf_counter() - wall0
        limits, log = {}, []
        jitter0 = grid["jitters"][0]
        if not args.no_thresholds:
            for proto in grid["protocols"]:
                limits[proto] = thresholds(runner, rows, proto, grid["delays"], grid["drops"], jitter0,
                                           grid["seeds"], args.threshold, args.threshold_factor,
                                           args.bisect_steps, log)
    finally:
        runner.close()
    zenoh_rows = []
    if args.transport == "zenoh":
        from .sweep_zenoh import run_zenoh_points
        zenoh_rows = run_zenoh_points(args, base, grid, rows, out)
    all_rows = rows + log + zenoh_rows
    write_csv(all_rows, out / "results.csv")
    result = {"scenario": base.name, "duration_s": base.duration_s, "rate_hz": base.rate_hz,
              "channels": list(grid["channels"]), "grid": {k: grid[k] for k in ("protocols", "delays", "drops",
                                                                                   "jitters", "seeds")},
              "runs": len(points), "jobs": jobs, "grid_wall_s": grid_wall,
              "runs_per_s": len(points) / grid_wall if grid_wall > 0 else None,
              "thresholds": limits, "rows": all_rows}
    (out / "results.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    written = [out / "results.csv", out / "results.json"]
    if not args.no_figures:
        written += write_figures(rows, grid["protocols"], grid["delays"], grid["drops"], jitter0, out)
    print(headline(rows, grid["protocols"], grid["delays"], grid["drops"], jitter0, limits))
    print(f"{len(points)} runs in {grid_wall:.1f} s ({len(points) / grid_wall:.2f} runs/s on {jobs} processes)"
          + (f", {len(log)} bisection runs" if log else ""))
    print(f"wrote {out}/: " + ", ".join(p.name for p in written))
    return 0
