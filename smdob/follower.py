"""The follower controller: one follower's control law fed from its subscriptions.

Both the controller process (:mod:`smdob.nodes.controller`) and the message-by-message
virtual network (:mod:`smdob.sim.network.reference`) run this class, so the two compute
the same commands from the same messages.  It steps the same protocol objects as the
in-process batch, on ``(1, m)`` arrays, applies the stale-data policy, and publishes its
command, its own leader-velocity estimate and batched telemetry.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Protocol

import numpy as np

from controller import LeaderVelocityEstimator, make_protocol
from transport import keys

from .scenario import Scenario
from .wiring import telemetry_batch


class Publisher(Protocol):
    def publish(
        self, key: str, kind: str, agent: int, tick: int, t: float, arrays: dict, scalars: dict | None = None
    ) -> int: ...


class Follower:
    """The control law of one follower, fed from the messages of its graph row.

    ``publisher`` arguments are anything with the ``publish`` of
    :class:`transport.node.Node` (a zenoh node, or :class:`transport.virtual.VirtualNetwork`).
    """

    def __init__(self, sc: Scenario, run: str, i: int):
        self.sc, self.i, self.m = sc, i, sc.m
        self.run = run
        shape = (1, sc.m)
        self.proto = make_protocol(sc.protocol, sc.plant.dynamics.subset([i]).f, shape)
        self.estimated = sc.estimated
        self.lve = LeaderVelocityEstimator(sc.leader_velocity, sc.rate_hz, shape) if self.estimated else None
        self.pinned = sc.graph.pinned(i)
        self.needs_leader = self.pinned or not self.estimated
        self.nbrs = sc.graph.in_neighbours(i)
        self.own_key = keys.state(run, i + 1)
        self.nbr_keys = {j: keys.state(run, j + 1) for j in self.nbrs}
        self.est_keys = {j: keys.leader_estimate(run, j + 1) for j in self.nbrs} if self.estimated else {}
        self.leader_key = keys.leader(run)
        self.cmd_key, self.est_key, self.tel_key = (
            keys.cmd(run, i + 1),
            keys.leader_estimate(run, i + 1),
            keys.telemetry(run, i + 1),
        )
        self.tel = defaultdict(list)
        self.last_own_seq = -1
        self.last_k = None  # loop tick of the last step (real time)
        self.reused = 0  # steps on a measurement already used
        self.caught_up = 0  # extra steps run after a stall, to keep the observers' clock
        self.lost = 0  # periods beyond the catch-up cap, not stepped
        self.idle = 0  # ticks not stepped: own measurement stale
        self.stale_inputs = 0  # stale inputs summed over steps (neighbours, estimates, leader)
        self.has_stepped = False
        self.stepped = 0  # periods the step objects advanced (real time)

    def state_keys(self) -> list[str]:
        return [self.own_key, *self.nbr_keys.values(), *([self.leader_key] if self.needs_leader else [])]

    def step(
        self, node: Publisher, k: int, own, nbr, leader, est, publish: bool = True, ages: dict[str, float] | None = None
    ) -> None:
        """One period from the messages given; publishes estimate, command and telemetry
        (``publish=False``: a catch-up period after a stall, state advanced only).

        ``ages`` (seconds, per key) drive the stale policy (``controller.stale_*``): a
        neighbour's or the leader's sample older than the timeout is stale and, under
        ``drop``, leaves the row (:meth:`controller.Graph.row_weights`).  An own
        measurement that old is the callers' business (:meth:`idle`): they do not step.
        """
        g, i = self.sc.graph, self.i
        timeout, policy = self.sc.stale.timeout_s, self.sc.stale.policy
        ages = ages or {}
        fresh = lambda key: ages.get(key, 0.0) <= timeout
        leader_fresh = fresh(self.leader_key)
        wx, bx = g.row_weights(i, {j: fresh(key) for j, key in self.nbr_keys.items()}, leader_fresh, policy)
        x, v = own.arrays["x"][None], own.arrays["v"][None]
        x0 = leader.arrays["x0"] if leader is not None and self.pinned else None
        v0 = leader.arrays["v0"] if leader is not None else None
        ex = g.row_disagreement(i, x[0], {j: m.arrays["x"] for j, m in nbr.items()}, x0, wx, bx)[None]
        evc = g.row_disagreement(
            i, v[0], {j: m.arrays["v"] for j, m in nbr.items()}, v0 if self.pinned else None, wx, bx
        )[None]
        t = k / self.sc.rate_hz
        if self.estimated:
            ww, bw = g.row_weights(i, {j: fresh(key) for j, key in self.est_keys.items()}, leader_fresh, policy)
            v_ff = self.lve.w.copy()
            ew = g.row_disagreement(
                i, v_ff[0], {j: m.arrays["w"] for j, m in est.items()}, v0 if self.pinned else None, ww, bw
            )
            self.lve.step(ew[None])
            if publish:  # the neighbours need it for the next tick: send it before the command
                node.publish(self.est_key, "leader_estimate", i + 1, k + 1, t, {"w": self.lve.w[0]})
        else:
            v_ff = v0[None]
        vr = self.proto.step(x, v, ex, evc, v_ff)
        stale = sum(
            not fresh(key)
            for key in (
                *self.nbr_keys.values(),
                *self.est_keys.values(),
                *([self.leader_key] if self.needs_leader else []),
            )
        )
        self.stale_inputs += stale
        self.has_stepped = True
        if not publish:
            return
        node.publish(
            self.cmd_key, "cmd", i + 1, k, t, {"vr": vr[0]}, {"state_tick": own.tick, "state_stamp_ns": own.stamp_ns}
        )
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
        idle = ages.get(self.own_key, 0.0) > self.sc.stale.timeout_s
        self.idle += idle
        return idle

    def start_estimate(self, node: Publisher, own, leader) -> None:
        """The ``measured`` start of the estimate: v0 when pinned, else the own velocity.

        Until the follower's first step it is published again at every call (once a
        tick), unchanged: sent only once, a lost first estimate on a cycle of the graph
        would keep every follower on that cycle waiting for the others forever."""
        if not self.estimated or self.has_stepped:
            return
        if not self.lve.started:
            w0 = leader.arrays["v0"] if self.pinned else own.arrays["v"]
            self.lve.start(np.asarray(w0)[None])
        node.publish(
            self.est_key, "leader_estimate", self.i + 1, own.tick, own.tick / self.sc.rate_hz, {"w": self.lve.w[0]}
        )

    def flush(self, node: Publisher, force: bool = False) -> None:
        batch = telemetry_batch(self.sc.rate_hz)
        if self.tel["ticks"] and (force or len(self.tel["ticks"]) >= batch):
            arrays = {name: np.array(vals, dtype=float) for name, vals in self.tel.items()}
            tick0 = int(arrays["ticks"][0])
            node.publish(self.tel_key, "telemetry", self.i + 1, tick0, tick0 / self.sc.rate_hz, arrays)
            self.tel.clear()


def warm_up(sc: Scenario, i: int) -> None:
    """Step a scratch copy of follower i's objects once, so that the compiled kernels are
    loaded before the first real sample (loading them takes a few hundred ms)."""
    scratch = Follower(sc, "warmup", i)
    z = np.zeros((1, sc.m))
    if scratch.estimated:
        scratch.lve.start(z)
        scratch.lve.step(z)
    scratch.proto.step(z, z, z, z, z)
    sc.graph.row_disagreement(i, z[0], {j: z[0] for j in scratch.nbrs}, z[0])
