"""Summary figures of a run: tracking, estimation, saturation, over the tail of the run."""

from __future__ import annotations

import numpy as np

from ..scenario import Scenario
from .trajectories import Trajectories


def _rms(a: np.ndarray) -> float:
    """RMS over the finite entries (a networked run leaves NaN where no telemetry came)."""
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(np.square(a)))) if a.size else float("nan")


def _finite_or_none(x: float):
    return x if np.isfinite(x) else None


def summarize(sc: Scenario, tr: Trajectories) -> dict:
    """The numbers of ``summary.json``.

    ``stable``: the run finished with every state finite and within
    ``metrics.divergence_bound``.  Tail metrics cover the last ``metrics.tail_s``
    seconds, over all followers and components.
    """
    ticks = sc.ticks
    tail0 = max(0, ticks - int(round(sc.tail_s * sc.rate_hz)))
    finished = tr.ticks_run == ticks
    xs = tr.x[: tr.ticks_run + 1] if finished else tr.x[: tr.ticks_run]
    vs = tr.v[: len(xs)]
    if tr.stats is not None:  # recorded at a stride: every tick's state, from the running peak
        xs = vs = np.array([tr.stats.peak if finished else np.nan])
    stable = bool(
        finished
        and np.all(np.isfinite(xs))
        and np.all(np.isfinite(vs))
        and np.abs(xs).max() <= sc.divergence_bound
        and np.abs(vs).max() <= sc.divergence_bound
    )
    out = {
        "scenario": sc.name,
        "protocol": sc.protocol.protocol,
        "leader_velocity": sc.leader_velocity.mode,
        "init": sc.protocol.init,
        "saturation": sc.plant.saturation.describe(),
        **{  # the hardware model (docs/paper.md section 8), when the run has one
            name: getattr(sc.plant, name).describe()
            for name in ("sensors", "actuators")
            if getattr(sc.plant, name) is not None
        },
        **({"clocks": tr.clocks} if tr.clocks is not None else {}),
        "stable": stable,
        "tracking_rms_tail": None,
        "tracking_max_tail": None,
        "velocity_rms_tail": None,
        "unmatched_estimation_rms_tail": None,
        "saturation_fraction": None,
        "rate_hz": sc.rate_hz,
        "duration_s": sc.duration_s,
        "ticks": ticks,
        "ticks_run": tr.ticks_run,
        "diverged_at_s": None if finished else tr.ticks_run / sc.rate_hz,
        "tail_s": sc.tail_s,
        "wall_s": tr.wall_s,
    }
    stats = tr.stats
    if stats is not None:  # recorded at a stride: the full-rate running sums
        out["saturation_fraction"] = stats.saturation_fraction()
        if finished:
            tail, rows = stats.tail(sc.m, tr.dh_hat is not None)
            out.update((k, None if v is None else _finite_or_none(v)) for k, v in tail.items())
            out["followers"] = [
                {k: _finite_or_none(v) if isinstance(v, float) else v for k, v in r.items()} for r in rows
            ]
        return out
    k_run = tr.ticks_run
    if k_run > 0:
        known = np.isfinite(tr.vr[:k_run])
        if known.any():
            out["saturation_fraction"] = float(np.mean(tr.clipped[:k_run][known]))
    if not finished:
        return out
    sl = slice(tail0, ticks + 1)
    ex = tr.x[sl] - tr.x0[sl][:, None, :]
    ev = tr.v[sl] - tr.v0[sl][:, None, :]
    out["tracking_rms_tail"] = _finite_or_none(_rms(ex))
    out["tracking_max_tail"] = _finite_or_none(float(np.abs(ex).max()))
    out["velocity_rms_tail"] = _finite_or_none(_rms(ev))
    est = tr.dh_hat[tail0:ticks] - tr.dh[tail0:ticks] if tr.dh_hat is not None else None
    if est is not None:
        out["unmatched_estimation_rms_tail"] = _finite_or_none(_rms(est))
    out["followers"] = followers(ex, est, tr.clipped[tail0:ticks], np.isfinite(tr.vr[tail0:ticks]))
    return out


def per_agent_rms(a: np.ndarray) -> np.ndarray:
    """RMS over time and components per follower (axis 1), over the finite entries."""
    ok = np.isfinite(a)
    count = ok.sum(axis=(0, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(np.square(np.where(ok, a, 0.0)).sum(axis=(0, 2)) / count)


def followers(ex: np.ndarray, est: np.ndarray | None, clipped: np.ndarray, known: np.ndarray) -> list[dict]:
    """``summary.json``'s table: one row per follower over the tail (``agent`` from 1)."""
    rms, peak = per_agent_rms(ex), np.nanmax(np.abs(ex), axis=(0, 2))
    dh = per_agent_rms(est) if est is not None else None
    with np.errstate(invalid="ignore", divide="ignore"):
        sat = (clipped & known).sum(axis=(0, 2)) / known.sum(axis=(0, 2))
    return [
        {
            "agent": i + 1,
            "tracking_rms_tail": _finite_or_none(float(rms[i])),
            "tracking_max_tail": _finite_or_none(float(peak[i])),
            "unmatched_estimation_rms_tail": None if dh is None else _finite_or_none(float(dh[i])),
            "saturation_fraction_tail": _finite_or_none(float(sat[i])),
        }
        for i in range(ex.shape[1])
    ]
