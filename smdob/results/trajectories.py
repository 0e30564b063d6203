"""What a run recorded, whichever engine ran it: in process, the virtual network, or a
recording of real processes."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np


@dataclass
class Trajectories:
    """What a run recorded.  States have ``ticks + 1`` rows, per-tick signals ``ticks``."""

    t: np.ndarray  # (T+1,)
    x: np.ndarray  # (T+1, n, m)
    v: np.ndarray
    x0: np.ndarray  # (T+1, m)
    v0: np.ndarray
    dh: np.ndarray  # (T+1, n, m) unmatched disturbance
    vr: np.ndarray  # (T, n, m) command
    u: np.ndarray  # (T, n, m) applied after saturation
    clipped: np.ndarray  # (T, n, m) bool
    sliding: np.ndarray  # (T, n, m) alpha of eq. (30) (ev without an unmatched estimate)
    dh_hat: np.ndarray | None  # (T, n, m), Theorem 11 only
    w: np.ndarray | None  # (T, n, m) leader-velocity estimates used, estimated mode only
    ticks_run: int  # < ticks when the run diverged and stopped
    wall_s: float
    record_every: int = 1  # rows are ticks 0, s, 2s, ...: states T/s + 1 rows, per-tick T/s
    stats: object | None = None  # RunningStats, full rate, when record_every > 1
    clocks: dict | None = None  # [clocks]: per follower what its clock did (plant_sim.hardware.ClockRecord)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: getattr(self, k) for k in ("t", "x", "v", "x0", "v0", "dh", "vr", "u", "clipped", "sliding")}
        for k in ("dh_hat", "w"):
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)
        out["record_every"] = np.array(self.record_every)
        return out


# Past this many samples per recorded array (n x m x rows), ``smdob sim`` records at a stride.
RECORD_BUDGET = 2_000_000


def record_stride(sc, every: int | str = "auto") -> int:
    """The recording stride in ticks: ``every`` itself (it must divide the run's ticks),
    or for ``"auto"`` the smallest divisor of the ticks that keeps each state array within
    :data:`RECORD_BUDGET` samples (1, full rate, for the paper's scenario); 1 for a
    ``[clocks]`` run, which goes message by message."""
    ticks, per_row = sc.ticks, sc.n * sc.m
    if sc.clocks is not None:  # message by message (smdob.sim.runner.simulate), every tick
        if every not in ("auto", 1):
            raise ValueError(f"--record-every {every}: a [clocks] run records every tick")
        return 1
    if every == "auto":
        for s in range(1, ticks + 1):
            if ticks % s == 0 and per_row * (ticks // s + 1) <= RECORD_BUDGET:
                return s
        return ticks
    if not isinstance(every, int) or every < 1 or ticks % every:
        raise ValueError(
            f"--record-every {every}: expected a whole number of ticks >= 1 that divides the run's {ticks}"
        )
    return every


def with_exogenous(
    sc, x, v, vr, u, sliding, dh_hat, w, ticks_run: int, wall0: float, every: int = 1, stats=None, dh=None
) -> Trajectories:
    """A run's recorded arrays with the exogenous signals (leader, unmatched disturbance) and
    the actuator's clipping computed after the loop (a NaN command, none that tick, is not
    clipped); ``wall0`` is the run's ``time.perf_counter()`` at its start; ``every`` the
    recording stride in ticks.  ``dh``: ``(array, rows)``, the unmatched disturbance the
    loop recorded in the first ``rows`` rows of ``array``, the rest computed here (at 1000
    followers computing them all cost 0.05 s of a 2 s run's 0.7)."""
    t = np.arange(0, sc.ticks + 1, every) / sc.rate_hz
    unmatched = sc.plant.unmatched
    if dh is None:
        dh = unmatched.at_ticks(t.size, every, sc.rate_hz, sc.plant.substeps)  # the plant's own values
    else:
        dh, rows = dh
        dh[rows:] = unmatched.at_ticks(t.size, every, sc.rate_hz, sc.plant.substeps, first=rows)
    return Trajectories(
        t=t,
        x=x,
        v=v,
        x0=sc.leader.positions(t),
        v0=sc.leader.velocities(t),
        dh=dh,
        vr=vr,
        u=u,
        clipped=sc.plant.saturation.clipped(vr),
        sliding=sliding,
        dh_hat=dh_hat,
        w=w,
        ticks_run=ticks_run,
        wall_s=time.perf_counter() - wall0,
        record_every=every,
        stats=stats,
    )
