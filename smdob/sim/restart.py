"""A controller restart in virtual time: follower ``agent``'s controller dies at ``kill_s``
and is back at ``back_s``, resumed from its last snapshot (bridged) or from scratch.

It is the real-process fault (``smdob run --fault kill:controller-I@T --fault
restart:...``) without the processes, so that restart policies and the saturated basin can
be measured, seeded and repeatable, apart from how long a process takes to start:

- while it is down the plant's watchdog holds the follower's last command for
  ``plant.command_timeout_s`` (its age measured from the tick it was computed on, as the
  plant process measures it from the command's arrival) and applies the safe command
  (``plant.safe_command``) after that; its step objects do not move, and its neighbours keep
  its last leader-velocity
  estimate (the stale policy ``hold``; the real run's ``drop`` removes it after
  ``controller.stale_timeout_s``);
- snapshots are taken every ``snapshot_every_s`` of run, as the controller process saves
  them; the restart uses the last one before the kill;
- ``restart_from="snapshot"`` restores it and bridges it to the new measurement
  (:meth:`controller.Protocol.bridge`); ``"scratch"`` starts new step objects with the
  ``measured`` initialisation, as at t = 0; ``"none"`` injects no fault (the reference);
- ``displace`` moves the follower by that much along every axis at the restart, an error
  it would have drifted into while down: the saturated basin's abscissa.

The loop is the straightforward per-tick one of :mod:`smdob.sim.runner`, with the
follower's own ``(1, m)`` step objects beside a batch for the others.
"""

from __future__ import annotations

import numpy as np

from controller import make_protocol

from ..scenario import Scenario, build_plant

RESTART_FROM = ("snapshot", "scratch", "none")


class _Row:
    """One follower's step objects (its own, restartable) or a batch's."""

    def __init__(self, sc: Scenario, rows: list[int], plant, pinned, v_own, leader_v):
        m = sc.m
        self.rows = rows
        self.proto = make_protocol(sc.protocol, plant.dynamics.subset(rows).drift((len(rows), m)), (len(rows), m))
        self.lve = sc.leader_velocity_estimator(rows) if sc.estimated else None
        if self.lve is not None:  # the measured start: v0 when pinned, else the own velocity
            self.lve.start(np.where(pinned[rows, None], leader_v, v_own[rows]))


def simulate_restart(
    sc: Scenario,
    agent: int,
    kill_s: float,
    back_s: float,
    restart_from: str = "snapshot",
    snapshot_every_s: float = 0.1,
    displace: float = 0.0,
) -> dict:
    """Follower ``agent`` (numbered from 1) restarted; returns ``t``, its tracking error
    ``error`` (the largest over its axes, per tick), the commands it got and the plant's
    state at the end (see the module doc)."""
    if restart_from not in RESTART_FROM:
        raise ValueError(f"restart_from {restart_from!r}: expected one of {', '.join(RESTART_FROM)}")
    n, rate, ticks = sc.n, sc.rate_hz, sc.ticks
    i = agent - 1
    if not 0 <= i < n or not 0 <= kill_s <= back_s:
        raise ValueError(f"agent {agent}, kill {kill_s} s, back {back_s} s: no such restart")
    graph, plant = sc.graph, build_plant(sc)
    pinned = graph.pinning > 0
    x0, v0 = plant.leader_state()
    others = [j for j in range(n) if j != i]
    own, rest = _Row(sc, [i], plant, pinned, plant.v, v0), _Row(sc, others, plant, pinned, plant.v, v0)
    kill_k, back_k = int(round(kill_s * rate)), int(round(back_s * rate))
    if restart_from == "none":  # no fault: recovery() reads the windows of a fault at kill_s
        kill_k, back_k = ticks + 1, ticks + 1
    every = max(1, int(round(snapshot_every_s * rate)))
    snap = None
    error = np.full(ticks, np.nan)
    command = np.full((ticks, sc.m), np.nan)
    safe = np.full(sc.m, sc.guard.safe_command)
    hold = sc.guard.command_timeout_s * rate  # the watchdog's hold, in periods
    w = np.zeros((n, sc.m))
    vr = np.zeros((n, sc.m))
    for k in range(ticks):
        x, v = plant.x, plant.v
        x0, v0 = plant.leader_state()
        if k == back_k:
            own = _restarted(sc, own, snap, restart_from, plant, pinned, displace)
            x = plant.x
        error[k] = np.abs(x[i] - x0).max()
        down = kill_k <= k < back_k
        for row in (own, rest):
            if row.lve is not None:
                w[row.rows] = row.lve.w
        v_ff = w.copy() if sc.estimated else np.broadcast_to(v0, (n, sc.m))
        ex, evc = graph.disagreement(x, x0), graph.disagreement(v, v0)  # brackets of (7)/(29), (9)/(31)
        ew = graph.disagreement(v_ff, v0) if sc.estimated else None  # Cao-Ren's
        for row in (own, rest) if not down else (rest,):
            r = row.rows
            if row.lve is not None:
                row.lve.step(ew[r])
            vr[r] = row.proto.step(x[r], v[r], ex[r], evc[r], v_ff[r])
        if down and k - kill_k + 1 > hold:  # the last command, of tick kill_k - 1, too old
            vr[i] = safe  # (until then vr[i] holds it: its row is not stepped)
        elif k < kill_k and k % every == 0:  # the controller's snapshot after this step
            snap = (own.proto.snapshot(), own.lve.snapshot() if own.lve else None, x[[i]].copy(),
                    own.proto.sliding.copy())  # fmt: skip
        command[k] = vr[i]
        plant.step(vr)
    if restart_from == "none":
        kill_k = back_k = int(round(kill_s * rate))
    return {"t": np.arange(ticks) / rate, "error": error, "command": command, "kill_s": kill_k / rate,
            "back_s": back_k / rate, "restart_from": restart_from}  # fmt: skip


def _restarted(sc: Scenario, own: _Row, snap, restart_from: str, plant, pinned, displace: float) -> _Row:
    """The follower's step objects as the restarted controller has them (and the drift)."""
    i = own.rows[0]
    if displace:
        plant.y[0, i] += displace  # the error it drifted into while down
    x0, v0 = plant.leader_state()
    if restart_from == "scratch" or snap is None:  # (no snapshot yet: a kill before the first)
        return _Row(sc, [i], plant, pinned, plant.v, v0)
    proto, lve, x_last, sliding = snap
    own.proto.restore(proto)
    if own.lve is not None:
        own.lve.restore(lve)
    own.proto.bridge(x_last, sliding)
    return own


def recovery(result: dict, band_window_s: float = 1.0, within_s: float = 3.0) -> dict:
    """Figures of one restart (a :func:`simulate_restart` result): :func:`recovery_of` its
    follower's error."""
    return recovery_of(result["t"], result["error"], result["kill_s"], result["back_s"], band_window_s, within_s)


def recovery_of(t, e, kill: float, back: float, band_window_s: float = 1.0, within_s: float = 3.0) -> dict:
    """Figures of a follower's error ``e`` at times ``t``, killed at ``kill`` and back at
    ``back`` (seconds): ``pre_max`` (the largest error before the kill), ``band`` (the
    largest in the ``band_window_s`` before it), ``peak`` (the largest after it),
    ``back_in_band_s`` (from the restart until the error stays within the band to the end;
    None if it does not) and ``recovered`` (back within ``within_s``).  The virtual restart
    and the real processes' runs of ``smdob bench --restart`` are measured alike."""
    band = float(np.nanmax(e[(t >= kill - band_window_s) & (t < kill)]))
    peak = float(np.nanmax(e[t >= kill]))
    outside = np.flatnonzero((e > band) & (t >= back))
    if outside.size == 0:
        back_in = 0.0
    elif outside[-1] == len(t) - 1:
        back_in = None
    else:
        back_in = float(t[outside[-1] + 1] - back)
    return {"pre_max": float(np.nanmax(e[t < kill])), "band": band, "peak": peak, "back_in_band_s": back_in,
            "recovered": back_in is not None and back_in <= within_s}  # fmt: skip
