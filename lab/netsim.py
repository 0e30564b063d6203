"""``smdob sim`` with an impaired network, in virtual time (issue 4).

Every receiving link of a run (a follower's own state, each neighbour's state and
leader-velocity estimate, the leader's state, each command) is one impaired
:class:`transport.impairment.Channel`, the object the zenoh delay line of ``smdob run``
uses too.  Message semantics, the same in both paths:

- a message arriving at time a is usable from the first tick at or after a; a receiver
  uses the newest sequence number it has (older ones arriving late are dropped, as the
  inbox drops them).  States are sent at their tick; a leader-velocity estimate sent
  by a step at tick k is usable from tick k + 1 (the first one, sent when the follower
  starts, within its tick); a command sent at tick k may still act over [t_k, t_k+1);
- a follower starts when it has heard every key of its graph row, and then steps every
  tick on the newest samples it holds, with the stale policy of
  :meth:`lab.controller_node._Follower.step` (``controller.stale_timeout_s`` and
  ``controller.stale_policy``); while its own measurement is older than the timeout it
  holds (:meth:`lab.controller_node._Follower.idle_now`: no step, no command);
- the plant applies the newest command of each follower with zero-order hold, and the
  safe command (counted) before the first one and when no new command has arrived for
  ``plant.command_timeout_s``, as the plant process's watchdog does.

Two implementations of these semantics:

- :func:`simulate_network_reference` runs the networked controllers' own code
  (:class:`lab.controller_node._Follower`) over a :class:`VirtualNetwork` that stands in
  for zenoh, message by message: slow (about 5 s per 30 s run) and plain;
- :func:`simulate_network` is what ``smdob sim`` and ``smdob sweep`` use.  The channels'
  decisions do not depend on message contents, so it schedules every link for the whole
  run first, then runs the batch protocol on index arrays into the recorded history.
  A test checks that the two compute the same trajectories bit for bit, impaired.
"""
from __future__ import annotations

import heapq
import itertools
import math
import time
from dataclasses import dataclass

import numba
import numpy as np

from controller import LeaderVelocityEstimator, make_protocol
from transport import keys
from transport.impairment import Channel, log_table
from transport.messages import Message

from .controller_node import _Follower, subscriptions
from .runner import Trajectories, build_plant
from .scenario import Scenario

RUN = "sim"


# -- the links of a run ----------------------------------------------------------------
@dataclass(frozen=True)
class Link:
    """One receiving edge: ``receiver`` is a follower (0-based) or -1 for the plant."""

    name: str            # "neighbour:2->1", "neighbour:2->1/w" (its estimate), "command:1->plant", ...
    edge: str            # the [network.edge] name: the name without "/w"
    channel: str         # sensor, neighbour, leader, command
    kind: str            # state, leader, leader_estimate, cmd
    key: str
    receiver: int
    sender: int          # 0-based follower, or -1 for the leader


def links(sc: Scenario, run: str = RUN) -> list[Link]:
    """Every link, in the order the channels' seeds are spawned (both implementations and
    the zenoh delay lines: one seed gives every path the same channels)."""
    out = []
    for i in range(sc.n):
        own = keys.state(run, i + 1)
        for key, kind, agent in subscriptions(sc, run, i):
            if kind == "leader":
                channel, edge = "leader", f"leader:0->{i + 1}"
            elif key == own:
                channel, edge = "sensor", f"sensor:{i + 1}->{i + 1}"
            else:
                channel, edge = "neighbour", f"neighbour:{agent}->{i + 1}"
            name = edge + ("/w" if kind == "leader_estimate" else "")
            out.append(Link(name, edge, channel, kind, key, i, agent - 1))
        edge = f"command:{i + 1}->plant"
        out.append(Link(edge, edge, "command", "cmd", keys.cmd(run, i + 1), -1, i))
    return out


def make_channels(sc: Scenario) -> dict[str, Channel]:
    """One seeded channel per link: the per-edge model if ``[network.edge]`` names it, else its channel's."""
    net = sc.network
    seeds = np.random.SeedSequence(net["seed"]).spawn(len(links(sc)))
    return {lk.name: Channel(lk.name, net["edges"].get(lk.edge, net["channels"][lk.channel]), seed)
            for lk, seed in zip(links(sc), seeds)}


def describe(model) -> dict:
    return {"delay_s": model.delay_s, "jitter_s": model.jitter_s, "jitter": model.jitter, "loss": model.loss,
            "burst": None if model.burst is None else {"p": model.burst.p, "r": model.burst.r,
                                                       "loss_good": model.burst.loss_good,
                                                       "loss_bad": model.burst.loss_bad,
                                                       "stationary_loss": model.burst.stationary_loss},
            "duplicate": model.duplicate, "reorder": model.reorder}


def _usable(arrives: np.ndarray, rate: float) -> np.ndarray:
    """The first tick at or after each arrival (a large number where nothing arrived)."""
    with np.errstate(invalid="ignore"):
        u = np.ceil(arrives * rate - 1e-9)
    return np.where(np.isnan(u), np.iinfo(np.int64).max // 2, u).astype(np.int64)


def _newest(usable: np.ndarray, ticks: int) -> np.ndarray:
    """Per tick, the newest message (index) usable by then, or -1."""
    out = np.full(ticks, -1, dtype=np.int64)
    ok = usable < ticks
    np.maximum.at(out, usable[ok], np.flatnonzero(ok))
    return np.maximum.accumulate(out)


# -- the fast implementation -----------------------------------------------------------
@numba.njit(cache=True)
def _brackets(X, V, X0, V0, W, w_own, so, sl, pinned, ss, s_row, s_agent, ws, ps, sw, ww, pw, estimated,
              own_x, own_v, lead_v, ex, evc, ew):  # pragma: no cover - compiled
    """Every follower's brackets of eqs. (7)/(29) and (9)/(31), and of the Cao-Ren
    estimator, from the samples it holds: ``X[so[i], i]`` its own state, ``X[ss[e],
    s_agent[e]]`` the neighbour state of link e (row ``s_row[e]``), ``X0[sl[i]]`` the
    leader's, ``W[sw[e], s_agent[e]]`` a neighbour's estimate; weights ``ws``/``ps``
    (state) and ``ww``/``pw`` (estimate).  The arithmetic, in order, of
    :meth:`controller.Graph.row_disagreement`, so the two agree bit for bit."""
    n, m = own_x.shape
    for i in range(n):
        for j in range(m):
            xi, vi = X[so[i], i, j], V[so[i], i, j]
            own_x[i, j], own_v[i, j] = xi, vi
            lead_v[i, j] = V0[sl[i], j] if sl[i] >= 0 else 0.0
            if pinned[i]:
                ex[i, j] = ps[i] * (xi - X0[sl[i], j])
                evc[i, j] = ps[i] * (vi - V0[sl[i], j])
                ew[i, j] = pw[i] * (w_own[i, j] - V0[sl[i], j]) if estimated else 0.0
            else:
                ex[i, j], evc[i, j], ew[i, j] = 0.0, 0.0, 0.0
    for e in range(ss.shape[0]):
        i, a = s_row[e], s_agent[e]
        for j in range(m):
            ex[i, j] += ws[e] * (own_x[i, j] - X[ss[e], a, j])
            evc[i, j] += ws[e] * (own_v[i, j] - V[ss[e], a, j])
            if estimated:
                ew[i, j] += ww[e] * (w_own[i, j] - W[sw[e], a, j])


def _step_rows(proto, x, v, ex, evc, v_ff, first, active):
    """Step the batch protocol for the ``active`` rows only, ``first`` of them for the
    first time (the measured initialisation); the other rows keep their state."""
    if active.all() and (first.all() or not first.any()):
        proto.started = not first.any()
        return proto.step(x, v, ex, evc, v_ff), proto.sliding, proto.dh_hat
    before = proto.snapshot()
    out = [np.full(x.shape, np.nan) for _ in range(3)]
    for rows, started in ((first, False), (active & ~first, True)):
        if not rows.any():
            continue
        proto.restore(before)
        proto.started = started
        got = (proto.step(x, v, ex, evc, v_ff), proto.sliding, proto.dh_hat)
        for o, g in zip(out, got):
            if g is not None:
                o[rows] = g[rows]
        if rows is first:
            after_first = proto.snapshot()
    if first.any() and (active & ~first).any():
        proto.restore_rows(after_first, first)
    proto.restore_rows(before, ~active)
    proto.started = True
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
    n, m, T, rate = sc.n, sc.m, sc.ticks, sc.rate_hz
    g = sc.graph
    estimated = sc.leader_velocity.mode == "estimated"
    timeout, policy = sc.stale["timeout_s"], sc.stale["policy"]
    cmd_timeout, safe_value = sc.plant_net["command_timeout_s"], sc.plant_net["safe_command"]
    all_links = links(sc)
    chans = make_channels(sc)
    ticks = np.arange(T, dtype=np.int64)
    now = ticks / rate

    # states and the leader: sent every tick, seq = tick
    src: dict[str, np.ndarray] = {}
    for lk in all_links:
        if lk.kind in ("state", "leader"):
            a1, a2 = chans[lk.name].schedule(now)
            src[lk.name] = _newest(_usable(np.fmin(a1, a2), rate), T)
    own = [next(lk for lk in all_links if lk.receiver == i and lk.channel == "sensor") for i in range(n)]
    lead = [next((lk for lk in all_links if lk.receiver == i and lk.channel == "leader"), None) for i in range(n)]
    nbr = [[lk for lk in all_links if lk.receiver == i and lk.kind == "state" and lk.channel == "neighbour"]
           for i in range(n)]
    est = [[lk for lk in all_links if lk.receiver == i and lk.kind == "leader_estimate"] for i in range(n)]
    so = np.stack([src[own[i].name] for i in range(n)], axis=1)                         # (T, n)
    sl = np.stack([src[lead[i].name] if lead[i] else np.full(T, -1) for i in range(n)], axis=1)
    s_links = [lk for i in range(n) for lk in nbr[i]]
    ss = np.stack([src[lk.name] for lk in s_links], axis=1) if s_links else np.zeros((T, 0), np.int64)

    # a follower starts its estimate when it has heard its own state, its neighbours' and the leader's
    ready = (so >= 0) & ((sl >= 0) | np.array([lead[i] is None for i in range(n)]))
    for e, lk in enumerate(s_links):
        ready[:, lk.receiver] &= ss[:, e] >= 0
    r = np.array([int(np.argmax(ready[:, i])) if ready[:, i].any() else T for i in range(n)])

    # ages (the time a sample is of: its tick; an estimate's: the tick it was sent at, or
    # before the first step the tick of the state it started from)
    def age(used, sent_tick):
        return np.where(used >= 0, now[:, None] - sent_tick / rate, np.nan)

    age_o = age(so, so)
    idle = age_o > timeout           # own measurement stale: the follower holds (no step)

    # estimates: from r_j up to its first step s_j, the start value once a tick, usable
    # within its tick; then each step's, usable from the next tick (at s_j both)
    w_links = [lk for i in range(n) for lk in est[i]]

    def est_sched(j, s_j):
        """Send ticks of j's estimates and which of them a step sent, if j first steps at s_j."""
        if r[j] >= T:
            return np.zeros(0, np.int64), np.zeros(0, bool)
        start = np.arange(r[j], min(s_j, T - 1) + 1)
        steps = s_j + np.flatnonzero(~idle[s_j:, j]) if s_j < T else np.zeros(0, np.int64)
        return np.concatenate([start, steps]), np.concatenate([np.zeros(start.size, bool), np.ones(steps.size, bool)])

    def est_usable(lk, s_j, consume):
        sent, is_step = est_sched(lk.sender, s_j)
        a1, a2 = (chans[lk.name].schedule if consume else chans[lk.name].preview)(sent / rate)
        u = _usable(np.fmin(a1, a2), rate)
        u[is_step] = np.maximum(u[is_step], sent[is_step] + 1)
        return u, sent, is_step

    s = np.full(n, T)                # the first step: inputs complete and the own measurement fresh
    if estimated:                    # forward in time: s_i needs a usable estimate of each neighbour
        reach = {}

        def plan(lk, s_j):           # the earliest usable tick among the estimates sent by each tick
            u, sent, _ = est_usable(lk, s_j, False)
            reach[lk.name] = (np.minimum.accumulate(u) if u.size else u, sent)

        def heard(lk, k):
            cm, sent = reach[lk.name]
            last = int(np.searchsorted(sent, k, side="right")) - 1
            return last >= 0 and cm[last] <= k

        for lk in w_links:
            plan(lk, T)
        pending = {i for i in range(n) if r[i] < T}
        k = int(r.min()) if n else T
        while pending and k < T:
            started = [i for i in sorted(pending)
                       if r[i] <= k and not idle[k, i] and all(heard(lk, k) for lk in est[i])]
            for i in started:
                s[i] = k
                pending.discard(i)
                for lk in w_links:
                    if lk.sender == i:
                        plan(lk, k)
            k += 1
    else:
        for i in range(n):
            ok = np.flatnonzero(~idle[r[i]:, i]) if r[i] < T else []
            s[i] = r[i] + ok[0] if len(ok) else T
    active = (ticks[:, None] >= s[None, :]) & ~idle            # (T, n): the ticks a follower steps
    sw_list, est_sent, est_step = [], {}, {}
    for lk in w_links:
        u, sent, is_step = est_usable(lk, s[lk.sender], True)
        sw_list.append(_newest(u, T))
        est_sent[lk.sender], est_step[lk.sender] = sent, is_step
    sw = np.stack(sw_list, axis=1) if w_links else np.zeros((T, 0), np.int64)
    w_seq = np.zeros((T, n), dtype=np.int64)                  # seq of the estimate a step sends
    for j, sent in est_sent.items():
        w_seq[sent[est_step[j]], j] = np.flatnonzero(est_step[j])

    age_l = age(sl, sl)
    age_s = age(ss, ss)
    est_data_tick = {}
    for j, sent in est_sent.items():
        data = sent.copy()
        data[~est_step[j]] = so[sent[~est_step[j]], j]
        est_data_tick[j] = data

    def est_age(e, lk):
        data = est_data_tick[lk.sender]
        if data.size == 0:
            return np.full(T, np.nan)
        return age(sw[:, e:e + 1], data[np.maximum(sw[:, e:e + 1], 0)])[:, 0]

    age_w = np.stack([est_age(e, lk) for e, lk in enumerate(w_links)], axis=1) if w_links else np.zeros((T, 0))
    stale_s, stale_l, stale_w = age_s > timeout, age_l > timeout, age_w > timeout
    any_stale = stale_l.copy()
    for e, lk in enumerate(s_links):
        any_stale[:, lk.receiver] |= stale_s[:, e]
    for e, lk in enumerate(w_links):
        any_stale[:, lk.receiver] |= stale_w[:, e]

    # commands: one per step that is not idle
    cmd_links = [next(lk for lk in all_links if lk.kind == "cmd" and lk.sender == i) for i in range(n)]
    cmd_tick = np.full((T, n), -1, dtype=np.int64)             # send tick of the command in use
    fallback = np.ones((T, n), dtype=bool)
    cmd_used = np.full((T, n), -1, dtype=np.int64)
    for i, lk in enumerate(cmd_links):
        sent = np.flatnonzero(active[:, i])
        a1, a2 = chans[lk.name].schedule(sent / rate)
        arr = np.fmin(a1, a2)
        newest = _newest(_usable(arr, rate), T)
        cmd_used[:, i] = newest
        ok = newest >= 0
        cmd_tick[ok, i] = sent[newest[ok]]
        fallback[ok, i] = now[ok] - arr[newest[ok]] > cmd_timeout         # the plant's watchdog
    fallback[cmd_tick < 0] = True

    # weights per stale pattern (nominal when nothing is stale)
    s_row = np.array([lk.receiver for lk in s_links], dtype=np.int64)
    s_agent = np.array([lk.sender for lk in s_links], dtype=np.int64)
    w_pos = {lk.name: e for e, lk in enumerate(w_links)}
    nominal_ws = np.array([g.adjacency[lk.receiver, lk.sender] for lk in s_links], dtype=float)
    nominal_ps = g.pinning.astype(float).copy()
    pinned = g.pinning > 0
    cache: dict = {}

    def weights(k):
        rows = np.flatnonzero(any_stale[k])
        if rows.size == 0:
            return nominal_ws, nominal_ps, nominal_ws, nominal_ps
        key = (rows.tobytes(), stale_s[k].tobytes(), stale_l[k].tobytes(), stale_w[k].tobytes())
        if key not in cache:
            ws, ps, ww, pw = nominal_ws.copy(), nominal_ps.copy(), nominal_ws.copy(), nominal_ps.copy()
            for i in rows:
                lf = not stale_l[k, i]
                es = [e for e, lk in enumerate(s_links) if lk.receiver == i]
                a, b = g.row_weights(i, {s_links[e].sender: not stale_s[k, e] for e in es}, lf, policy)
                ws[es], ps[i] = [a[s_links[e].sender] for e in es], b
                if estimated:
                    fresh_w = {lk.sender: not stale_w[k, w_pos[lk.name]] for lk in est[i]}
                    a, b = g.row_weights(i, fresh_w, lf, policy)
                    ww[es], pw[i] = [a[s_links[e].sender] for e in es], b
            cache[key] = (ws, ps, ww, pw)
        return cache[key]

    # the loop
    plant = build_plant(sc)
    proto = make_protocol(sc.protocol, sc.plant["dynamics"].f, (n, m))
    lve = LeaderVelocityEstimator(sc.leader_velocity, rate, (n, m)) if estimated else None
    theorem11 = sc.protocol.protocol == "theorem11"
    X, V = np.full((T + 1, n, m), np.nan), np.full((T + 1, n, m), np.nan)
    X0, V0 = np.full((T + 1, m), np.nan), np.full((T + 1, m), np.nan)
    W = np.zeros((T + 2, n, m))                                  # estimates by sequence number
    VR, U, S = (np.full((T, n, m), np.nan) for _ in range(3))
    DH = np.full((T, n, m), np.nan) if theorem11 else None
    WU = np.full((T, n, m), np.nan) if estimated else None
    safe = np.full((n, m), safe_value)
    own_x, own_v, lead_v, ex, evc, ew = (np.zeros((n, m)) for _ in range(6))
    sw_zero = np.zeros(len(s_links), dtype=np.int64)
    w_of_s = np.array([w_pos[lk.name + "/w"] for lk in s_links], dtype=np.int64) if estimated else sw_zero
    cols = np.arange(n)
    bound = sc.divergence_bound
    started_lve = np.zeros(n, dtype=bool)
    first_step, last_start = int(s.min()), int(r[r < T].max()) if (r < T).any() else -1
    last_start_step = int(s[s < T].max()) if (s < T).any() else T
    all_active = active.all(axis=1)
    row_stale = any_stale.any(axis=1)
    any_fallback = fallback.any(axis=1)
    nominal = (nominal_ws, nominal_ps, nominal_ws, nominal_ps)
    sw_of_s = sw[:, w_of_s] if estimated else np.zeros((T, len(s_links)), np.int64)
    k = 0
    for k in range(T):
        X[k], V[k] = plant.x, plant.v
        X0[k], V0[k] = plant.leader_state()
        if estimated and k <= last_start:
            for i in np.flatnonzero((r == k) & ~started_lve):          # the measured start of the estimate
                lve.w[i] = V0[sl[k, i]] if pinned[i] else V[so[k, i], i]
                W[:s[i] - r[i] + 1, i] = lve.w[i]                      # republished until the first step
                started_lve[i] = True
        if k >= first_step:
            full = all_active[k]
            act = active[k]
            ws, ps, ww, pw = weights(k) if row_stale[k] else nominal
            _brackets(X, V, X0, V0, W, lve.w if estimated else own_v, so[k], sl[k], pinned, ss[k], s_row,
                      s_agent, ws, ps, sw_of_s[k], ww, pw, estimated, own_x, own_v, lead_v, ex, evc, ew)
            if estimated:
                v_ff = lve.w.copy()
                lve.step(ew)
                if full:
                    W[w_seq[k], cols] = lve.w                          # the estimates sent at tick k
                else:
                    lve.w[~act] = v_ff[~act]
                    W[w_seq[k][act], cols[act]] = lve.w[act]
            else:
                v_ff = lead_v.copy()
            if full and k > last_start_step:
                proto.started = True
                vr, sliding, dh_hat = proto.step(own_x, own_v, ex, evc, v_ff), proto.sliding, proto.dh_hat
                VR[k], S[k] = vr, sliding
                if theorem11:
                    DH[k] = dh_hat
                if estimated:
                    WU[k] = v_ff
            else:
                vr, sliding, dh_hat = _step_rows(proto, own_x, own_v, ex, evc, v_ff, s == k, act)
                VR[k], S[k] = np.where(act[:, None], vr, np.nan), np.where(act[:, None], sliding, np.nan)
                if theorem11:
                    DH[k] = np.where(act[:, None], dh_hat, np.nan)
                if estimated:
                    WU[k] = np.where(act[:, None], v_ff, np.nan)
        held = VR[cmd_tick[k], cols]
        if any_fallback[k]:
            held = np.where(fallback[k][:, None], safe, VR[np.maximum(cmd_tick[k], 0), cols])
        plant.step(held)
        U[k] = plant.u
        if k % 64 == 63 and not (np.abs(plant.x).max() <= bound and np.abs(plant.v).max() <= bound):
            k += 1
            break
    else:
        k = T
    if k == T:
        X[k], V[k] = plant.x, plant.v
    tr = _trajectories(sc, X, V, VR, U, S, DH, WU, k, wall0)

    used = {lk.name: src[lk.name] for lk in all_links if lk.name in src}
    used.update({lk.name: sw[:, e] for e, lk in enumerate(w_links)})
    ages = {own[i].name: age_o[:, i] for i in range(n)}
    ages.update({lead[i].name: age_l[:, i] for i in range(n) if lead[i] is not None})
    ages.update({lk.name: age_s[:, e] for e, lk in enumerate(s_links)})
    ages.update({lk.name: age_w[:, e] for e, lk in enumerate(w_links)})
    record = {"links": all_links, "channels": chans, "used": used, "age_s": ages, "timeout_s": timeout,
              "start_tick": s, "ticks_run": k, "idle": idle & (ticks[:, None] >= s[None, :]), "fallback": fallback,
              "cmd_used": cmd_used, "active": active}
    return tr, record


def report(sc: Scenario, record: dict) -> dict:
    """What summary.json says about the network: per link and per follower."""
    k = record["ticks_run"]
    out_links = {}
    for lk in record["links"]:
        ch = record["channels"][lk.name]
        entry = {**ch.realised(), "configured": describe(ch.model)}
        if lk.name in record["age_s"]:
            a = record["age_s"][lk.name][:k]
            a = a[record["active"][:k, lk.receiver] & ~np.isnan(a)]
            entry["age_used_s"] = ({"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
                                    "max": float(a.max())} if a.size else None)
            entry["stale_fraction"] = float((a > record["timeout_s"]).mean()) if a.size else None
        out_links[lk.name] = entry
    followers = {str(i + 1): {"start_tick": int(record["start_tick"][i]),
                              "idle_ticks": int(record["idle"][:k, i].sum()),
                              "plant_fallback_ticks": int(record["fallback"][:k, i].sum())}
                 for i in range(sc.n)}
    return {"seed": sc.network["seed"], "stale": dict(sc.stale), "links": out_links, "followers": followers}


def event_table(record: dict) -> dict[str, np.ndarray]:
    """Every channel's log in one table (``link`` indexes ``link_names``), and per link
    the sample used at each tick: join the two on ``(link, seq)``."""
    out = log_table(record["channels"][lk.name] for lk in record["links"])
    k = record["ticks_run"]
    used_names = list(record["used"])
    out["used_link_names"] = np.array(used_names)
    out["used_seq"] = np.stack([record["used"][nm][:k] for nm in used_names], axis=1)
    out["used_age_s"] = np.stack([record["age_s"][nm][:k] for nm in used_names], axis=1)
    out["cmd_used_seq"] = record["cmd_used"][:k]
    out["plant_fallback"] = record["fallback"][:k]
    out["idle"] = record["idle"][:k]
    return out


# -- the reference implementation ------------------------------------------------------
class _Edge:
    _order = itertools.count()

    def __init__(self, channel: Channel, rate_hz: float):
        self.channel, self.rate_hz = channel, rate_hz
        self.inflight: list = []
        self.latest: Message | None = None
        self.arrival: float | None = None

    def send(self, msg: Message, t: float) -> None:
        for arrives in self.channel.send(t, msg.seq):
            usable = max(math.ceil(arrives * self.rate_hz - 1e-9), msg.tick)   # not before the tick it is for
            heapq.heappush(self.inflight, (usable, msg.seq, arrives, next(self._order), msg))

    def deliver(self, k: int) -> None:
        while self.inflight and self.inflight[0][0] <= k:
            _, seq, arrives, _, msg = heapq.heappop(self.inflight)
            if self.latest is None or seq > self.latest.seq:
                self.latest, self.arrival = msg, arrives


class VirtualNetwork:
    """Keys to receiving edges; the ``publish`` of :class:`transport.node.Node`, in virtual time."""

    def __init__(self, sc: Scenario):
        self.rate_hz = sc.rate_hz
        self._chans = make_channels(sc)
        self._edges: dict[str, list[_Edge]] = {}
        self._by_receiver: dict[tuple[str, str], _Edge] = {}
        self._seq: dict[str, int] = {}
        self.t = 0.0
        for lk in links(sc):
            receiver = "plant" if lk.receiver < 0 else f"controller-{lk.receiver + 1}"
            edge = _Edge(self._chans[lk.name], self.rate_hz)
            self._edges.setdefault(lk.key, []).append(edge)
            self._by_receiver[(receiver, lk.key)] = edge

    def publish(self, key, kind, agent, tick, t, arrays, scalars=None) -> int:
        seq = self._seq.get(key, 0)
        self._seq[key] = seq + 1
        msg = Message(kind, agent, seq, tick, t, int(round(self.t * 1e9)),
                      {k: np.array(v, dtype=float, copy=True) for k, v in arrays.items()}, dict(scalars or {}))
        for edge in self._edges.get(key, ()):
            edge.send(msg, self.t)
        return msg.stamp_ns

    def deliver(self, k: int) -> None:
        for edges in self._edges.values():
            for edge in edges:
                edge.deliver(k)

    def edge(self, receiver: str, key: str) -> _Edge | None:
        return self._by_receiver.get((receiver, key))

    def latest(self, receiver: str, key: str) -> Message | None:
        edge = self.edge(receiver, key)
        return edge.latest if edge is not None else None


def simulate_network_reference(sc: Scenario) -> Trajectories:
    """The same run as :func:`simulate_network`, message by message through the networked
    controllers' own code; for tests (about 10x slower)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return _reference(sc)


def _reference(sc: Scenario) -> Trajectories:
    wall0 = time.perf_counter()
    n, m, ticks, rate = sc.n, sc.m, sc.ticks, sc.rate_hz
    cmd_timeout = sc.plant_net["command_timeout_s"]
    vnet = VirtualNetwork(sc)
    plant = build_plant(sc)
    followers = [_Follower(sc, RUN, i) for i in range(n)]
    safe = np.full((n, m), sc.plant_net["safe_command"])
    theorem11 = sc.protocol.protocol == "theorem11"
    rec = {name: np.full((ticks + 1 if name in ("x", "v") else ticks, n, m), np.nan)
           for name in ("x", "v", "vr", "u", "sliding", *(["dh_hat"] if theorem11 else []),
                        *(["w"] if sc.leader_velocity.mode == "estimated" else []))}
    bound = sc.divergence_bound
    k = 0
    for k in range(ticks):
        vnet.t = k / rate
        x0, v0 = plant.leader_state()
        rec["x"][k], rec["v"][k] = plant.x, plant.v
        vnet.publish(keys.leader(RUN), "leader", 0, k, vnet.t, {"x0": x0, "v0": v0})
        for i in range(n):
            vnet.publish(keys.state(RUN, i + 1), "state", i + 1, k, vnet.t, {"x": plant.x[i], "v": plant.v[i]})
        vnet.deliver(k)
        views = {}
        for f in followers:                          # first every start, then every step:
            me = f"controller-{f.i + 1}"             # a start must not see a neighbour's step
            got = {key: vnet.latest(me, key) for key in f.state_keys()}
            if any(msg is None for msg in got.values()):
                continue
            views[f.i] = got
            f.start_estimate(vnet, got[f.own_key], got.get(f.leader_key))
        vnet.deliver(k)                              # the starts, within their tick
        for f in followers:
            me = f"controller-{f.i + 1}"
            if f.i not in views:
                continue
            got = views[f.i]
            own, leader = got[f.own_key], got.get(f.leader_key)
            est = {j: vnet.latest(me, key) for j, key in f.est_keys.items()}
            if any(msg is None for msg in est.values()):
                continue
            ages = {key: k / rate - msg.t for key, msg in got.items()}
            ages.update({f.est_keys[j]: k / rate - msg.t for j, msg in est.items()})
            if f.idle_now(ages):
                continue
            w_used = f.lve.w[0].copy() if f.estimated else None
            f.step(vnet, k, own, {j: got[key] for j, key in f.nbr_keys.items()}, leader, est, ages=ages)
            f.tel.clear()                            # recorded here instead
            rec["vr"][k, f.i], rec["sliding"][k, f.i] = f.proto.command[0], f.proto.sliding[0]
            if theorem11:
                rec["dh_hat"][k, f.i] = f.proto.dh_hat[0]
            if w_used is not None:
                rec["w"][k, f.i] = w_used
        vnet.deliver(k)                              # commands of this tick, if they arrive now
        held = safe.copy()
        for f in followers:
            edge = vnet.edge("plant", f.cmd_key)
            if edge.latest is not None and not k / rate - edge.arrival > cmd_timeout:
                held[f.i] = edge.latest.arrays["vr"]
        plant.step(held)
        rec["u"][k] = plant.u
        if k % 64 == 63 and not (np.abs(plant.x).max() <= bound and np.abs(plant.v).max() <= bound):
            k += 1
            break
    else:
        k = ticks
    if k == ticks:
        rec["x"][k], rec["v"][k] = plant.x, plant.v
    return _trajectories(sc, rec["x"], rec["v"], rec["vr"], rec["u"], rec["sliding"], rec.get("dh_hat"),
                         rec.get("w"), k, wall0)


def _trajectories(sc: Scenario, x, v, vr, u, sliding, dh_hat, w, ticks_run: int, wall0: float) -> Trajectories:
    """What both implementations recorded, with the exogenous signals and the clipping
    computed after the loop (a NaN command, none that tick, is not clipped)."""
    t = np.arange(sc.ticks + 1) / sc.rate_hz
    return Trajectories(t=t, x=x, v=v, x0=sc.leader.positions(t), v0=sc.leader.velocities(t),
                        dh=sc.plant["unmatched"].values(t), vr=vr, u=u, clipped=sc.plant["saturation"].clipped(vr),
                        sliding=sliding, dh_hat=dh_hat, w=w, ticks_run=ticks_run,
                        wall_s=time.perf_counter() - wall0)
