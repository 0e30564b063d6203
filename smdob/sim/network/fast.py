"""The fast path of the virtual network: what ``smdob sim`` and ``smdob sweep`` run.

The channels' decisions do not depend on message contents, so every link is scheduled
for the whole run first (:mod:`.schedule`); the batch protocol then steps on index arrays
into the recorded history (the loop stage, here).  The semantics are those of
:mod:`smdob.sim.network` (its docstring), and a test holds this path equal, bit for bit,
to :mod:`smdob.sim.network.reference`.
"""

from __future__ import annotations

import time

import numba
import numpy as np

from controller import make_protocol

from ...results.trajectories import Trajectories, with_exogenous
from ...scenario import Scenario, build_plant
from .schedule import Schedule, make_schedule


# -- the fast implementation -----------------------------------------------------------
@numba.njit(cache=True)
def _brackets(
    rec_x,
    rec_v,
    rec_x0,
    rec_v0,
    estimate_by_seq,
    w_own,
    own_sample,
    leader_sample,
    pinned,
    nbr_sample,
    nbr_row,
    nbr_agent,
    nbr_w,
    pin_w,
    est_sample,
    nbr_w_est,
    pin_w_est,
    estimated,
    own_x,
    own_v,
    lead_v,
    ex,
    evc,
    ew,
):  # pragma: no cover - compiled
    """Every follower's brackets of eqs. (7)/(29) and (9)/(31), and of the Cao-Ren
    estimator, from the samples it holds: ``rec_x[own_sample[i], i]`` its own state,
    ``rec_x[nbr_sample[e], nbr_agent[e]]`` the neighbour state of link e (row
    ``nbr_row[e]``), ``rec_x0[leader_sample[i]]`` the leader's,
    ``estimate_by_seq[est_sample[e], nbr_agent[e]]`` a neighbour's estimate, ``w_own``
    the follower's own estimate; weights ``nbr_w``/``pin_w`` (state) and
    ``nbr_w_est``/``pin_w_est`` (estimate).  Writes ``own_x``, ``own_v``, ``lead_v`` (the
    samples used) and the brackets ``ex``, ``evc``, ``ew``.  The arithmetic, in order, of
    :meth:`controller.Graph.row_disagreement`, so the two agree bit for bit."""
    n, m = own_x.shape
    for i in range(n):
        for j in range(m):
            xi, vi = rec_x[own_sample[i], i, j], rec_v[own_sample[i], i, j]
            own_x[i, j], own_v[i, j] = xi, vi
            lead_v[i, j] = rec_v0[leader_sample[i], j] if leader_sample[i] >= 0 else 0.0
            if pinned[i]:
                ex[i, j] = pin_w[i] * (xi - rec_x0[leader_sample[i], j])
                evc[i, j] = pin_w[i] * (vi - rec_v0[leader_sample[i], j])
                ew[i, j] = pin_w_est[i] * (w_own[i, j] - rec_v0[leader_sample[i], j]) if estimated else 0.0
            else:
                ex[i, j], evc[i, j], ew[i, j] = 0.0, 0.0, 0.0
    for e in range(nbr_sample.shape[0]):
        i, a = nbr_row[e], nbr_agent[e]
        for j in range(m):
            ex[i, j] += nbr_w[e] * (own_x[i, j] - rec_x[nbr_sample[e], a, j])
            evc[i, j] += nbr_w[e] * (own_v[i, j] - rec_v[nbr_sample[e], a, j])
            if estimated:
                ew[i, j] += nbr_w_est[e] * (w_own[i, j] - estimate_by_seq[est_sample[e], a, j])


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
    channel's event log.
    """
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
        self.proto = make_protocol(sc.protocol, sc.plant.dynamics.f, (n, m))
        self.lve = sc.leader_velocity_estimator()
        self.theorem11 = sc.protocol.protocol == "theorem11"
        self.rec_x, self.rec_v = np.full((T + 1, n, m), np.nan), np.full((T + 1, n, m), np.nan)
        self.rec_x0, self.rec_v0 = np.full((T + 1, m), np.nan), np.full((T + 1, m), np.nan)
        self.estimate_by_seq = np.zeros((T + 2, n, m))  # estimates by sequence number
        self.rec_vr, self.rec_u, self.rec_sliding = (np.full((T, n, m), np.nan) for _ in range(3))
        self.rec_dh_hat = np.full((T, n, m), np.nan) if self.theorem11 else None
        self.rec_w = np.full((T, n, m), np.nan) if sc.estimated else None  # the estimate each step used
        self.safe = np.full((n, m), sc.guard.safe_command)
        self.own_x, self.own_v, self.lead_v, self.ex, self.evc, self.ew = (np.zeros((n, m)) for _ in range(6))
        self.cols = np.arange(n)
        self.bound = sc.divergence_bound
        self.started_lve = np.zeros(n, dtype=bool)
        r, s = sched.ready_tick, sched.first_step
        self.first_step = int(s.min())
        self.last_start = int(r[r < T].max()) if (r < T).any() else -1
        self.last_start_step = int(s[s < T].max()) if (s < T).any() else T

    def _start_estimates(self, k: int) -> None:
        """The measured start of the estimate of every follower ready at tick k."""
        sched, lve = self.sched, self.lve
        r, s, so, sl = sched.ready_tick, sched.first_step, sched.own_sample, sched.leader_sample
        for i in np.flatnonzero((r == k) & ~self.started_lve):
            lve.w[i] = self.rec_v0[sl[k, i]] if sched.pinned[i] else self.rec_v[so[k, i], i]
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
        sched, plant, proto, lve = self.sched, self.plant, self.proto, self.lve
        T, estimated, theorem11 = self.ticks, self.estimated, self.theorem11
        cols, safe, bound = self.cols, self.safe, self.bound
        rec_x, rec_v, rec_x0, rec_v0 = self.rec_x, self.rec_v, self.rec_x0, self.rec_v0
        rec_vr, rec_u, rec_sliding = self.rec_vr, self.rec_u, self.rec_sliding
        rec_dh_hat, rec_w = self.rec_dh_hat, self.rec_w
        own_x, own_v, lead_v, ex, evc, ew = self.own_x, self.own_v, self.lead_v, self.ex, self.evc, self.ew
        estimate_by_seq, w_seq = self.estimate_by_seq, sched.estimate_seq
        own_sample, leader_sample = sched.own_sample, sched.leader_sample
        nbr_sample, nbr_est_sample = sched.neighbour_sample, sched.neighbour_estimate_sample
        nbr_row, nbr_agent, pinned = sched.neighbour_row, sched.neighbour_agent, sched.pinned
        active, cmd_tick, fallback = sched.active, sched.command_tick, sched.fallback
        weights, nominal = sched.weights.weights, sched.weights.nominal
        first_step, last_start, last_start_step = self.first_step, self.last_start, self.last_start_step
        all_active = active.all(axis=1)
        row_stale = sched.weights.any_stale.any(axis=1)
        any_fallback = fallback.any(axis=1)
        k = 0
        for k in range(T):
            rec_x[k], rec_v[k] = plant.x, plant.v
            rec_x0[k], rec_v0[k] = plant.leader_state()
            if estimated and k <= last_start:
                self._start_estimates(k)
            if k >= first_step:
                full = all_active[k]
                act = active[k]
                ws, ps, ww, pw = weights(k) if row_stale[k] else nominal
                # fmt: off
                _brackets(rec_x, rec_v, rec_x0, rec_v0, estimate_by_seq, lve.w if estimated else own_v,
                          own_sample[k], leader_sample[k], pinned, nbr_sample[k], nbr_row, nbr_agent, ws, ps,
                          nbr_est_sample[k], ww, pw, estimated, own_x, own_v, lead_v, ex, evc, ew)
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
                if full and k > last_start_step:
                    proto.set_started(True)
                    vr, sliding, dh_hat = proto.step(own_x, own_v, ex, evc, v_ff), proto.sliding, proto.dh_hat
                    rec_vr[k], rec_sliding[k] = vr, sliding
                    if theorem11:
                        rec_dh_hat[k] = dh_hat
                    if estimated:
                        rec_w[k] = v_ff
                else:
                    self._step_some(k, act, v_ff)
            held = rec_vr[cmd_tick[k], cols]
            if any_fallback[k]:
                held = np.where(fallback[k][:, None], safe, rec_vr[np.maximum(cmd_tick[k], 0), cols])
            plant.step(held)
            rec_u[k] = plant.u
            if k % 64 == 63 and not (np.abs(plant.x).max() <= bound and np.abs(plant.v).max() <= bound):
                k += 1
                break
        else:
            k = T
        if k == T:
            rec_x[k], rec_v[k] = plant.x, plant.v
        return k
