"""A controller restart in virtual time: follower ``agent``'s controller dies at ``kill_s``
and is back at ``back_s``, resumed from its last snapshot (its gap caught up, or anchored)
or from scratch.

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
- ``restart_from="snapshot"`` restores it and crosses the gap as ``bridge`` (default the
  scenario's ``controller.bridge``) says: ``"catch_up"`` steps the periods since the
  snapshot on samples interpolated between the snapshot's and the first new ones (the
  follower's own leader-velocity estimate the one it steps), in the controller process's
  strides (for a gap up to its 1 s cap; a longer one is anchored); ``"anchor"`` re-anchors
  the auxiliary states on the new measurement (:meth:`controller.Protocol.bridge`) and
  steps one period; ``"scratch"`` starts new step objects with the ``measured``
  initialisation, as at t = 0; ``"none"`` injects no fault (the reference);
  ``"outage"`` keeps the controller running while only its commands are lost (its step
  objects on the true samples, its estimates reaching its neighbours, the plant's watchdog
  as above): no restart, what a bridge across the gap aims at;
- ``displace`` moves the follower by that much along every axis at the restart, an error
  it would have drifted into while down: the saturated basin's abscissa.

The loop is the straightforward per-tick one of :mod:`smdob.sim.runner`, with the
follower's own ``(1, m)`` step objects beside a batch for the others.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from controller import crossed, make_protocol

from ..scenario import BRIDGE_STEPS, BRIDGES, CATCH_UP_S, Scenario, build_plant

RESTART_FROM = ("snapshot", "scratch", "none", "outage")


class _Row:
    """One follower's step objects (its own, restartable) or a batch's."""

    def __init__(self, sc: Scenario, rows: list[int], plant, pinned, v_own, leader_v):
        m = sc.m
        self.rows = rows
        drift = plant.dynamics.subset(rows).drift((len(rows), m), sc.protocol.precision)
        self.proto = make_protocol(sc.protocol, drift, (len(rows), m))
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
    bridge: str | None = None,
) -> dict:
    """Follower ``agent`` (numbered from 1) restarted; returns ``t``, its tracking error
    ``error`` (the largest over its axes, per tick), the commands it got and the plant's
    state at the end (see the module doc)."""
    if restart_from not in RESTART_FROM:
        raise ValueError(f"restart_from {restart_from!r}: expected one of {', '.join(RESTART_FROM)}")
    n, rate, ticks = sc.n, sc.rate_hz, sc.ticks
    i = agent - 1
    bridge = bridge or sc.stale.bridge
    if bridge not in BRIDGES:
        raise ValueError(f"bridge {bridge!r}: expected one of {', '.join(BRIDGES)}")
    if restart_from == "outage" and displace:
        raise ValueError("displace: a restart's, and an outage has none")
    if not 0 <= i < n or not 0 <= kill_s <= back_s:
        raise ValueError(f"agent {agent}, kill {kill_s} s, back {back_s} s: no such restart")
    graph, plant, prec = sc.graph, build_plant(sc), sc.protocol.precision  # prec: the core's build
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
        catch_up = False
        if k == back_k and restart_from != "outage":  # (a kill before the first snapshot restarts from scratch)
            resume = restart_from == "snapshot" and snap is not None
            catch_up = resume and bridge == "catch_up" and k - snap.k <= CATCH_UP_S * rate
            own = _restarted(sc, own, snap if resume else None, plant, pinned, displace, catch_up)
            x = plant.x
        error[k] = np.abs(x[i] - x0).max()
        down = kill_k <= k < back_k
        for row in (own, rest):
            if row.lve is not None:
                w[row.rows] = row.lve.w
        if catch_up:
            _catch_up(sc, own, snap, k, (x, v, x0, v0, w))
            if own.lve is not None:
                w[own.rows] = own.lve.w
        v_ff = w.copy() if sc.estimated else np.broadcast_to(v0, (n, sc.m))
        ex, evc = graph.disagreement(x, x0, prec), graph.disagreement(v, v0, prec)  # brackets of (7)/(29), (9)/(31)
        ew = graph.disagreement(v_ff, v0, prec) if sc.estimated else None  # Cao-Ren's
        for row in (own, rest) if not down or restart_from == "outage" else (rest,):
            r = row.rows
            if row.lve is not None:
                row.lve.step(ew[r])
            command_r = row.proto.step(x[r], v[r], ex[r], evc[r], v_ff[r])
            if not down or row is rest:  # an outage's commands are lost
                vr[r] = command_r
        if down and k - kill_k + 1 > hold:  # the last command, of tick kill_k - 1, too old
            vr[i] = safe  # (until then vr[i] holds it: its row's commands are not applied)
        elif k < kill_k and k % every == 0:  # the controller's snapshot after this step
            samples = tuple(np.array(a, dtype=float) for a in (x, v, x0, v0, w))
            snap = _Snapshot(own.proto.snapshot(), own.lve.snapshot() if own.lve else None, x[[i]].copy(),
                             own.proto.sliding.copy(), k, samples)  # fmt: skip
        command[k] = vr[i]
        plant.step(vr)
    if restart_from == "none":
        kill_k = back_k = int(round(kill_s * rate))
    return {"t": np.arange(ticks) / rate, "error": error, "command": command, "kill_s": kill_k / rate,
            "back_s": back_k / rate, "restart_from": restart_from}  # fmt: skip


class _Snapshot(NamedTuple):
    """What the controller process's snapshot holds (``Pack.state``), of tick ``k``."""

    proto: dict
    lve: dict | None
    x: np.ndarray  # the follower's measurement, and its sliding variable (the anchor's)
    sliding: np.ndarray
    k: int
    samples: tuple  # x, v, x0, v0, w of every follower: the catch-up's start


def _restarted(sc: Scenario, own: _Row, snap: _Snapshot | None, plant, pinned, displace: float, catch_up: bool):
    """The follower's step objects as the restarted controller has them (and the drift):
    restored from ``snap`` and re-anchored unless they are to ``catch_up``; from scratch
    when there is no ``snap``."""
    i = own.rows[0]
    if displace:
        plant.y[0, i] += displace  # the error it drifted into while down
    x0, v0 = plant.leader_state()
    if snap is None:
        return _Row(sc, [i], plant, pinned, plant.v, v0)
    own.proto.restore(snap.proto)
    if own.lve is not None:
        own.lve.restore(snap.lve)
    if not catch_up:
        own.proto.bridge(snap.x, snap.sliding)
    return own


def _catch_up(sc: Scenario, own: _Row, snap: _Snapshot, k: int, now) -> None:
    """The periods between the snapshot's tick and ``k``, stepped for the restarted row on
    samples interpolated between the snapshot's and ``now`` (``x, v, x0, v0, w``), in
    the strides the controller process takes (``controller.bridge = "catch_up"``,
    ``Pack._resume``)."""
    graph, r, steps, prec = sc.graph, own.rows, k - snap.k, sc.protocol.precision
    for j in crossed(steps - 1, BRIDGE_STEPS, own.proto, *([own.lve] if own.lve is not None else [])):
        f = j / steps
        x, v, x0, v0, w = (a + f * (b - a) for a, b in zip(snap.samples, now))
        if own.lve is not None:  # its own estimate is the one it steps, not interpolated
            w[r] = own.lve.w
        ex, evc = graph.disagreement(x, x0, prec), graph.disagreement(v, v0, prec)
        v_ff = w.copy() if sc.estimated else np.broadcast_to(v0, x.shape)
        if own.lve is not None:
            own.lve.step(graph.disagreement(v_ff, v0, prec)[r])
        own.proto.step(x[r], v[r], ex[r], evc[r], v_ff[r])


def recovery(result: dict, band_window_s: float = 1.0, within_s: float = 3.0) -> dict:
    """Figures of one restart (a :func:`simulate_restart` result): :func:`recovery_of` its
    follower's error."""
    return recovery_of(result["t"], result["error"], result["kill_s"], result["back_s"], band_window_s, within_s)


def recovery_of(t, e, kill: float, back: float, band_window_s: float = 1.0, within_s: float = 3.0) -> dict:
    """Figures of a follower's error ``e`` at times ``t``, killed at ``kill`` and back at
    ``back`` (seconds): ``pre_max`` (the largest error before the kill), ``band`` (the
    largest in the ``band_window_s`` before it), ``peak`` (the largest after it),
    ``back_in_band_s`` (from the restart until the error stays within the band to the end;
    None if it does not), ``recovered`` (back within ``within_s``) and ``first_back_s``:
    from the restart until the error is first within the band after its largest value in
    the ``within_s`` from the restart (the restart's own bump; 0 if that stayed within the
    band, None if it never comes back or the window has no finite error).  A run back from
    its bump that leaves the band again later, in a saturated turn, has it shorter than
    ``back_in_band_s``; it is never longer.  A NaN error (a row nobody recorded) counts as
    within the band for both.  The virtual restart and the real processes' runs of
    ``smdob bench --restart`` are measured alike."""
    band = float(np.nanmax(e[(t >= kill - band_window_s) & (t < kill)]))
    peak = float(np.nanmax(e[t >= kill]))
    outside = np.flatnonzero((e > band) & (t >= back))
    if outside.size == 0:
        back_in = 0.0
    elif outside[-1] == len(t) - 1:
        back_in = None
    else:
        back_in = float(t[outside[-1] + 1] - back)
    bump = np.flatnonzero((t >= back) & (t <= back + within_s) & np.isfinite(e))
    first = None
    if bump.size:
        k = int(bump[np.argmax(e[bump])])
        inside = np.flatnonzero(~(e[k:] > band))  # NaN inside, as for back_in_band_s
        first = 0.0 if e[k] <= band else float(t[k + inside[0]] - back) if inside.size else None
    return {"pre_max": float(np.nanmax(e[t < kill])), "band": band, "peak": peak, "back_in_band_s": back_in,
            "recovered": back_in is not None and back_in <= within_s, "first_back_s": first}  # fmt: skip
