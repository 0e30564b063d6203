"""The follower controller: one follower's control law fed from its subscriptions.

Both the controller process (:mod:`smdob.nodes.controller`) and the message-by-message
virtual network (:mod:`smdob.sim.network.reference`) run this class, so the two compute
the same commands from the same messages.  It steps the same protocol objects as the
in-process batch, on ``(1, m)`` arrays, applies the stale-data policy, and publishes its
command, its own leader-velocity estimate and batched telemetry.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from controller import make_protocol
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

    def __init__(self, sc: Scenario, run: str, i: int, telemetry_every: int | None = None):
        self.sc, self.i, self.m = sc, i, sc.m
        self.run = run
        shape = (1, sc.m)
        precision = sc.protocol.precision  # the core's build: every sample is rounded to it as it enters
        self.proto = make_protocol(sc.protocol, sc.plant.dynamics.subset([i]).drift(shape, precision), shape)
        self.estimated = sc.estimated
        self.lve = sc.leader_velocity_estimator([i])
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
        self.row = sc.graph.row_brackets(i, sc.m, precision)
        self.row_is_nominal = True  # the row holds its nominal weights
        self.input_keys = (
            *self.nbr_keys.values(),
            *self.est_keys.values(),
            *([self.leader_key] if self.needs_leader else []),
        )
        every = telemetry_batch(sc.rate_hz) if telemetry_every is None else telemetry_every  # ticks a message
        self.tel = TelemetryRows(every, sc.m, self.proto.dh_hat is not None, self.estimated)
        self.last_own_seq = -1
        self.reused = 0  # steps on a measurement already used
        self.caught_up = 0  # extra steps run after a stall, to keep the observers' clock
        self.lost = 0  # periods beyond the catch-up cap, not stepped
        self.idle = 0  # ticks not stepped: own measurement stale
        self.stale_inputs = 0  # stale inputs summed over steps (neighbours, estimates, leader)
        self.has_stepped = False
        self.stepped = 0  # periods the step objects advanced (real time)
        self.loop = None  # the real-time loop (its ``missed``), when a process runs one

    def counts(self) -> dict:
        """What its process's report says of its steps (the counters above)."""
        return {"stepped": self.stepped, "stale_measurement": self.reused, "caught_up": self.caught_up,
                "lost": self.lost, "idle": self.idle, "stale_inputs": self.stale_inputs}  # fmt: skip

    def messages(self, item_of) -> tuple:
        """``(own, neighbours, leader, estimates)``, messages, for :meth:`step`; ``item_of(key)``
        gives a key's ``(message, arrival)``."""
        return (
            item_of(self.own_key)[0],
            {j: item_of(key)[0] for j, key in self.nbr_keys.items()},
            item_of(self.leader_key)[0] if self.needs_leader else None,
            {j: item_of(key)[0] for j, key in self.est_keys.items()},
        )

    def state_keys(self) -> list[str]:
        return [self.own_key, *self.nbr_keys.values(), *([self.leader_key] if self.needs_leader else [])]

    def row_weights(self, ages: dict[str, float] | None) -> int:
        """Set the row's weights for the freshness of its inputs (``controller.stale_*``);
        returns how many inputs are stale.  All fresh, the usual case: the nominal weights,
        left in place from the last step when they were nominal then too."""
        if not ages:
            stale_keys = ()
        else:
            timeout = self.sc.stale.timeout_s
            stale_keys = [key for key in self.input_keys if ages.get(key, 0.0) > timeout]
        if not stale_keys:
            if not self.row_is_nominal:
                self.row.set_nominal()
                self.row_is_nominal = True
            return 0
        g, i, policy = self.sc.graph, self.i, self.sc.stale.policy
        leader_fresh = self.leader_key not in stale_keys
        wx, bx = g.row_weights(i, {j: key not in stale_keys for j, key in self.nbr_keys.items()}, leader_fresh, policy)
        ww, bw = None, 0.0
        if self.estimated:
            ww, bw = g.row_weights(
                i, {j: key not in stale_keys for j, key in self.est_keys.items()}, leader_fresh, policy
            )
        self.row.set_weights(wx, bx, ww, bw)
        self.row_is_nominal = False
        return len(stale_keys)

    def load_row(self, own, nbr, leader, est, w, ages: dict[str, float] | None = None) -> int:
        """The row's weights for the freshness of its inputs, the samples into its buffers
        and its brackets (``row.ex``, ``row.evc``, ``row.ew``) on the own state and the own
        estimate ``w`` (``None``: v0 is broadcast); returns how many inputs are stale."""
        stale = self.row_weights(ages)
        self.load_samples(nbr, leader, est)
        self.row(own.arrays["x"], own.arrays["v"], w)  # brackets of (7)/(29), (9)/(31) and the estimator's
        return stale

    def load_samples(self, nbr, leader, est) -> None:
        """The neighbours' states and estimates and the leader's state into the row's buffers."""
        rb = self.row
        for r, j in enumerate(self.nbrs):
            arrays = nbr[j].arrays
            rb.nx[r], rb.nv[r] = arrays["x"], arrays["v"]
            if self.estimated:
                rb.nw[r] = est[j].arrays["w"]
        if leader is not None:
            rb.x0[:], rb.v0[:] = leader.arrays["x0"], leader.arrays["v0"]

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
        rb = self.row
        x, v = own.arrays["x"], own.arrays["v"]
        if self.estimated:
            v_ff = self.lve.w.copy()  # the estimate before this step's update feeds (7)/(29)
            stale = self.load_row(own, nbr, leader, est, v_ff[0], ages)
            self.lve.step(rb.ew)
            if publish:  # the neighbours need it for the next tick: send it before the command
                self.publish_estimate(node, k, self.lve.w[0])
        else:
            stale = self.load_row(own, nbr, leader, est, None, ages)
            v_ff = rb.v0[None]
        if rb.x.dtype != x.dtype:  # the float build: the own state as the brackets rounded it
            x, v = rb.x, rb.v
        vr = self.proto.step(x[None], v[None], rb.ex, rb.evc, v_ff)
        self.stale_inputs += stale
        self.has_stepped = True
        if publish:
            proto = self.proto
            dh_hat = proto.dh_hat[0] if proto.dh_hat is not None else None
            self.publish_command(node, k, own, vr[0], proto.sliding[0], dh_hat, v_ff[0], ages, stale)

    def publish_estimate(self, node: Publisher, k: int, w) -> None:
        """The own leader-velocity estimate after tick k's step, for the neighbours' tick k + 1."""
        node.publish(self.est_key, "leader_estimate", self.i + 1, k + 1, k / self.sc.rate_hz, {"w": w})

    def publish_command(self, node: Publisher, k: int, own, vr, sliding, dh_hat, w, ages, stale: int) -> None:
        """Tick k's command (for the measurement ``own``), and its telemetry row."""
        t = k / self.sc.rate_hz
        node.publish(
            self.cmd_key, "cmd", self.i + 1, k, t, {"vr": vr}, {"state_tick": own.tick, "state_stamp_ns": own.stamp_ns}
        )
        self.note_command(own, vr, sliding, dh_hat, w, ages, stale)

    def note_command(self, own, vr, sliding, dh_hat, w, ages, stale: int) -> None:
        """The telemetry row of a command for the measurement ``own`` (sent in a block, or by
        :meth:`publish_command`)."""
        self.tel.add(
            own.tick,
            vr,
            sliding,
            dh_hat,
            w if self.estimated else None,
            max(ages.values(), default=0.0) if ages else 0.0,
            stale,
        )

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
            self.lve.start(self.initial_estimate(own, leader)[None])
        self.publish_start(node, own, self.lve.w[0])

    def initial_estimate(self, own, leader) -> np.ndarray:
        """The ``measured`` first estimate: the leader's v0 when pinned, else the own velocity."""
        return np.asarray(leader.arrays["v0"] if self.pinned else own.arrays["v"])

    def publish_start(self, node: Publisher, own, w) -> None:
        """The first estimate ``w``, stamped with the measurement's tick (sent until the first step)."""
        node.publish(self.est_key, "leader_estimate", self.i + 1, own.tick, own.tick / self.sc.rate_hz, {"w": w})

    def flush(self, node: Publisher, force: bool = False) -> None:
        """Publish the telemetry rows gathered, once a batch is full (``force``: any)."""
        if self.tel.rows and (force or self.tel.full()):
            arrays = self.tel.take()
            tick0 = int(arrays["ticks"][0])
            loop = self.loop  # real time: the process's deadline misses so far, for a live view
            scalars = None if loop is None else {"missed": loop.missed}
            node.publish(self.tel_key, "telemetry", self.i + 1, tick0, tick0 / self.sc.rate_hz, arrays, scalars)


class TelemetryRows:
    """A follower's telemetry rows until they are sent, in arrays allocated once: a step
    writes its row in place (no lists, no per-tick copies), a flush copies the filled rows
    out.  The names are the ``telemetry`` message's arrays."""

    def __init__(self, batch: int, m: int, dh_hat: bool, w: bool):
        self.batch, self.rows = batch, 0
        self._ticks = np.zeros(batch)
        self._age, self._stale = np.zeros(batch), np.zeros(batch)
        self._vr, self._sliding = np.zeros((batch, m)), np.zeros((batch, m))
        self._dh = np.zeros((batch, m)) if dh_hat else None
        self._w = np.zeros((batch, m)) if w else None

    def full(self) -> bool:
        return self.rows >= self.batch

    def add(self, tick: int, vr, sliding, dh_hat, w, age_max: float, stale: int) -> None:
        r = self.rows
        if r >= self.batch:  # a flush was skipped (the reference network records itself)
            self.clear()
            r = 0
        self._ticks[r], self._age[r], self._stale[r] = tick, age_max, stale
        self._vr[r], self._sliding[r] = vr, sliding
        if self._dh is not None:
            self._dh[r] = dh_hat
        if self._w is not None:
            self._w[r] = w
        self.rows = r + 1

    def take(self) -> dict[str, np.ndarray]:
        """The filled rows (copies), and start over."""
        r = self.rows
        arrays = {"ticks": self._ticks[:r].copy(), "vr": self._vr[:r].copy(), "sliding": self._sliding[:r].copy()}
        if self._dh is not None:
            arrays["dh_hat"] = self._dh[:r].copy()
        if self._w is not None:
            arrays["w"] = self._w[:r].copy()
        arrays["age_max"], arrays["stale"] = self._age[:r].copy(), self._stale[:r].copy()
        self.rows = 0
        return arrays

    def clear(self) -> None:
        self.rows = 0
