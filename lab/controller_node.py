"""``smdob controller --agent I[,J...]``: one follower's controller (or a few) as a process.

Each hosted follower i subscribes to exactly its graph row: its own state, the states
of its in-neighbours (``a_ij > 0``), the leader's state when ``b_i > 0`` (or for
everyone in ``broadcast`` leader-velocity mode), and in ``estimated`` mode its
in-neighbours' leader-velocity estimates.  It steps the same protocol objects as
``smdob sim`` on ``(1, m)`` arrays and publishes its command, its own leader-velocity
estimate and batched telemetry.

Real time: a fixed-rate loop reads the newest samples without blocking.  Lockstep:
tick k waits for the samples of tick k, so the run reproduces ``smdob sim`` exactly.
"""
from __future__ import annotations

import time
from collections import defaultdict

import numpy as np

from controller import LeaderVelocityEstimator, make_protocol
from transport import keys
from transport.loop import FixedRateLoop, quantiles
from transport.stats import Recent
from transport.node import Node

from .plant_node import telemetry_batch
from .scenario import Scenario


# At most this much real time is stepped through after a stall: a step is about 30 us,
# so the few-hundred-millisecond stalls of these machines cost a few ms to catch up.
CATCH_UP_S = 1.0


def subscriptions(sc: Scenario, run: str, i: int) -> list[tuple[str, str, int]]:
    """``(key, kind, agent)`` that follower ``i`` (0-based) subscribes to: exactly its graph row."""
    g = sc.graph
    subs = [(keys.state(run, i + 1), "state", i + 1)]
    subs += [(keys.state(run, j + 1), "state", j + 1) for j in g.in_neighbours(i)]
    if g.pinned(i) or sc.leader_velocity.mode == "broadcast":
        subs.append((keys.leader(run), "leader", 0))
    if sc.leader_velocity.mode == "estimated":
        subs += [(keys.leader_estimate(run, j + 1), "leader_estimate", j + 1) for j in g.in_neighbours(i)]
    return subs


class _Follower:
    """The control law of one follower, fed from its subscriptions."""

    def __init__(self, sc: Scenario, run: str, i: int):
        self.sc, self.i, self.m = sc, i, sc.m
        self.run = run
        shape = (1, sc.m)
        self.proto = make_protocol(sc.protocol, sc.plant["dynamics"].subset([i]).f, shape)
        self.estimated = sc.leader_velocity.mode == "estimated"
        self.lve = LeaderVelocityEstimator(sc.leader_velocity, sc.rate_hz, shape) if self.estimated else None
        self.pinned = sc.graph.pinned(i)
        self.needs_leader = self.pinned or not self.estimated
        self.nbrs = sc.graph.in_neighbours(i)
        self.own_key = keys.state(run, i + 1)
        self.nbr_keys = {j: keys.state(run, j + 1) for j in self.nbrs}
        self.est_keys = {j: keys.leader_estimate(run, j + 1) for j in self.nbrs} if self.estimated else {}
        self.leader_key = keys.leader(run)
        self.cmd_key, self.est_key, self.tel_key = (keys.cmd(run, i + 1), keys.leader_estimate(run, i + 1),
                                                    keys.telemetry(run, i + 1))
        self.tel = defaultdict(list)
        self.last_own_seq = -1
        self.last_k = None       # loop tick of the last step (real time)
        self.reused = 0          # steps on a measurement already used
        self.caught_up = 0       # extra steps run after a stall, to keep the observers' clock
        self.lost = 0            # periods beyond the catch-up cap, not stepped
        self.idle = 0            # ticks not stepped: own measurement stale
        self.stale_inputs = 0    # stale inputs summed over steps (neighbours, estimates, leader)
        self.has_stepped = False
        self.stepped = 0         # periods the step objects advanced (real time)

    def state_keys(self) -> list[str]:
        return [self.own_key, *self.nbr_keys.values(), *([self.leader_key] if self.needs_leader else [])]

    def step(self, node: Node, k: int, own, nbr, leader, est, publish: bool = True,
             ages: dict[str, float] | None = None) -> None:
        """One period from the messages given; publishes estimate, command and telemetry
        (``publish=False``: a catch-up period after a stall, state advanced only).

        ``ages`` (seconds, per key) drive the stale policy (``controller.stale_*``): a
        neighbour's or the leader's sample older than the timeout is stale and, under
        ``drop``, leaves the row (:meth:`controller.Graph.row_weights`).  An own
        measurement that old is the callers' business (:meth:`idle`): they do not step.
        """
        g, i = self.sc.graph, self.i
        timeout, policy = self.sc.stale["timeout_s"], self.sc.stale["policy"]
        ages = ages or {}
        fresh = (lambda key: ages.get(key, 0.0) <= timeout)
        leader_fresh = fresh(self.leader_key)
        wx, bx = g.row_weights(i, {j: fresh(key) for j, key in self.nbr_keys.items()}, leader_fresh, policy)
        x, v = own.arrays["x"][None], own.arrays["v"][None]
        x0 = leader.arrays["x0"] if leader is not None and self.pinned else None
        v0 = leader.arrays["v0"] if leader is not None else None
        ex = g.row_disagreement(i, x[0], {j: m.arrays["x"] for j, m in nbr.items()}, x0, wx, bx)[None]
        evc = g.row_disagreement(i, v[0], {j: m.arrays["v"] for j, m in nbr.items()},
                                 v0 if self.pinned else None, wx, bx)[None]
        t = k / self.sc.rate_hz
        if self.estimated:
            ww, bw = g.row_weights(i, {j: fresh(key) for j, key in self.est_keys.items()}, leader_fresh, policy)
            v_ff = self.lve.w.copy()
            ew = g.row_disagreement(i, v_ff[0], {j: m.arrays["w"] for j, m in est.items()},
                                    v0 if self.pinned else None, ww, bw)
            self.lve.step(ew[None])
            if publish:   # the neighbours need it for the next tick: send it before the command
                node.publish(self.est_key, "leader_estimate", i + 1, k + 1, t, {"w": self.lve.w[0]})
        else:
            v_ff = v0[None]
        vr = self.proto.step(x, v, ex, evc, v_ff)
        stale = sum(not fresh(key) for key in (*self.nbr_keys.values(), *self.est_keys.values(),
                                                *([self.leader_key] if self.needs_leader else [])))
        self.stale_inputs += stale
        self.has_stepped = True
        if not publish:
            return
        node.publish(self.cmd_key, "cmd", i + 1, k, t, {"vr": vr[0]},
                     {"state_tick": own.tick, "state_stamp_ns": own.stamp_ns})
        self.tel["ticks"].append(float(own.tick))
        self.tel["vr"].append(vr[0].copy())
        self.tel["sliding"].append(self.proto.sliding[0].copy())
        if self.proto.dh_hat is not None:
            self.tel["dh_hat"].append(self.proto.dh_hat[0].copy())
        if self.estimated:
            self.tel["w"].append(v_ff[0])
        self.tel["age_max"].append(max(ages.values(), default=0.0))
        self.tel["stale"].append(float(stale))

    def idle_now(self, ages: dict[str, float]) -> bool:
        """True when the own measurement is older than ``controller.stale_timeout_s``: the
        follower then holds (no step, no command, no estimate; counted), so that its
        integrators do not wind up on a frozen measurement, and the plant's watchdog
        falls back to the safe command.  The next step after an idle spell is one
        period, not a catch-up of the spell."""
        idle = ages.get(self.own_key, 0.0) > self.sc.stale["timeout_s"]
        self.idle += idle
        return idle

    def start_estimate(self, node: Node, own, leader) -> None:
        """The ``measured`` start of the estimate: v0 when pinned, else the own velocity.

        Until the follower's first step it is published again at every call (once a
        tick), unchanged: sent only once, a lost first estimate on a cycle of the graph
        would keep every follower on that cycle waiting for the others forever."""
        if not self.estimated or self.has_stepped:
            return
        if not self.lve.started:
            w0 = leader.arrays["v0"] if self.pinned else own.arrays["v"]
            self.lve.start(np.asarray(w0)[None])
        node.publish(self.est_key, "leader_estimate", self.i + 1, own.tick, own.tick / self.sc.rate_hz,
                     {"w": self.lve.w[0]})

    def flush(self, node: Node, force: bool = False) -> None:
        batch = telemetry_batch(self.sc.rate_hz)
        if self.tel["ticks"] and (force or len(self.tel["ticks"]) >= batch):
            arrays = {name: np.array(vals, dtype=float) for name, vals in self.tel.items()}
            tick0 = int(arrays["ticks"][0])
            node.publish(self.tel_key, "telemetry", self.i + 1, tick0, tick0 / self.sc.rate_hz, arrays)
            self.tel.clear()


def warm_up(sc: Scenario, i: int) -> None:
    """Step a scratch copy of follower i's objects once, so that the compiled kernels are
    loaded before the first real sample (loading them takes a few hundred ms)."""
    scratch = _Follower(sc, "warmup", i)
    z = np.zeros((1, sc.m))
    if scratch.estimated:
        scratch.lve.start(z)
        scratch.lve.step(z)
    scratch.proto.step(z, z, z, z, z)
    sc.graph.row_disagreement(i, z[0], {j: z[0] for j in scratch.nbrs}, z[0])


def _phase_locked_start(node: Node, own_key: str, period: float, timeout: float) -> float | None:
    """The loop's first deadline: just after a measurement arrives, in ``time.perf_counter`` time.

    The plant publishes at its own fixed rate on the same clock, so a controller whose
    ticks fall ``margin`` after the plant's samples arrive uses each one fresh instead
    of up to a period late (at 100 Hz that is 8 ms of waiting saved).  The plant starts
    only when every process is ready, so the first sample may take a while; ``None``
    (start now) when none comes within ``timeout``.
    """
    margin = min(0.5 * period, 0.002)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not node.stop.is_set():
        node.inbox.poll()
        item = node.inbox.latest(own_key)
        if item is not None:
            arrival_perf = time.perf_counter() - (time.time_ns() - item[1]) / 1e9
            return arrival_perf + margin
        time.sleep(min(period, 0.001))
    return None


def run_controllers(sc: Scenario, node: Node, agents: list[int], *, lockstep: bool, expect: list[str],
                    report_path=None, ready_timeout: float = 60.0) -> int:
    run, m = node.run, sc.m
    for i in agents:
        warm_up(sc, i)
    followers = [_Follower(sc, run, i) for i in agents]
    if sc.network is not None and not lockstep:     # the delay lines of this process's links
        from .netsim import links, make_channels
        chans = make_channels(sc)
        for lk in links(sc, run):
            if lk.receiver in agents:
                node.inbox.impair(lk.key, chans[lk.name])
    for f in followers:
        for key, kind, agent in subscriptions(sc, run, f.i):
            if key in node.inbox.keys:
                continue                       # two hosted followers may share a neighbour
            shapes = {"x": (m,), "v": (m,), "x0": (m,), "v0": (m,), "w": (m,)}
            node.inbox.subscribe(key, kind, agent, shapes)
        for key in (f.cmd_key, f.est_key, f.tel_key):
            node.publisher(key)
    if not node.handshake(expect, ready_timeout):
        return node.handshake_failed(report_path)

    ages, nets, waits = defaultdict(Recent), defaultdict(Recent), defaultdict(Recent)   # bounded

    def gather(f: _Follower, item_of, now):
        """``(own, neighbours, leader, estimates)`` of follower f, noting each sample's age,
        network time and waiting time; ``item_of(key)`` is ``(message, arrival_ns)``."""
        def note(key):
            msg, arrival = item_of(key)
            ages[key].append((now - msg.stamp_ns) / 1e9)
            nets[key].append((arrival - msg.stamp_ns) / 1e9)
            waits[key].append((now - arrival) / 1e9)
            return msg
        return (note(f.own_key), {j: note(key) for j, key in f.nbr_keys.items()},
                note(f.leader_key) if f.needs_leader else None,
                {j: note(key) for j, key in f.est_keys.items()})

    loop = FixedRateLoop(sc.rate_hz)
    cap = max(1, int(round(CATCH_UP_S * sc.rate_hz)))
    wall0 = time.perf_counter()
    inbox = node.inbox
    k = 0
    plant_present, plant_outages = True, 0
    if not lockstep:
        loop.start(_phase_locked_start(node, followers[0].own_key, loop.period, ready_timeout))
    while not node.stop.is_set():
        if lockstep:
            need = [key for f in followers for key in f.state_keys()]
            if not node.wait_until(lambda: all(inbox.find(key, k) for key in need), timeout=1e9):
                break
            for f in followers:
                f.start_estimate(node, inbox.find(f.own_key, k)[0],
                                 inbox.find(f.leader_key, k)[0] if f.needs_leader else None)
            need_est = [key for f in followers for key in f.est_keys.values()]
            if not node.wait_until(lambda: all(inbox.find(key, k) for key in need_est), timeout=1e9):
                break
            now = time.time_ns()
            for f in followers:
                f.step(node, k, *gather(f, lambda key: inbox.find(key, k), now))
                f.flush(node)
            k += 1
        else:
            k = loop.wait()
            present = "plant" in node._seen["alive"]      # its liveliness token (a set lookup, no copy)
            if plant_present and not present:
                plant_outages += 1                 # noticed ~3 ms after the plant died; we hold
            plant_present = present
            inbox.poll()
            now = time.time_ns()
            for f in followers:
                items = {key: inbox.latest(key) for key in f.state_keys()}
                if any(item is None for item in items.values()):
                    continue                       # not everything heard yet: hold
                own_item = items[f.own_key]
                f.start_estimate(node, own_item[0], items[f.leader_key][0] if f.needs_leader else None)
                est_items = {j: inbox.latest(key) for j, key in f.est_keys.items()}
                if any(item is None for item in est_items.values()):
                    continue
                f.reused += own_item[0].seq == f.last_own_seq
                f.last_own_seq = own_item[0].seq
                items.update((f.est_keys[j], item) for j, item in est_items.items())
                own, nbr, leader, est = gather(f, items.__getitem__, now)
                age = {key: (now - item[0].stamp_ns) / 1e9 for key, item in items.items()}
                if f.idle_now(age):
                    f.last_k = None                # resume with one period, not the spell
                    continue
                # The step objects are fixed-rate: one step is one period.  After a stall
                # the loop skipped periods; stepping once would leave the observers' clock
                # behind the plant's, so the skipped periods are stepped too (on the newest
                # samples, up to CATCH_UP_S), and only the last one publishes.
                steps = 1 if f.last_k is None else k - f.last_k
                if steps > cap:
                    f.lost += steps - cap
                    steps = cap
                f.caught_up += steps - 1
                for _ in range(steps - 1):
                    f.step(node, k, own, nbr, leader, est, publish=False, ages=age)
                f.step(node, k, own, nbr, leader, est, ages=age)
                f.stepped += steps
                f.last_k = k
                f.flush(node)
    for f in followers:
        f.flush(node, force=True)
    timing = loop.report() if not lockstep else {"ticks_run": k, "lockstep": True}
    timing["wall_s"] = time.perf_counter() - wall0
    node.write_report(report_path, {
        "role": "controller", "agents": [i + 1 for i in agents], "timing": timing,
        "steps": {str(f.i + 1): {"stepped": f.stepped, "stale_measurement": f.reused, "caught_up": f.caught_up,
                                 "lost": f.lost, "idle": f.idle, "stale_inputs": f.stale_inputs}
                  for f in followers},
        "plant_outages": plant_outages,
        "subscribed": node.inbox.keys,
        "edges": {key: {"age_s": quantiles(ages[key]), "network_s": quantiles(nets[key]),
                        "waiting_s": quantiles(waits[key])} for key in node.inbox.keys},
    })
    return 0
