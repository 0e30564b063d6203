"""Running sweep points: one run of the virtual network per point, on a pool of spawned
worker processes (or in this process), with a progress line."""

from __future__ import annotations

import multiprocessing
import pathlib
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict

import numpy as np

from ..nodes import bytecode
from ..results.metrics import summarize
from ..scenario import load_text
from ..sim.network import report, simulate_network
from .grid import SUMMARY_KEYS, Point, channel_prefixes, point_overrides

_WORKER: dict = {}


def _init_worker(path: str, overrides: list[str]) -> None:
    warnings.simplefilter("ignore")  # the parent already showed the scenario's warnings
    _WORKER["text"], _WORKER["suffix"] = pathlib.Path(path).read_text(encoding="utf-8"), pathlib.Path(path).suffix
    _WORKER["overrides"] = overrides


def run_point(p: Point, channels: tuple[str, ...]) -> dict:
    """One grid point in a pool worker: the row of results.csv."""
    return run_text_point(_WORKER["text"], _WORKER["suffix"], _WORKER["overrides"], p, channels)


def run_text_point(text: str, suffix: str, overrides: list[str], p: Point, channels: tuple[str, ...]) -> dict:
    """One grid point of the scenario whose file's text is ``text``: the row of results.csv
    (what a pool worker and a dask worker, which need not have the file, both run)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the parent already showed the scenario's warnings
        sc = load_text(text, suffix, [*overrides, *point_overrides(p, channel_prefixes(channels))])
    return point_row(sc, p)


def point_row(sc, p: Point) -> dict:
    """The row of results.csv of grid point p, whose scenario is ``sc``."""
    tr, record = simulate_network(sc)
    s = summarize(sc, tr)
    net = report(sc, record, age_quantiles=False)  # the row uses only the stale fractions
    links = net["links"].values()
    sent = sum(e["sent"] for e in links)
    lost = sum(e["lost"] for e in links)
    p50 = [e["delay_p50_s"] for e in links if e["delay_p50_s"] is not None]
    p99 = [e["delay_p99_s"] for e in links if e["delay_p99_s"] is not None]
    stale = [e["stale_fraction"] for e in links if e.get("stale_fraction") is not None]
    k = max(1, record["ticks_run"])
    return {
        **asdict(p),
        **{key: s[key] for key in SUMMARY_KEYS},
        "realised_loss": lost / sent if sent else None,
        "realised_delay_p50_ms": 1e3 * float(np.median(p50)) if p50 else None,
        "realised_delay_p99_ms": 1e3 * float(np.max(p99)) if p99 else None,
        "stale_fraction": float(np.mean(stale)) if stale else None,
        "idle_fraction": float(record["idle"][:k].mean()),
        "plant_fallback_fraction": float(record["fallback"][:k].mean()),
        "wall_s": tr.wall_s,
    }


class Progress:
    """The sweep's progress: rich's bar on a terminal (runs done, elapsed, time left, the last
    run's label); elsewhere, for logs, a plain line at every tenth."""

    def __init__(self, total: int, stream=None):
        self.total, self.done = total, 0
        self.stream = stream if stream is not None else sys.stderr  # now, not at import time
        self.t0 = time.perf_counter()
        self.tty = self.stream.isatty()
        self._last_tenth = -1
        self._bar = None
        if self.tty:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn
            from rich.progress import Progress as Bar

            self._bar = Bar(
                TextColumn("sweep"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn(),
                TextColumn("{task.description}"), console=Console(file=self.stream),
            )  # fmt: skip
            self._task = self._bar.add_task("", total=total)
            self._bar.start()

    def step(self, label: str = "") -> None:
        self.done += 1
        if self._bar is not None:
            self._bar.update(self._task, advance=1, description=label)
            if self.done == self.total:
                self._bar.stop()
            return
        if self.done * 10 // self.total != self._last_tenth or self.done == self.total:
            self._last_tenth = self.done * 10 // self.total
            el = time.perf_counter() - self.t0
            eta = el / self.done * (self.total - self.done)
            self.stream.write(f"{self.done}/{self.total} runs  {el:5.1f} s  eta {eta:5.1f} s  {label}\n")
            self.stream.flush()


class Runner:
    """Runs points on a pool of ``jobs`` processes (in this process when ``jobs`` is 1)."""

    def __init__(self, path: str, overrides: list[str], jobs: int, channels: tuple[str, ...]):
        self.channels, self.jobs = channels, jobs
        if jobs > 1:
            ctx = multiprocessing.get_context("spawn")  # no zenoh or numba state crosses a fork
            bytecode.refresh()  # the spawned workers then read the project's modules compiled
            self.pool = ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init_worker, initargs=(path, overrides))
        else:
            self.pool = None
            _init_worker(path, overrides)

    def run(self, points: list[Point], progress: Progress | None = None) -> list[dict]:
        rows = []
        if self.pool is None:
            for p in points:
                rows.append(run_point(p, self.channels))
                if progress:
                    progress.step(label(p))
            return rows
        futures = {self.pool.submit(run_point, p, self.channels): p for p in points}
        for fut in as_completed(futures):
            rows.append(fut.result())
            if progress:
                progress.step(label(futures[fut]))
        order = {p: i for i, p in enumerate(points)}
        return sorted(rows, key=lambda r: order[_point_of(r)])

    def close(self):
        if self.pool is not None:
            self.pool.shutdown()


def label(p: Point) -> str:
    return f"{p.protocol} delay {p.delay_ms:g} ms drop {p.drop:g} seed {p.seed}"


def _point_of(row: dict) -> Point:
    return Point(row["protocol"], row["delay_ms"], row["drop"], row["jitter_ms"], row["seed"], row["kind"])
