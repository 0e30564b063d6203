"""``smdob sim`` with an impaired network, in virtual time (issue 4, first part).

A :class:`VirtualNetwork` stands in for zenoh: it takes ``publish`` calls from the very
code the networked controllers run (:class:`lab.controller_node._Follower`), sends each
message over one impaired :class:`transport.impairment.Channel` per receiving edge, and
hands each receiver the newest message delivered by tick k (a message arriving at time
a is usable from the first tick at or after a; older sequence numbers arriving late are
dropped, as the inbox drops them).  The plant publishes states and applies the newest
delivered command of each follower with zero-order hold, the safe command before the
first.  With an ideal network this computes what ``smdob sim`` computes (a test checks it).

Channels (SPEC of issue 4): ``sensor`` (a follower's own state), ``neighbour`` (state and
leader-velocity estimate of j to the controller of i), ``command`` (controller to plant),
``leader`` (the leader's state).
"""
from __future__ import annotations

import heapq
import math
import time

import numpy as np

from transport import keys
from transport.impairment import Channel
from transport.messages import Message

from .controller_node import _Follower, subscriptions
from .runner import Trajectories, build_plant
from .scenario import Scenario

RUN = "sim"


class _Edge:
    def __init__(self, channel: Channel, rate_hz: float):
        self.channel, self.rate_hz = channel, rate_hz
        self.inflight: list = []
        self.latest: Message | None = None

    def send(self, msg: Message, t: float) -> None:
        for arrives in self.channel.send(t, msg.seq):
            tick = math.ceil(arrives * self.rate_hz - 1e-9)
            heapq.heappush(self.inflight, (tick, msg.seq, id(msg), msg))

    def deliver(self, k: int) -> None:
        while self.inflight and self.inflight[0][0] <= k:
            _, seq, _, msg = heapq.heappop(self.inflight)
            if self.latest is None or seq > self.latest.seq:
                self.latest = msg


class VirtualNetwork:
    """Keys to receiving edges; the ``publish`` of :class:`transport.node.Node`, in virtual time."""

    def __init__(self, sc: Scenario):
        self.sc, self.rate_hz = sc, sc.rate_hz
        self.net = sc.network
        self._edges: dict[str, list[tuple[str, _Edge]]] = {}
        self._by_receiver: dict[tuple[str, str], _Edge] = {}
        self._seq: dict[str, int] = {}
        self._seeds = np.random.SeedSequence(self.net["seed"])
        self.t = 0.0

    def subscribe(self, receiver: str, key: str, channel: str, label: str) -> None:
        model = self.net["channels"][channel]
        edge = _Edge(Channel(f"{channel}:{label}", model, self._seeds.spawn(1)[0]), self.rate_hz)
        self._edges.setdefault(key, []).append((receiver, edge))
        self._by_receiver[(receiver, key)] = edge

    def publish(self, key, kind, agent, tick, t, arrays, scalars=None) -> int:
        seq = self._seq.get(key, 0)
        self._seq[key] = seq + 1
        msg = Message(kind, agent, seq, tick, t, int(round(self.t * 1e9)),
                      {k: np.array(v, dtype=float, copy=True) for k, v in arrays.items()}, dict(scalars or {}))
        for _, edge in self._edges.get(key, ()):
            edge.send(msg, self.t)
        return msg.stamp_ns

    def deliver(self, k: int) -> None:
        for edges in self._edges.values():
            for _, edge in edges:
                edge.deliver(k)

    def latest(self, receiver: str, key: str) -> Message | None:
        edge = self._by_receiver.get((receiver, key))
        return edge.latest if edge is not None else None

    def edges(self):
        return [edge for edges in self._edges.values() for _, edge in edges]


def _channel_of(key: str, own: str) -> str:
    if key.endswith("/leader/state"):
        return "leader"
    return "sensor" if key == own else "neighbour"


def simulate_network(sc: Scenario) -> tuple[Trajectories, dict]:
    """Run ``sc`` over its ``[network]`` in virtual time; returns the trajectories and the
    realised impairment per edge (loss rate, delay quantiles, next to the configured ones)."""
    wall0 = time.perf_counter()
    n, m, ticks, rate = sc.n, sc.m, sc.ticks, sc.rate_hz
    vnet = VirtualNetwork(sc)
    plant = build_plant(sc)
    followers = [_Follower(sc, RUN, i) for i in range(n)]
    for f in followers:
        me = f"controller-{f.i + 1}"
        for key, _, agent in subscriptions(sc, RUN, f.i):
            vnet.subscribe(me, key, _channel_of(key, f.own_key), f"{agent}->{f.i + 1}")
        vnet.subscribe("plant", f.cmd_key, "command", f"{f.i + 1}->plant")
    safe = np.full((n, m), sc.plant_net["safe_command"])
    held = safe.copy()
    theorem11 = sc.protocol.protocol == "theorem11"
    rec = {name: np.full((ticks + 1 if name in ("x", "v") else ticks, n, m), np.nan)
           for name in ("x", "v", "vr", "u", "sliding", *(["dh_hat"] if theorem11 else []),
                        *(["w"] if sc.leader_velocity.mode == "estimated" else []))}
    x0s, v0s = np.full((ticks + 1, m), np.nan), np.full((ticks + 1, m), np.nan)
    bound = sc.divergence_bound
    k = 0
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(ticks):
            vnet.t = k / rate
            x0, v0 = plant.leader_state()
            rec["x"][k], rec["v"][k], x0s[k], v0s[k] = plant.x, plant.v, x0, v0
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
                if f.estimated and not f.lve.started:
                    f.start_estimate(vnet, got[f.own_key], got.get(f.leader_key))
            vnet.deliver(k)                              # the starts, over links without delay
            for f in followers:
                me = f"controller-{f.i + 1}"
                if f.i not in views:
                    continue
                got = views[f.i]
                own, leader = got[f.own_key], got.get(f.leader_key)
                est = {j: vnet.latest(me, key) for j, key in f.est_keys.items()}
                if any(msg is None for msg in est.values()):
                    continue
                w_used = f.lve.w[0].copy() if f.estimated else None
                f.step(vnet, k, own, {j: got[key] for j, key in f.nbr_keys.items()}, leader, est)
                f.tel.clear()                            # recorded here instead
                rec["vr"][k, f.i], rec["sliding"][k, f.i] = f.proto.command[0], f.proto.sliding[0]
                if theorem11:
                    rec["dh_hat"][k, f.i] = f.proto.dh_hat[0]
                if w_used is not None:
                    rec["w"][k, f.i] = w_used
            vnet.deliver(k)                              # commands of this tick, if they arrive now
            for f in followers:
                msg = vnet.latest("plant", f.cmd_key)
                if msg is not None:
                    held[f.i] = msg.arrays["vr"]
            plant.step(held)
            rec["u"][k] = plant.u
            if k % 64 == 63 and not (np.abs(plant.x).max() <= bound and np.abs(plant.v).max() <= bound):
                k += 1
                break
        else:
            k = ticks
        if k == ticks:
            x0, v0 = plant.leader_state()
            rec["x"][k], rec["v"][k], x0s[k], v0s[k] = plant.x, plant.v, x0, v0
    t = np.arange(ticks + 1) / rate
    x0s[:], v0s[:] = sc.leader.positions(t), sc.leader.velocities(t)
    vr = rec["vr"]
    clipped = sc.plant["saturation"].clipped(vr)      # a NaN (no command that tick) is not clipped
    tr = Trajectories(t=t, x=rec["x"], v=rec["v"], x0=x0s, v0=v0s, dh=sc.plant["unmatched"].values(t),
                      vr=vr, u=rec["u"], clipped=clipped, sliding=rec["sliding"], dh_hat=rec.get("dh_hat"),
                      w=rec.get("w"), ticks_run=k, wall_s=time.perf_counter() - wall0)
    report = {e.channel.name: {**e.channel.realised(), "configured": _describe(e.channel.model)}
              for e in vnet.edges()}
    return tr, report


def _describe(model) -> dict:
    return {"delay_s": model.delay_s, "jitter_s": model.jitter_s, "jitter": model.jitter, "loss": model.loss,
            "burst": None if model.burst is None else {"p": model.burst.p, "r": model.burst.r,
                                                       "loss_good": model.burst.loss_good,
                                                       "loss_bad": model.burst.loss_bad,
                                                       "stationary_loss": model.burst.stationary_loss},
            "duplicate": model.duplicate, "reorder": model.reorder}
