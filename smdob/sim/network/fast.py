"""The fast path of the virtual network: what ``smdob sim`` and ``smdob sweep`` run.

The channels' decisions do not depend on message contents, so every link is scheduled
for the whole run first; the batch protocol then steps on index arrays into the recorded
history.  The semantics are those of :mod:`smdob.sim.network` (its docstring), and a test
holds this path equal, bit for bit, to :mod:`smdob.sim.network.reference`.
"""
from __future__ import annotations

import time

import numba
import numpy as np

from controller import LeaderVelocityEstimator, make_protocol

from ...results.trajectories import Trajectories, with_exogenous
from ...scenario import Scenario, build_plant
from ...wiring import links, make_channels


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
    n, m, T, rate = sc.n, sc.m, sc.ticks, sc.rate_hz
    g = sc.graph
    estimated = sc.estimated
    timeout, policy = sc.stale.timeout_s, sc.stale.policy
    cmd_timeout, safe_value = sc.guard.command_timeout_s, sc.guard.safe_command
    all_links = links(g, sc.estimated)
    chans = make_channels(all_links, sc.network)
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
    proto = make_protocol(sc.protocol, sc.plant.dynamics.f, (n, m))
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
                proto.set_started(True)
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
    tr = with_exogenous(sc, X, V, VR, U, S, DH, WU, k, wall0)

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
