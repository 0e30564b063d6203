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

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: getattr(self, k) for k in ("t", "x", "v", "x0", "v0", "dh", "vr", "u", "clipped", "sliding")}
        for k in ("dh_hat", "w"):
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)
        return out


def with_exogenous(sc, x, v, vr, u, sliding, dh_hat, w, ticks_run: int, wall0: float) -> Trajectories:
    """A run's recorded arrays with the exogenous signals (leader, unmatched disturbance) and
    the actuator's clipping computed after the loop (a NaN command, none that tick, is not
    clipped); ``wall0`` is the run's ``time.perf_counter()`` at its start."""
    t = np.arange(sc.ticks + 1) / sc.rate_hz
    return Trajectories(
        t=t,
        x=x,
        v=v,
        x0=sc.leader.positions(t),
        v0=sc.leader.velocities(t),
        dh=sc.plant.unmatched.values(t),
        vr=vr,
        u=u,
        clipped=sc.plant.saturation.clipped(vr),
        sliding=sliding,
        dh_hat=dh_hat,
        w=w,
        ticks_run=ticks_run,
        wall_s=time.perf_counter() - wall0,
    )
