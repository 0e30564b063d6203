"""The fast path of the virtual network: what ``smdob sim`` and ``smdob sweep`` run.

The channels' decisions do not depend on message contents, so every link is scheduled
for the whole run first (:mod:`.schedule`); the batch protocol then steps on index arrays
into the recorded history (the loop stage, here).  The semantics are those of
:mod:`smdob.sim.network` (its docstring), and a test holds this path equal, bit for bit,
to :mod:`smdob.sim.network.reference`.
"""

from __future__ import annotations

import time

import numpy as np

from controller import make_protocol

from ...results.trajectories import Trajectories, with_exogenous
from ...scenario import Scenario, ScenarioError, build_plant
from .brackets import brackets
from .schedule import Schedule, make_schedule


def _step_rows(proto, x, v, ex, evc, v_ff, first, active):
    """Step the batch protocol for the ``active`` rows only, ``first`` of them for the
    first time (the measured initialisation); the other rows keep their state."""
    if active.all() and (first.all() or not first.any()):
        proto.set_started(not first.any())
        return proto.step(x, v, ex, evc, v_ff), proto.sliding, proto.dh_hat
    before = proto.snapshot()
    out = [np.full(x.shape, np.nan) for _ in range(3)]
    for rows, started in ((first, False), (active & ~first, True)):
        if not rows.any():
            continue
        proto.restore(before)
        proto.set_started(started)
        got = (proto.step(x, v, ex, evc, v_ff), proto.sliding, proto.dh_hat)
        for o, g in zip(out, got):
            if g is not None:
                o[rows] = g[rows]
        if rows is first:
            after_first = proto.snapshot()
    if first.any() and (active & ~first).any():
        proto.restore_rows(after_first, first)
    proto.restore_rows(before, ~active)
    proto.set_started(True)
    return out[0], out[1], (out[2] if proto.dh_hat is not None else None)


def simulate_network(sc: Scenario) -> tuple[Trajectories, dict]:
    """Run ``sc`` over its ``[network]`` in virtual time.

    Returns the trajectories and the network record: per link the realised loss and
    delay next to the configured ones, the sample each receiver used at each tick
    (``used``: the sender's sequence number, which for states is the tick), its age and
    staleness, per follower its start tick, idle and watchdog ticks, and every
    channel's event log.  ``[clocks]`` is not modelled here (a tick is every controller's
    period): a ScenarioError, naming the table.
    """
    if sc.clocks is not None:
        raise ScenarioError(
            "clocks: the fast virtual network (smdob sweep's with [network]) steps every controller on the "
            "plant's ticks; a [clocks] run goes message by message (smdob sim)"
        )
    with np.errstate(over="ignore", invalid="ignore"):
        return _simulate_network(sc)


def _simulate_network(sc: Scenario):
    wall0 = time.perf_counter()
    sched = make_schedule(sc)
    loop = _Loop(sc, sched)
    k = loop.run()
    tr = with_exogenous(
        sc, loop.rec_x, loop.rec_v, loop.rec_vr, loop.rec_u, loop.rec_sliding, loop.rec_dh_hat, loop.rec_w, k, wall0
    )
    return tr, _network_record(sched, k)


def _network_record(sched: Schedule, ticks_run: int) -> dict:
    """The network record of a run that ran ``ticks_run`` ticks (see :func:`simulate_network`)."""
    ln, n = sched.links, len(sched.links.own)
    used = {lk.name: sched.state_sample[lk.name] for lk in ln.every if lk.name in sched.state_sample}
    used.update({lk.name: sched.estimate_sample[:, e] for e, lk in enumerate(ln.estimate)})
    ages = {ln.own[i].name: sched.own_age[:, i] for i in range(n)}
    ages.update({ln.leader[i].name: sched.leader_age[:, i] for i in range(n) if ln.leader[i] is not None})
    ages.update({lk.name: sched.neighbour_age[:, e] for e, lk in enumerate(ln.neighbour)})
    ages.update({lk.name: sched.estimate_age[:, e] for e, lk in enumerate(ln.estimate)})
    ticks = np.arange(sched.now.size, dtype=np.int64)
    s = sched.first_step
    return {
        "links": ln.every,
        "channels": sched.channels,
        "used": used,
        "age_s": ages,
        "timeout_s": sched.timeout,
        "start_tick": s,
        "ticks_run": ticks_run,
        "idle": sched.idle & (ticks[:, None] >= s[None, :]),
        "fallback": sched.fallback,
        "cmd_used": sched.command_sample,
        "active": sched.active,
    }


class _Loop:
    """The loop stage: the plant, the batch protocol and the estimator stepped tick by
    tick on the samples the schedule says each follower holds, and the recording."""

    def __init__(self, sc: Scenario, sched: Schedule):
        n, m, T = sc.n, sc.m, sc.ticks
        self.sched, self.ticks, self.estimated = sched, T, sc.estimated
        self.plant = build_plant(sc)
        self.proto = make_protocol(sc.protocol, sc.plant.dynamics.drift((n, m), sc.protocol.precision), (n, m))
        self.lve = sc.leader_velocity_estimator()
        law = self.proto.dtype  # the core's real (controller.precision): what the brackets compute in
        self.theorem11 = sc.protocol.protocol == "theorem11"
        self.rec_x, self.rec_v = np.full((T + 1, n, m), np.nan), np.full((T + 1, n, m), np.nan)
        self.rec_x0, self.rec_v0 = np.full((T + 1, m), np.nan), np.full((T + 1, m), np.nan)
        # the states as sent (the sensors' readings, [sensors]); the true ones without a sensor model
        self.sensed = sc.plant.sensors is not None
        self.rec_xm, self.rec_vm = self.rec_x, self.rec_v
        if self.sensed:
            self.rec_xm, self.rec_vm = np.full((T + 1, n, m), np.nan), np.full((T + 1, n, m), np.nan)
        # the samples as the law reads them: the states rounded to its real once, as they are
        # recorded (the same arrays in double)
        self.law_xm, self.law_vm, self.law_x0, self.law_v0 = self.rec_xm, self.rec_vm, self.rec_x0, self.rec_v0
        if law != self.rec_x.dtype:
            self.law_xm, self.law_vm = np.zeros((T + 1, n, m), law), np.zeros((T + 1, n, m), law)
            self.law_x0, self.law_v0 = np.zeros((T + 1, m), law), np.zeros((T + 1, m), law)
        self.estimate_by_seq = np.zeros((T + 2, n, m), law)  # estimates by sequence number
        self.rec_vr, self.rec_u, self.rec_sliding = (np.full((T, n, m), np.nan) for _ in range(3))
        self.rec_dh_hat = np.full((T, n, m), np.nan) if self.theorem11 else None
        self.rec_w = np.full((T, n, m), np.nan) if sc.estimated else None  # the estimate each step used
        self.safe = np.full((n, m), sc.guard.safe_command)
        self.own_x, self.own_v, self.lead_v, self.ex, self.evc, self.ew = (np.zeros((n, m), law) for _ in range(6))
        w = sched.weights  # the rows' gains rounded to the law's real, nominal once and stale per tick
        self.nominal = tuple(np.ascontiguousarray(a, dtype=law) for a in w.nominal)
        self.law = law
        self.cols = np.arange(n)
        self.bound = sc.divergence_bound
        self.started_lve = np.zeros(n, dtype=bool)
        r, s = sched.ready_tick, sched.first_step
        self.first_step = int(s.min())
        self.last_start = int(r[r < T].max()) if (r < T).any() else -1
        self.last_start_step = int(s[s < T].max()) if (s < T).any() else T
        self.row_stale = sched.weights.any_stale.any(axis=1)  # some row of tick k has a stale input

    def _start_estimates(self, k: int) -> None:
        """The measured start of the estimate of every follower ready at tick k."""
        sched, lve = self.sched, self.lve
        r, s, so, sl = sched.ready_tick, sched.first_step, sched.own_sample, sched.leader_sample
        for i in np.flatnonzero((r == k) & ~self.started_lve):
            lve.w[i] = self.rec_v0[sl[k, i]] if sched.pinned[i] else self.rec_vm[so[k, i], i]
            self.estimate_by_seq[: s[i] - r[i] + 1, i] = lve.w[i]  # republished until the first step
            self.started_lve[i] = True

    def _step_some(self, k: int, act: np.ndarray, v_ff: np.ndarray) -> None:
        """Step the ``act`` rows at tick k (some first, some idle or not started); NaN elsewhere."""
        vr, sliding, dh_hat = _step_rows(
            self.proto, self.own_x, self.own_v, self.ex, self.evc, v_ff, self.sched.first_step == k, act
        )
        self.rec_vr[k] = np.where(act[:, None], vr, np.nan)
        self.rec_sliding[k] = np.where(act[:, None], sliding, np.nan)
        if self.theorem11:
            self.rec_dh_hat[k] = np.where(act[:, None], dh_hat, np.nan)
        if self.estimated:
            self.rec_w[k] = np.where(act[:, None], v_ff, np.nan)

    def run(self) -> int:
        """Run every tick (stopping early when the plant diverges); the ticks run."""
        k = 0
        while k < self.ticks:
            if self.tick(k):
                return k + 1
            k += 1
        self.rec_x[k], self.rec_v[k] = self.plant.x, self.plant.v
        return k

    def tick(self, k: int) -> bool:
        """Tick k from Python; returns whether the divergence check stopped the run."""
        sched, plant, proto, lve = self.sched, self.plant, self.proto, self.lve
        estimated, theorem11, cols = self.estimated, self.theorem11, self.cols
        rec_x, rec_v, rec_x0, rec_v0 = self.rec_x, self.rec_v, self.rec_x0, self.rec_v0
        own_x, own_v, lead_v, ex, evc, ew = self.own_x, self.own_v, self.lead_v, self.ex, self.evc, self.ew
        estimate_by_seq, w_seq = self.estimate_by_seq, sched.estimate_seq
        rec_x[k], rec_v[k] = plant.x, plant.v
        if self.sensed:
            self.rec_xm[k], self.rec_vm[k] = plant.measured()
        rec_x0[k], rec_v0[k] = plant.leader_state()
        if self.law_xm is not self.rec_xm:
            self.law_xm[k], self.law_vm[k], self.law_x0[k], self.law_v0[k] = (
                self.rec_xm[k],
                self.rec_vm[k],
                rec_x0[k],
                rec_v0[k],
            )
        if estimated and k <= self.last_start:
            self._start_estimates(k)
        if k >= self.first_step:
            act = sched.active[k]
            full = bool(act.all())
            if self.row_stale[k]:
                ws, ps, ww, pw = (np.ascontiguousarray(a, dtype=self.law) for a in sched.weights.weights(k))
            else:
                ws, ps, ww, pw = self.nominal
            # fmt: off
            brackets(self.law_xm, self.law_vm, self.law_x0, self.law_v0, estimate_by_seq, lve.w if estimated else own_v,
                     sched.own_sample[k], sched.leader_sample[k], sched.pinned, sched.neighbour_sample[k],
                     sched.neighbour_row, sched.neighbour_agent, ws, ps, sched.neighbour_estimate_sample[k], ww, pw,
                     estimated, own_x, own_v, lead_v, ex, evc, ew)
            # fmt: on
            if estimated:
                v_ff = lve.w.copy()
                lve.step(ew)
                if full:
                    estimate_by_seq[w_seq[k], cols] = lve.w  # the estimates sent at tick k
                else:
                    lve.w[~act] = v_ff[~act]
                    estimate_by_seq[w_seq[k][act], cols[act]] = lve.w[act]
            else:
                v_ff = lead_v.copy()
            if full and k > self.last_start_step:
                proto.set_started(True)
                self.rec_vr[k] = proto.step(own_x, own_v, ex, evc, v_ff)
                self.rec_sliding[k] = proto.sliding
                if theorem11:
                    self.rec_dh_hat[k] = proto.dh_hat
                if estimated:
                    self.rec_w[k] = v_ff
            else:
                self._step_some(k, act, v_ff)
        cmd_tick, fallback = sched.command_tick[k], sched.fallback[k]
        held = self.rec_vr[cmd_tick, cols]
        if fallback.any():
            held = np.where(fallback[:, None], self.safe, self.rec_vr[np.maximum(cmd_tick, 0), cols])
        plant.step(held)
        self.rec_u[k] = plant.u
        return k % 64 == 63 and not (np.abs(plant.x).max() <= self.bound and np.abs(plant.v).max() <= self.bound)
