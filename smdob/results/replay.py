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


class _Record:
    """The arrays a replay fills, NaN where nobody reported."""

    def __init__(self, sc: Scenario, ticks: int):
        n, m = sc.n, sc.m
        self.ticks = ticks
        self.x, self.v = np.full((ticks + 1, n, m), np.nan), np.full((ticks + 1, n, m), np.nan)
        self.x0, self.v0 = np.full((ticks + 1, m), np.nan), np.full((ticks + 1, m), np.nan)
        self.vr, self.u = np.full((ticks, n, m), np.nan), np.full((ticks, n, m), np.nan)
        self.sliding = np.full((ticks, n, m), np.nan)
        self.dh_hat = np.full((ticks, n, m), np.nan) if sc.protocol.protocol == "theorem11" else None
        self.w = np.full((ticks, n, m), np.nan) if sc.leader_velocity.mode == "estimated" else None
        self.fallback = np.zeros((ticks, n), dtype=bool)

    def trajectories(self, sc: Scenario, wall_s: float, stats: dict) -> tuple[Trajectories, dict]:
        ticks = self.ticks
        t = np.arange(ticks + 1) / sc.rate_hz
        dh = sc.plant.unmatched.at_ticks(t.size, 1, sc.rate_hz, sc.plant.substeps)  # as the plant's tables
        done = np.flatnonzero(np.all(np.isfinite(self.x.reshape(ticks + 1, -1)), axis=1))
        ticks_run = int(done.max()) if done.size else 0
        clipped = sc.plant.saturation.clipped(self.vr)  # a NaN (no command that tick) is not clipped
        tr = Trajectories(
            t=t, x=self.x, v=self.v, x0=self.x0, v0=self.v0, dh=dh, vr=self.vr, u=self.u, clipped=clipped,
            sliding=self.sliding, dh_hat=self.dh_hat, w=self.w, ticks_run=ticks_run, wall_s=wall_s,
        )  # fmt: skip
        stats["fallback_ticks"] = self.fallback.sum(axis=0).tolist()
        return tr, stats


def trajectories_from_mcap(sc: Scenario, path, ticks: int, wall_s: float = float("nan")) -> tuple[Trajectories, dict]:
    """The same from a ``recording.mcap`` (:mod:`smdob.results.mcap_io`): one message a tick a key."""
    from .mcap_io import read_mcap  # the mcap reader only for a replay of one

    rec, stats = _Record(sc, ticks), {"frames": 0, "rejected": 0}
    n = sc.n
    for _topic, kind, agent, f in read_mcap(path):
        stats["frames"] += 1
        tk, i = f.get("tick"), agent - 1
        if not isinstance(tk, int) or not (0 <= tk <= ticks) or (kind not in ("leader", "plant") and not 0 <= i < n):
            stats["rejected"] += 1
            continue
        if kind == "state":
            rec.x[tk, i], rec.v[tk, i] = f["x"], f["v"]
        elif kind == "leader":
            rec.x0[tk], rec.v0[tk] = f["x0"], f["v0"]
        elif tk == ticks:
            continue  # the last state has no command
        elif kind == "plant":
            rec.u[tk], rec.fallback[tk] = f["u"], f["fallback"]
        elif kind == "cmd":
            rec.vr[tk, i] = f["vr"]
        elif kind == "telemetry":
            rec.sliding[tk, i] = f["sliding"]
            if rec.dh_hat is not None and "dh_hat" in f:
                rec.dh_hat[tk, i] = f["dh_hat"]
        elif kind == "leader_estimate" and rec.w is not None:
            rec.w[tk, i] = f["w"]
    return rec.trajectories(sc, wall_s, stats)


def trajectories_from_recording(
    sc: Scenario, path, ticks: int, wall_s: float = float("nan"), run: str | None = None, keep: list | None = None
) -> tuple[Trajectories, dict]:
    """``run``: keep only frames of this run id (a recording of another run is ignored);
    ``keep``: a list that receives every valid ``(key, message)`` in order (for the MCAP)."""
    n, m = sc.n, sc.m
    rec, stats = _Record(sc, ticks), {"frames": 0, "rejected": 0}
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
        if keep is not None and kind in ("plant", "telemetry"):
            keep.append((key, msg))
        i, a = agent - 1, msg.arrays
        if kind == "plant":
            for row, tk in enumerate(a["ticks"].astype(int)):
                if 0 <= tk <= ticks:
                    rec.x[tk], rec.v[tk], rec.x0[tk], rec.v0[tk] = a["x"][row], a["v"][row], a["x0"][row], a["v0"][row]
                if 0 <= tk < ticks:
                    rec.u[tk] = a["u"][row]
                    rec.fallback[tk] = a["fallback"][row] > 0
        elif kind == "telemetry" and 0 <= i < n:
            for row, tk in enumerate(a["ticks"].astype(int)):
                if 0 <= tk < ticks:
                    rec.vr[tk, i] = a["vr"][row]
                    rec.sliding[tk, i] = a["sliding"][row]
                    if rec.dh_hat is not None and "dh_hat" in a:
                        rec.dh_hat[tk, i] = a["dh_hat"][row]
                    if rec.w is not None and "w" in a:
                        rec.w[tk, i] = a["w"][row]
    return rec.trajectories(sc, wall_s, stats)
