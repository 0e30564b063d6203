"""The scheduling stage of the fast path: every link of a run scheduled before the loop.

The channels' decisions do not depend on message contents, so from the scenario and the
seeded channels alone :func:`make_schedule` works out, for the whole run, which sample
each receiver holds at each tick, when each follower is ready, first steps and idles,
when its leader-velocity estimates are sent and usable, how old and how stale every held
sample is, which command the plant holds and when its watchdog falls back, and (lazily,
per stale pattern) the weights of each follower's row.  The loop stage
(:mod:`.fast`) then only indexes into these arrays.

Each channel's random draws depend on the calls made on it: the order and the arguments
of every ``schedule``/``preview`` call here are part of the behaviour.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ...scenario import Scenario
from ...wiring import Link, links, make_channels


def _usable(arrives: np.ndarray, rate: float) -> np.ndarray:
    """The first tick at or after each arrival (a large number where nothing arrived)."""
    with np.errstate(invalid="ignore"):
        u = np.ceil(arrives * rate - 1e-9)
    return np.where(np.isnan(u), np.iinfo(np.int64).max // 2, u).astype(np.int64)


@njit(cache=True, inline="always")
def _held_forward(out: np.ndarray) -> np.ndarray:
    """``out`` (per tick, the newest message first usable then, or -1), made per tick the
    newest usable by then: a running maximum, in place."""
    for k in range(1, out.size):
        out[k] = max(out[k], out[k - 1])
    return out


@njit(cache=True)
def _newest(usable: np.ndarray, ticks: int) -> np.ndarray:
    """Per tick, the newest message (index) usable by then, or -1 (``usable`` >= 0)."""
    out = np.full(ticks, -1, dtype=np.int64)
    for i in range(usable.size):
        if usable[i] < ticks:
            out[usable[i]] = i  # the indices grow: the last one at a tick is its newest
    return _held_forward(out)


@njit(cache=True)
def _newest_arrived(arrives: np.ndarray, rate: float, ticks: int) -> np.ndarray:
    """:func:`_newest` of :func:`_usable` in one pass: the same arithmetic, no temporaries."""
    out = np.full(ticks, -1, dtype=np.int64)
    for i in range(arrives.size):
        v = arrives[i] * rate - 1e-9
        if v <= ticks - 1:  # not lost (NaN compares false), and ceil(v) within the run
            out[max(0, math.ceil(v))] = i
    return _held_forward(out)


def _age(now: np.ndarray, rate: float, used: np.ndarray, sent_tick: np.ndarray) -> np.ndarray:
    """Age at each tick of the sample held (``used``, -1: none, NaN age) that is of ``sent_tick``."""
    return np.where(used >= 0, now[:, None] - sent_tick / rate, np.nan)


@dataclass(eq=False)
class LinkSet:
    """A run's links (:func:`smdob.wiring.links`) grouped by what they carry."""

    every: list[Link]  # every link, in wiring (seed) order: the record's "links"
    own: list[Link]  # (n,) follower i's own state (its sensor)
    leader: list[Link | None]  # (n,) follower i's leader state, None where it has none
    neighbour: list[Link]  # (E,) the neighbour-state links, by receiver, in wiring order
    estimate: list[Link]  # (W,) the neighbours' estimate links, by receiver, in wiring order
    estimate_into: list[list[Link]]  # (n,) per follower, the estimate links it receives
    command: list[Link]  # (n,) follower i's command to the plant


def _link_set(every: list[Link], n: int) -> LinkSet:
    """Group ``every`` link by follower and kind (per receiver, in wiring order)."""
    own = [next(lk for lk in every if lk.receiver == i and lk.channel == "sensor") for i in range(n)]
    lead = [next((lk for lk in every if lk.receiver == i and lk.channel == "leader"), None) for i in range(n)]
    nbr = [
        [lk for lk in every if lk.receiver == i and lk.kind == "state" and lk.channel == "neighbour"] for i in range(n)
    ]
    est = [[lk for lk in every if lk.receiver == i and lk.kind == "leader_estimate"] for i in range(n)]
    cmd = [next(lk for lk in every if lk.kind == "cmd" and lk.sender == i) for i in range(n)]
    return LinkSet(
        every, own, lead, [lk for i in range(n) for lk in nbr[i]], [lk for i in range(n) for lk in est[i]], est, cmd
    )


def _state_samples(every: list[Link], chans: dict, now: np.ndarray, rate: float) -> dict[str, np.ndarray]:
    """States and the leader: sent every tick, seq = tick; per link the newest usable by each tick."""
    src: dict[str, np.ndarray] = {}
    for lk in every:
        if lk.kind in ("state", "leader"):
            a1, a2 = chans[lk.name].schedule(now)
            src[lk.name] = _newest_arrived(np.fmin(a1, a2), rate, now.size)
    return src


def _held_states(ln: LinkSet, src: dict, n: int, T: int):
    """The own, leader and neighbour state samples held, as (T, n), (T, n) and (T, E) arrays."""
    so = np.stack([src[ln.own[i].name] for i in range(n)], axis=1)
    sl = np.stack([src[ln.leader[i].name] if ln.leader[i] else np.full(T, -1) for i in range(n)], axis=1)
    ss = np.stack([src[lk.name] for lk in ln.neighbour], axis=1) if ln.neighbour else np.zeros((T, 0), np.int64)
    return so, sl, ss


def _ready_ticks(ln: LinkSet, so: np.ndarray, sl: np.ndarray, ss: np.ndarray, T: int) -> np.ndarray:
    """A follower starts its estimate when it has heard its own state, its neighbours' and the leader's."""
    n = so.shape[1]
    ready = (so >= 0) & ((sl >= 0) | np.array([ln.leader[i] is None for i in range(n)]))
    for e, lk in enumerate(ln.neighbour):
        ready[:, lk.receiver] &= ss[:, e] >= 0
    return np.array([int(np.argmax(ready[:, i])) if ready[:, i].any() else T for i in range(n)])


class EstimateSends:
    """When each follower's leader-velocity estimates are sent and usable.

    From r_j up to its first step s_j, the start value once a tick, usable within its
    tick; then each step's, usable from the next tick (at s_j both).
    """

    def __init__(self, ready_tick: np.ndarray, idle: np.ndarray, chans: dict, rate: float):
        self.ready_tick, self.idle, self.chans, self.rate = ready_tick, idle, chans, rate
        self.T = idle.shape[0]

    def sent(self, j: int, s_j: int) -> tuple[np.ndarray, np.ndarray]:
        """Send ticks of j's estimates and which of them a step sent, if j first steps at s_j."""
        r, T, idle = self.ready_tick, self.T, self.idle
        if r[j] >= T:
            return np.zeros(0, np.int64), np.zeros(0, bool)
        start = np.arange(r[j], min(s_j, T - 1) + 1)
        steps = s_j + np.flatnonzero(~idle[s_j:, j]) if s_j < T else np.zeros(0, np.int64)
        return np.concatenate([start, steps]), np.concatenate([np.zeros(start.size, bool), np.ones(steps.size, bool)])

    def usable(self, lk: Link, s_j: int, consume: bool):
        """The first usable tick of each estimate on ``lk`` (``consume``: the channel's
        draws are made, else only previewed), with its send ticks and which a step sent."""
        sent, is_step = self.sent(lk.sender, s_j)
        a1, a2 = (self.chans[lk.name].schedule if consume else self.chans[lk.name].preview)(sent / self.rate)
        u = _usable(np.fmin(a1, a2), self.rate)
        u[is_step] = np.maximum(u[is_step], sent[is_step] + 1)
        return u, sent, is_step


def _first_steps(ready_tick: np.ndarray, idle: np.ndarray) -> np.ndarray:
    """The first step without estimates: ready and the own measurement fresh."""
    T, n = idle.shape
    r, s = ready_tick, np.full(n, T)
    for i in range(n):
        ok = np.flatnonzero(~idle[r[i] :, i]) if r[i] < T else []
        s[i] = r[i] + ok[0] if len(ok) else T
    return s


def _reach(sends: EstimateSends, lk: Link, s_j: int):
    """The earliest usable tick among the estimates sent by each tick, with the send ticks
    (previewed, so no draws are made), if the sender first steps at s_j."""
    u, sent, _ = sends.usable(lk, s_j, False)
    return (np.minimum.accumulate(u) if u.size else u, sent)


def _heard(reach, k: int) -> bool:
    """Whether some estimate of a link is usable at tick k."""
    cm, sent = reach
    last = int(np.searchsorted(sent, k, side="right")) - 1
    return last >= 0 and cm[last] <= k


def _first_steps_estimated(ln: LinkSet, sends: EstimateSends, ready_tick: np.ndarray, idle: np.ndarray):
    """The first step with estimates: forward in time, s_i needs a usable estimate of each
    neighbour, and a neighbour's estimates depend on its own first step."""
    T, n = idle.shape
    r, s = ready_tick, np.full(n, T)
    reach = {}
    for lk in ln.estimate:
        reach[lk.name] = _reach(sends, lk, T)
    pending = {i for i in range(n) if r[i] < T}
    k = int(r.min()) if n else T
    while pending and k < T:
        started = [
            i
            for i in sorted(pending)
            if r[i] <= k and not idle[k, i] and all(_heard(reach[lk.name], k) for lk in ln.estimate_into[i])
        ]
        for i in started:
            s[i] = k
            pending.discard(i)
            for lk in ln.estimate:
                if lk.sender == i:
                    reach[lk.name] = _reach(sends, lk, k)
        k += 1
    return s


def _estimate_samples(ln: LinkSet, sends: EstimateSends, first_step: np.ndarray, so: np.ndarray):
    """The estimate samples held (T, W), the seq each step sends (T, n), and per sender
    the tick each estimate's data is of: the tick it was sent at, or before the first
    step the tick of the state it started from."""
    T, n = so.shape
    sw_list, est_sent, est_step = [], {}, {}
    for lk in ln.estimate:
        u, sent, is_step = sends.usable(lk, first_step[lk.sender], True)
        sw_list.append(_newest(u, T))
        est_sent[lk.sender], est_step[lk.sender] = sent, is_step
    sw = np.stack(sw_list, axis=1) if ln.estimate else np.zeros((T, 0), np.int64)
    w_seq = np.zeros((T, n), dtype=np.int64)
    for j, sent in est_sent.items():
        w_seq[sent[est_step[j]], j] = np.flatnonzero(est_step[j])
    data_tick = {}
    for j, sent in est_sent.items():
        data = sent.copy()
        data[~est_step[j]] = so[sent[~est_step[j]], j]
        data_tick[j] = data
    return sw, w_seq, data_tick


def _estimate_ages(ln: LinkSet, sw: np.ndarray, data_tick: dict, now: np.ndarray, rate: float) -> np.ndarray:
    """(T, W): the age of each estimate held, from the tick its data is of (NaN: none)."""
    T = now.size
    ages = []
    for e, lk in enumerate(ln.estimate):
        data = data_tick[lk.sender]
        if data.size == 0:
            ages.append(np.full(T, np.nan))
        else:
            ages.append(_age(now, rate, sw[:, e : e + 1], data[np.maximum(sw[:, e : e + 1], 0)])[:, 0])
    return np.stack(ages, axis=1) if ln.estimate else np.zeros((T, 0))


def _commands(ln: LinkSet, chans: dict, active: np.ndarray, now: np.ndarray, rate: float, cmd_timeout: float):
    """Commands: one per step that is not idle.  Returns, per tick and follower, the
    command the plant holds (its index among the follower's), the tick it was sent at
    (-1: none yet), and whether the plant applies the safe command instead."""
    T, n = active.shape
    cmd_tick = np.full((T, n), -1, dtype=np.int64)
    fallback = np.ones((T, n), dtype=bool)
    cmd_used = np.full((T, n), -1, dtype=np.int64)
    for i, lk in enumerate(ln.command):
        sent = np.flatnonzero(active[:, i])
        a1, a2 = chans[lk.name].schedule(sent / rate)
        arr = np.fmin(a1, a2)
        newest = _newest_arrived(arr, rate, T)
        cmd_used[:, i] = newest
        ok = newest >= 0
        cmd_tick[ok, i] = sent[newest[ok]]
        fallback[ok, i] = now[ok] - arr[newest[ok]] > cmd_timeout  # the plant's watchdog
    fallback[cmd_tick < 0] = True
    return cmd_used, cmd_tick, fallback


class StaleWeights:
    """Each row's weights, per stale pattern (nominal when nothing is stale), cached:
    ``(ws, ps, ww, pw)``, the neighbour-state (E,) and pinning (n,) weights of the state
    brackets and those of the estimator's, from :meth:`controller.Graph.row_weights`."""

    def __init__(self, g, policy: str, estimated: bool, ln: LinkSet, stale_s, stale_l, stale_w, w_pos: dict):
        self.g, self.policy, self.estimated, self.ln, self.w_pos = g, policy, estimated, ln, w_pos
        self.stale_s, self.stale_l, self.stale_w = stale_s, stale_l, stale_w  # (T, E), (T, n), (T, W)
        any_stale = stale_l.copy()  # (T, n): some input stale
        for e, lk in enumerate(ln.neighbour):
            any_stale[:, lk.receiver] |= stale_s[:, e]
        for e, lk in enumerate(ln.estimate):
            any_stale[:, lk.receiver] |= stale_w[:, e]
        self.any_stale = any_stale
        self.nominal_ws = np.array([g.weight(lk.receiver, lk.sender) for lk in ln.neighbour], dtype=float)
        self.nominal_ps = g.pinning.astype(float).copy()
        self.nominal = (self.nominal_ws, self.nominal_ps, self.nominal_ws, self.nominal_ps)
        self.cache: dict = {}

    def weights(self, k: int):
        """``(ws, ps, ww, pw)`` at tick k."""
        rows = np.flatnonzero(self.any_stale[k])
        if rows.size == 0:
            return self.nominal
        stale_s, stale_l, stale_w = self.stale_s, self.stale_l, self.stale_w
        key = (rows.tobytes(), stale_s[k].tobytes(), stale_l[k].tobytes(), stale_w[k].tobytes())
        if key not in self.cache:
            self.cache[key] = self._stale_row_weights(k, rows)
        return self.cache[key]

    def _stale_row_weights(self, k: int, rows: np.ndarray):
        g, policy, s_links, w_pos = self.g, self.policy, self.ln.neighbour, self.w_pos
        ws, ps, ww, pw = self.nominal_ws.copy(), self.nominal_ps.copy(), self.nominal_ws.copy(), self.nominal_ps.copy()
        for i in rows:
            lf = not self.stale_l[k, i]
            es = [e for e, lk in enumerate(s_links) if lk.receiver == i]
            a, b = g.row_weights(i, {s_links[e].sender: not self.stale_s[k, e] for e in es}, lf, policy)
            ws[es], ps[i] = [a[s_links[e].sender] for e in es], b
            if self.estimated:
                fresh_w = {lk.sender: not self.stale_w[k, w_pos[lk.name]] for lk in self.ln.estimate_into[i]}
                a, b = g.row_weights(i, fresh_w, lf, policy)
                ww[es], pw[i] = [a[s_links[e].sender] for e in es], b
        return ws, ps, ww, pw


@dataclass(eq=False)
class Schedule:
    """Everything about a run that is known before its loop (T ticks, n followers, E
    neighbour-state links, W estimate links).  Samples are the sender's sequence number
    (for states: the tick), -1 where nothing is held yet."""

    links: LinkSet  # the run's links, grouped
    channels: dict  # link name -> its seeded channel (all its draws made)
    now: np.ndarray  # (T,) the time of each tick [s]
    timeout: float  # controller.stale_timeout_s [s]
    state_sample: dict  # link name -> (T,) newest sample of a state/leader link held
    own_sample: np.ndarray  # (T, n) the own state follower i holds at tick k
    leader_sample: np.ndarray  # (T, n) the leader state i holds (-1 also where it has no leader link)
    neighbour_sample: np.ndarray  # (T, E) the neighbour state link e's receiver holds
    neighbour_row: np.ndarray  # (E,) link e's receiver (the row of its bracket term)
    neighbour_agent: np.ndarray  # (E,) link e's sender
    pinned: np.ndarray  # (n,) b_i > 0
    ready_tick: np.ndarray  # (n,) the first tick i has heard its whole graph row (T: never)
    idle: np.ndarray  # (T, n) i's own measurement is stale: it holds (no step, no command)
    first_step: np.ndarray  # (n,) the first tick i steps: inputs complete, own measurement fresh (T: never)
    active: np.ndarray  # (T, n) the ticks i steps
    estimate_sample: np.ndarray  # (T, W) the estimate (seq) link e's receiver holds
    estimate_seq: np.ndarray  # (T, n) the seq of the estimate a step of i at tick k sends
    neighbour_estimate_sample: np.ndarray  # (T, E) the estimate held from link e's sender (its "/w" link)
    own_age: np.ndarray  # (T, n) age [s] of the own state held (NaN: none)
    leader_age: np.ndarray  # (T, n) age [s] of the leader state held
    neighbour_age: np.ndarray  # (T, E) age [s] of the neighbour state held
    estimate_age: np.ndarray  # (T, W) age [s] of the estimate held: of its data, see _estimate_samples
    weights: StaleWeights  # the rows' weights per stale pattern; .any_stale (T, n)
    command_sample: np.ndarray  # (T, n) the command (index among i's) the plant holds
    command_tick: np.ndarray  # (T, n) the tick the held command was sent at (-1: none yet)
    fallback: np.ndarray  # (T, n) the plant applies the safe command: none yet, or its watchdog


def make_schedule(sc: Scenario) -> Schedule:
    """Schedule every link of ``sc`` over its seeded channels, for the whole run."""
    n, T, rate, estimated = sc.n, sc.ticks, sc.rate_hz, sc.estimated
    timeout = sc.stale.timeout_s
    every = links(sc.graph, estimated)
    chans = make_channels(every, sc.network)
    ln = _link_set(every, n)
    ticks = np.arange(T, dtype=np.int64)
    now = ticks / rate
    src = _state_samples(every, chans, now, rate)
    so, sl, ss = _held_states(ln, src, n, T)
    r = _ready_ticks(ln, so, sl, ss, T)
    # ages (the time a sample is of: its tick; an estimate's: the tick it was sent at, or
    # before the first step the tick of the state it started from)
    age_o = _age(now, rate, so, so)
    idle = age_o > timeout  # own measurement stale: the follower holds (no step)
    sends = EstimateSends(r, idle, chans, rate)
    s = _first_steps_estimated(ln, sends, r, idle) if estimated else _first_steps(r, idle)
    active = (ticks[:, None] >= s[None, :]) & ~idle
    sw, w_seq, data_tick = _estimate_samples(ln, sends, s, so)
    age_l, age_s = _age(now, rate, sl, sl), _age(now, rate, ss, ss)
    age_w = _estimate_ages(ln, sw, data_tick, now, rate)
    w_pos = {lk.name: e for e, lk in enumerate(ln.estimate)}
    weights = StaleWeights(
        sc.graph, sc.stale.policy, estimated, ln, age_s > timeout, age_l > timeout, age_w > timeout, w_pos
    )
    cmd_used, cmd_tick, fallback = _commands(ln, chans, active, now, rate, sc.guard.command_timeout_s)
    if estimated:
        sw_of_s = sw[:, np.array([w_pos[lk.name + "/w"] for lk in ln.neighbour], dtype=np.int64)]
    else:
        sw_of_s = np.zeros((T, len(ln.neighbour)), np.int64)
    return Schedule(
        links=ln,
        channels=chans,
        now=now,
        timeout=timeout,
        state_sample=src,
        own_sample=so,
        leader_sample=sl,
        neighbour_sample=ss,
        neighbour_row=np.array([lk.receiver for lk in ln.neighbour], dtype=np.int64),
        neighbour_agent=np.array([lk.sender for lk in ln.neighbour], dtype=np.int64),
        pinned=sc.graph.pinning > 0,
        ready_tick=r,
        idle=idle,
        first_step=s,
        active=active,
        estimate_sample=sw,
        estimate_seq=w_seq,
        neighbour_estimate_sample=sw_of_s,
        own_age=age_o,
        leader_age=age_l,
        neighbour_age=age_s,
        estimate_age=age_w,
        weights=weights,
        command_sample=cmd_used,
        command_tick=cmd_tick,
        fallback=fallback,
    )
