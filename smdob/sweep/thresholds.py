"""The two thresholds per protocol, by bisection on the median over the seeds: the largest
tolerable delay and the critical drop rate, where the tail tracking RMS first exceeds the
threshold (default: a factor times the ideal network's error) or a run is not stable.
Bisection assumes the error grows with the impairment; the grid's points bracket the
search and every bisection run is kept."""

from __future__ import annotations

import math

import numpy as np

from .grid import Point
from .pool import Runner


def score(rows: list[dict]) -> float:
    """Median tail tracking RMS over seeds; inf when any seed is not stable."""
    if any(not r["stable"] or r["tracking_rms_tail"] is None for r in rows):
        return math.inf
    return float(np.median([r["tracking_rms_tail"] for r in rows]))


def bisect(
    runner: Runner,
    make_point,
    lo: float,
    hi: float,
    threshold: float,
    steps: int,
    tol: float,
    seeds: list[int],
    log: list[dict],
) -> float:
    """The boundary in ``[lo, hi]`` where the median error crosses ``threshold``: ``lo`` is
    known good, ``hi`` known bad; returns the last good value found."""
    for _ in range(steps):
        if hi - lo <= tol:
            break
        mid = 0.5 * (lo + hi)
        rows = runner.run([make_point(mid, s) for s in seeds])
        log.extend(rows)
        if score(rows) <= threshold:
            lo = mid
        else:
            hi = mid
    return lo


def thresholds(
    runner: Runner,
    grid_rows: list[dict],
    protocol: str,
    delays,
    drops,
    jitter: float,
    seeds: list[int],
    threshold: float | None,
    factor: float,
    steps: int,
    log: list[dict],
) -> dict:
    def cell(d, p):
        return [
            r
            for r in grid_rows
            if r["protocol"] == protocol and r["delay_ms"] == d and r["drop"] == p and r["jitter_ms"] == jitter
        ]

    ideal = score(cell(delays[0], drops[0])) if delays[0] == 0 and drops[0] == 0 else None
    if threshold is None:
        if ideal is None or not math.isfinite(ideal):
            return {
                "threshold": None,
                "ideal_rms": ideal,
                "max_delay_ms": None,
                "critical_drop": None,
                "note": "no finite error on an ideal network (delay 0, drop 0) to scale the threshold by",
            }
        threshold = factor * ideal
    out = {"threshold": threshold, "ideal_rms": ideal}
    if ideal is not None and ideal > threshold:
        return {
            **out,
            "max_delay_ms": None,
            "critical_drop": None,
            "note": "the error on an ideal network is already above the threshold",
        }
    # delay, at the first drop rate: the last good grid delay and the first bad one bracket it
    scores = [(d, score(cell(d, drops[0]))) for d in delays]
    out["max_delay_ms"] = boundary(
        runner,
        scores,
        threshold,
        steps,
        0.5,
        seeds,
        log,
        lambda v, s: Point(protocol, v, drops[0], jitter, s, "bisect-delay"),
        [max(delays[-1], 1.0) * 2**i for i in range(1, 6)],
    )
    scores = [(p, score(cell(delays[0], p))) for p in drops]
    out["critical_drop"] = boundary(
        runner,
        scores,
        threshold,
        steps,
        0.005,
        seeds,
        log,
        lambda v, s: Point(protocol, delays[0], v, jitter, s, "bisect-drop"),
        [0.6, 0.8, 0.9, 0.95, 0.99],
    )
    out["delay_at_drop"] = drops[0]
    out["drop_at_delay_ms"] = delays[0]
    return out


def boundary(runner, scores, threshold, steps, tol, seeds, log, make_point, beyond):
    """The last good value: the grid brackets it, or, when the whole grid is good, the
    values of ``beyond`` (tried in turn) do; ``None`` when the smallest grid value fails."""
    if scores[0][1] > threshold:
        return None
    lo = scores[0][0]
    for v, sc in scores[1:]:  # the last good value before the first bad one
        if sc > threshold:
            return {
                "value": bisect(runner, make_point, lo, v, threshold, steps, tol, seeds, log),
                "bound": "bisected",
                "first_bad": v,
            }
        lo = v
    for v in beyond:  # the whole grid is good: look past it
        if v <= lo:
            continue
        rows = runner.run([make_point(v, s) for s in seeds])
        log.extend(rows)
        if score(rows) > threshold:
            return {
                "value": bisect(runner, make_point, lo, v, threshold, steps, tol, seeds, log),
                "bound": "bisected",
                "first_bad": v,
            }
        lo = v
    return {"value": lo, "bound": "at least"}
