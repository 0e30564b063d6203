"""A recording turned back into the trajectories of ``smdob sim``, so one summary and one
set of figures serve both.

States, the leader and the applied inputs come from the plant's telemetry, indexed by
the plant's tick; commands, sliding variables, estimates and leader-velocity
estimates from the controllers' telemetry, indexed by the tick of the state they used.
Exogenous signals (the unmatched disturbance) come from the scenario.  Ticks that
nobody reported stay NaN.
"""

from __future__ import annotations

import numpy as np

from transport import keys
from transport.messages import DecodeError, decode
from transport.recording import read_recording

from ..scenario import Scenario
from .trajectories import Trajectories


def trajectories_from_recording(
    sc: Scenario, path, ticks: int, wall_s: float = float("nan"), run: str | None = None
) -> tuple[Trajectories, dict]:
    """``run``: keep only frames of this run id (a recording of another run is ignored)."""
    n, m = sc.n, sc.m
    shape_t = (ticks + 1, n, m)
    x, v = np.full(shape_t, np.nan), np.full(shape_t, np.nan)
    x0, v0 = np.full((ticks + 1, m), np.nan), np.full((ticks + 1, m), np.nan)
    vr, u = np.full((ticks, n, m), np.nan), np.full((ticks, n, m), np.nan)
    sliding = np.full((ticks, n, m), np.nan)
    theorem11 = sc.protocol.protocol == "theorem11"
    estimated = sc.leader_velocity.mode == "estimated"
    dh_hat = np.full((ticks, n, m), np.nan) if theorem11 else None
    w = np.full((ticks, n, m), np.nan) if estimated else None
    fallback = np.zeros((ticks, n), dtype=bool)
    stats = {"frames": 0, "rejected": 0}
    prefix = keys.prefix(run) + "/" if run else ""
    rows = {
        "plant": {"x": (n, m), "v": (n, m), "x0": (m,), "v0": (m,), "u": (n, m), "fallback": (n,)},
        "telemetry": {"vr": (m,), "sliding": (m,), "dh_hat": (m,), "w": (m,)},
    }
    for key, _arrival, payload in read_recording(path):
        stats["frames"] += 1
        try:
            if not key.startswith(prefix):
                raise ValueError("another run")
            kind, agent = keys.parse(key)
            msg = decode(payload, kind=kind, agent=agent, shapes=rows.get(kind))
        except (ValueError, DecodeError):
            stats["rejected"] += 1
            continue
        i = agent - 1
        if kind == "plant":
            a = msg.arrays
            for row, tk in enumerate(a["ticks"].astype(int)):
                if 0 <= tk <= ticks:
                    x[tk], v[tk], x0[tk], v0[tk] = a["x"][row], a["v"][row], a["x0"][row], a["v0"][row]
                if 0 <= tk < ticks:
                    u[tk] = a["u"][row]
                    fallback[tk] = a["fallback"][row] > 0
        elif kind == "telemetry" and 0 <= i < n:
            for row, tk in enumerate(msg.arrays["ticks"].astype(int)):
                if 0 <= tk < ticks:
                    vr[tk, i] = msg.arrays["vr"][row]
                    sliding[tk, i] = msg.arrays["sliding"][row]
                    if dh_hat is not None and "dh_hat" in msg.arrays:
                        dh_hat[tk, i] = msg.arrays["dh_hat"][row]
                    if w is not None and "w" in msg.arrays:
                        w[tk, i] = msg.arrays["w"][row]
    t = np.arange(ticks + 1) / sc.rate_hz
    dh = sc.plant.unmatched.at_ticks(t.size, 1, sc.rate_hz, sc.plant.substeps)  # as the plant's tables
    done = np.flatnonzero(np.all(np.isfinite(x.reshape(ticks + 1, -1)), axis=1))
    ticks_run = int(done.max()) if done.size else 0
    clipped = sc.plant.saturation.clipped(vr)  # a NaN (no command that tick) is not clipped
    tr = Trajectories(
        t=t,
        x=x,
        v=v,
        x0=x0,
        v0=v0,
        dh=dh,
        vr=vr,
        u=u,
        clipped=clipped,
        sliding=sliding,
        dh_hat=dh_hat,
        w=w,
        ticks_run=ticks_run,
        wall_s=wall_s,
    )
    stats["fallback_ticks"] = fallback.sum(axis=0).tolist()
    return tr, stats
