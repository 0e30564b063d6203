"""A real-time controller process's hosted followers, stepped as one batch.

Each hosted follower keeps its own subscriptions (exactly its graph row), stale policy,
counters, keys and telemetry (:class:`smdob.follower.Follower`).  What the batch shares:

- each sample once: a key the process subscribes to is read, aged and noted once a tick
  however many hosted rows use it, and copied into a slot of the sample arrays;
- one call of the C core for every row's brackets (``pack_brackets``, the operations of
  the one-row brackets in the same order);
- one protocol and one leader-velocity estimator on ``(followers, m)`` arrays.

The core treats the rows independently, so a row of the batch computes exactly, bit for
bit, what the follower's own ``(1, m)`` objects would (the lockstep loop still runs those;
a test holds the two equal).  The sample slots, the gains and the brackets have the dtype of
the core's build (``controller.precision``): with ``float`` a sample is rounded to float32 as
it is copied into its slot, where it enters the law.

The batch steps once a period, when every hosted row has heard its whole row (it holds
until then, as a single follower does; a row whose states are in starts its estimate
meanwhile).  A row whose own measurement is stale is idle: the batch steps without it and
puts its state back (``Stateful.restore_rows``), so it neither steps nor publishes.  After
a stall the skipped periods are stepped for every active row (up to the cap), on samples
interpolated between the last step's and the newest (``controller.catch_up``), and only
the last one publishes.
"""

from __future__ import annotations

import numpy as np

from controller import StateError, crossed, make_protocol
from transport import keys

from ..follower import Follower, Publisher
from ..scenario import BRIDGE_STEPS, Scenario
from .blocks import PackWire
from .blocktick import BlockRows


def in_process(sc: Scenario, run: str, agents: list[int]) -> set[str]:
    """The estimate keys a batch of ``agents`` (0-based) passes between its own rows instead
    of over the network: those of in-neighbours hosted in the same batch."""
    if not sc.estimated:
        return set()
    inside = set(agents)
    return {keys.leader_estimate(run, j + 1) for i in agents for j in sc.graph.in_neighbours(i) if j in inside}


def _slots(keys) -> dict[str, int]:
    out: dict[str, int] = {}
    for key in keys:
        out.setdefault(key, len(out))
    return out


class Pack:
    """The followers ``followers`` of one process as one batch (see the module doc)."""

    def __init__(self, sc: Scenario, followers: list[Follower], local: bool = False, wire: PackWire | None = None):
        """``wire``: the block wire's inputs and outputs (:mod:`smdob.nodes.blocks`; local),
        or None for a key per follower."""
        self.sc, self.followers, self.local, self.wire = sc, followers, local or wire is not None, wire
        local = self.local
        agents = [f.i for f in followers]
        row_of = {i: r for r, i in enumerate(agents)} if local else {}  # in-process neighbours
        k, m = len(agents), sc.m
        shape = (k, m)
        drift = sc.plant.dynamics.subset(agents).drift(shape, sc.protocol.precision)
        self.proto = make_protocol(sc.protocol, drift, shape)
        self.core, law = self.proto.core, self.proto.dtype
        self.lve = sc.leader_velocity_estimator(agents)
        self.estimated = est = sc.estimated
        self.timeout = sc.stale.timeout_s
        # the samples by slot: states (own and neighbours'), estimates, the leader's
        self.leader_key = followers[0].leader_key if any(f.needs_leader for f in followers) else None
        if wire is not None:  # the slots in the blocks' order; the batch reads the blocks' keys
            self.state_slot, self.est_slot = _slots(wire.state_keys), _slots(wire.est_keys)
            self.keys = list(wire.keys)
        else:
            self.state_slot = _slots(key for f in followers for key in (f.own_key, *f.nbr_keys.values()))
            self.est_slot = _slots(f.est_keys[j] for f in followers for j in f.est_keys if j not in row_of)
            self.keys = [*self.state_slot, *self.est_slot, *([self.leader_key] if self.leader_key else [])]
        self.xs, self.vs = np.zeros((len(self.state_slot), m), law), np.zeros((len(self.state_slot), m), law)
        self.ws = np.zeros((max(1, len(self.est_slot)), m), law)
        self.x0, self.v0 = np.zeros(m, law), np.zeros(m, law)
        self.own = np.array([self.state_slot[f.own_key] for f in followers], dtype=np.int64)
        self.ptr = np.cumsum([0, *(len(f.nbrs) for f in followers)]).astype(np.int64)
        self.nbr = np.array([self.state_slot[f.nbr_keys[j]] for f in followers for j in f.nbrs], dtype=np.int64)
        slot_w = self.est_slot.get
        self.nbr_w = np.array(
            [(-1 - row_of[j] if j in row_of else slot_w(f.est_keys.get(j), 0)) for f in followers for j in f.nbrs],
            dtype=np.int64,
        )  # an estimate's slot, or -1 - its row for a hosted neighbour (0: not estimated)
        # per row, the keys its step reads (own state first), and whether anyone outside the
        # batch listens to its estimate
        self.row_keys = [
            (f.own_key, *f.nbr_keys.values(), *([f.leader_key] if f.needs_leader else []),
             *(key for j, key in f.est_keys.items() if j not in row_of))
            for f in followers
        ]  # fmt: skip
        if wire is not None:  # and the blocks they come in
            self.row_keys = [(*row, *dict.fromkeys(wire.via[key] for key in row)) for row in self.row_keys]
        outside = [any(j not in row_of for j in sc.graph.out_neighbours(i)) for i in agents]
        self.sends_estimate = [est and (not local or out) for out in outside]
        self.wx = np.concatenate([f.row.wx for f in followers]) if len(self.nbr) else np.zeros(0, law)
        self.ww = self.wx.copy()
        self.pin = np.array([f.row.pin for f in followers], dtype=law).reshape(k, 2)
        self.pinned = np.array([f.pinned for f in followers], dtype=np.bool_)
        self.nominal = [True] * k  # row r holds its nominal weights
        self.x, self.v, self.ex, self.evc, self.ew, self.v_ff = (np.zeros(shape, law) for _ in range(6))
        self.w = self.lve.w if est else np.zeros(shape, law)
        self.active = [True] * k  # rows stepping this tick (numpy's any/all cost 4 us a call here)
        self.everyone = True  # all(self.active)
        self.stale = [0] * k
        self.row_started = [False] * k
        self.has_stepped = False
        self.last_k: int | None = None
        self.tick = -1  # the plant tick of the last measurement stepped on (snapshots)
        self.bridging = False  # resumed, the bridge not yet applied: step only with every row
        self._resuming: tuple | None = None  # resumed to catch up: the anchor's args and the tick
        self.bridged: tuple[str, int] | None = None  # how the resumed gap was crossed, its periods
        # the samples of the last step and the newest, for the periods in between (catch_up)
        self._slots = (self.xs, self.vs, self.ws, self.x0, self.v0)
        self._prev = tuple(a.copy() for a in self._slots)
        self._new = tuple(a.copy() for a in self._prev)
        self._prev_k: int | None = None
        self.interpolate = sc.stale.catch_up == "interpolate"
        # the block wire: every row's bookkeeping at once (smdob.nodes.blocktick)
        self.rows = None if wire is None else BlockRows(self, list(wire.est_in), followers[0].tel.batch)

    def state(self) -> dict:
        """What a snapshot holds of the batch: the step objects, the last measurement and
        sliding variable (for :meth:`resume`'s anchor) and the samples the last step was on
        (its catch-up's start)."""
        return {
            "proto": self.proto.snapshot(),
            "lve": self.lve.snapshot() if self.estimated else None,
            "x": self.x.copy(),
            "sliding": self.proto.sliding.copy(),
            "samples": [a.copy() for a in self._slots],
            "k": self.last_k,  # the loop tick of those samples (a plant tick on the measurement clock)
        }

    def resume(self, state: dict, catch_up: bool = False) -> None:
        """Start from a snapshot's :meth:`state` instead of from scratch; no start estimate
        is sent (the restored one is the estimate).  How the gap is crossed (``controller.
        bridge``): ``catch_up`` (when the loop's ticks are the plant's: the measurement
        clock) steps the periods since the snapshot's samples on the first new ones as after
        a stall (:meth:`catch_up`: interpolated between the two); ``anchor``, or a gap
        the first step cannot catch up (longer than its cap, or a plant gone back) re-anchors
        the auxiliary states on the next measurement (:meth:`controller.Protocol.bridge`)
        and steps one period.  Raises ``StateError`` and changes nothing when the state
        does not fit this batch."""
        for name in ("x", "sliding"):
            value = np.asarray(state.get(name), dtype=float)
            if value.shape != self.x.shape:
                raise StateError(f"snapshot {name}: shape {value.shape}, expected {self.x.shape}")
        samples = state.get("samples")
        if samples is not None and [np.shape(a) for a in samples] != [a.shape for a in self._slots]:
            got, want = (", ".join(str(np.shape(a)) for a in arrays) for arrays in (samples, self._slots))
            raise StateError(f"snapshot samples: shapes {got}, expected {want}")
        held = self.lve.snapshot() if self.estimated else None
        if held is not None:
            self.lve.restore(state["lve"])
        try:
            self.proto.restore(state["proto"])
        except StateError:
            if held is not None:
                self.lve.restore(held)  # nothing changed
            raise
        anchor = (np.asarray(state["x"], dtype=float), np.asarray(state["sliding"], dtype=float))
        tick = state.get("k")
        if catch_up and isinstance(tick, int) and samples is not None:
            for prev, value in zip(self._prev, samples):
                np.copyto(prev, value)
            self.last_k = self._prev_k = tick
            self._resuming = (*anchor, tick)  # the first catch_up decides (see its doc)
        else:
            self.proto.bridge(*anchor)
            self.bridged = ("anchor", 1)
        self.bridging = True  # the protocol's next step re-anchors every row: none may be idle then
        self.has_stepped = True
        self.row_started = [True] * len(self.followers)
        for f in self.followers:
            f.has_stepped = True

    def brackets(self) -> None:
        """Every row's own state and brackets from the samples in the slots (one call)."""
        self.core.pack_brackets(
            self.xs, self.vs, self.ws, self.x0, self.v0, self.w, self.own, self.ptr, self.nbr, self.nbr_w,
            self.wx, self.ww, self.pin, self.pinned, self.estimated, self.x, self.v, self.ex, self.evc, self.ew,
        )  # fmt: skip

    def keys_used(self, keys: list[str]) -> np.ndarray:
        """Per key of ``keys``, whether an active row uses it."""
        used: set[str] = set()
        for row, on in zip(self.row_keys, self.active):
            if on:
                used.update(row)
        return np.array([key in used for key in keys], dtype=np.bool_)

    def load(self, latest: dict) -> None:
        """The newest samples (``latest[key] = (message, arrival)``) into the slots."""
        xs, vs, ws = self.xs, self.vs, self.ws
        if self.wire is not None:
            self.wire.load(latest, xs, vs, ws, self.x0, self.v0)
            return
        for key, s in self.state_slot.items():
            arrays = latest[key][0].arrays
            xs[s], vs[s] = arrays["x"], arrays["v"]
        for key, s in self.est_slot.items():
            ws[s] = latest[key][0].arrays["w"]
        if self.leader_key is not None:
            arrays = latest[self.leader_key][0].arrays
            self.x0[:], self.v0[:] = arrays["x0"], arrays["v0"]

    def set_weights(self, ages: list[dict], any_stale: bool) -> None:
        """Each row's weights for the freshness of its inputs (:meth:`Follower.row_weights`);
        all fresh and nominal, the usual case, costs nothing."""
        if not any_stale and all(self.nominal):
            self.stale = [0] * len(self.followers)
            return
        for r, f in enumerate(self.followers):
            self.stale[r] = f.row_weights(ages[r])
            if f.row_is_nominal and self.nominal[r]:
                continue
            lo, hi = self.ptr[r], self.ptr[r + 1]
            self.wx[lo:hi], self.ww[lo:hi], self.pin[r] = f.row.wx, f.row.ww, f.row.pin
            self.nominal[r] = f.row_is_nominal

    def start_estimate(self, node: Publisher, r: int, own, leader) -> None:
        """Row r's ``measured`` first estimate, published every call until the batch's first
        step (:meth:`Follower.start_estimate`, for a row of the batch)."""
        if not self.estimated or self.has_stepped:
            return
        f = self.followers[r]
        if not self.row_started[r]:
            self.lve.w[r] = f.initial_estimate(own, leader)
            self.row_started[r] = True
        if self.sends_estimate[r]:
            f.publish_start(node, own, self.lve.w[r])

    def start_block_estimates(self, node: Publisher, states) -> None:
        """The block wire's ``measured`` first estimates, every row's from the states block
        ``states`` (which carries the leader when a row is pinned), published in the
        estimates blocks every call until the batch's first step."""
        if not self.estimated or self.has_stepped:
            return
        for r, f in enumerate(self.followers):
            if not self.row_started[r]:
                self.lve.w[r] = states.arrays["v0"] if f.pinned else self.wire.own_velocity(states, r)
                self.row_started[r] = True
        self.wire.publish_estimates(node, states.tick, states.tick / self.sc.rate_hz, self.lve.w)

    def catch_up(self, node: Publisher, k: int, owns: list, ages: list, cap: int) -> tuple[int, int]:
        """The periods since the last step, at loop tick k; returns ``(stepped, lost)``.

        The step objects are fixed-rate: one step is one period.  After a stall the loop
        skipped periods; stepping once would leave the observers' clock behind the plant's,
        so the skipped periods are stepped too (up to ``cap`` of them, the rest lost), and
        only the last one publishes.  Their samples never came: with ``controller.catch_up =
        "interpolate"`` they are the linear interpolation between the last step's and the
        newest, at each period's place between the two; with ``"newest"``, the newest.
        A batch resumed to catch up crosses its gap first (:meth:`_resume`)."""
        crossed = 0 if self._resuming is None else self._resume(node, k, owns, ages, cap)
        steps = 1 if self.last_k is None else k - self.last_k
        lost = max(0, steps - cap)
        steps -= lost
        between = self.interpolate and steps > 1 and self._prev_k == self.last_k
        if between:
            self._hold_newest()
        for j in range(1, steps):
            if between:  # the periods whose samples never came: between the last and the newest
                self._interpolate((lost + j) / (lost + steps))  # (the lost periods came first)
            self.step(node, k, owns, ages, publish=False)
        if between:
            self._restore_newest()
        self.step(node, k, owns, ages)
        self.last_k = k
        if self.interpolate:  # this step's samples, the next catch-up's start
            self._prev_k = k
            for prev, slot in zip(self._prev, self._slots):
                np.copyto(prev, slot)
        return steps + crossed, lost

    def _resume(self, node: Publisher, k: int, owns: list, ages: list, cap: int) -> int:
        """A resumed batch's first step: the periods from the snapshot's tick to the one
        before k crossed on samples interpolated between the snapshot's and the newest (as a
        stall's with ``controller.catch_up = "interpolate"``, whatever that says: these
        samples are known), in at most ``BRIDGE_STEPS`` steps (strides of several periods
        past that, :func:`controller.crossing`: an interpreted kernel's step costs about
        0.1 ms a follower, and the follower waits on its safe command meanwhile); returns
        the periods crossed.  Nothing crossed when
        ``last_k`` moved since :meth:`resume` (a wait for every row, a plant gone back) or
        the gap is longer than ``cap``: the auxiliary states re-anchor instead."""
        x_last, sliding, tick = self._resuming
        self._resuming = None
        if not (self.last_k == self._prev_k == tick and k - tick <= cap):
            self.proto.bridge(x_last, sliding)
            self.last_k, self.bridged = None, ("anchor", 1)
            return 0
        steps = k - tick
        self._hold_newest()
        try:
            # a step's sample is at its end (the implicit observers' point); the snapshot's
            # samples are real, so always between them and the newest
            for j in crossed(steps - 1, BRIDGE_STEPS, self.proto, *([self.lve] if self.estimated else [])):
                self._interpolate(j / steps)
                self.step(node, k, owns, ages, publish=False)
        finally:
            self._restore_newest()
        self.last_k, self._prev_k, self.bridged = k - 1, None, ("catch_up", steps)
        return steps - 1

    def _hold_newest(self) -> None:
        for new, slot in zip(self._new, self._slots):
            np.copyto(new, slot)

    def _restore_newest(self) -> None:
        for slot, new in zip(self._slots, self._new):
            np.copyto(slot, new)

    def _interpolate(self, f: float) -> None:
        """The slots at ``f`` of the way from the last step's samples to the newest."""
        for slot, old, new in zip(self._slots, self._prev, self._new):
            np.subtract(new, old, out=slot)
            slot *= f
            slot += old

    def step(self, node: Publisher, k: int, owns: list, ages: list, publish: bool = True) -> None:
        """One period for the active rows from the samples loaded; publishes their
        estimates, then their commands and telemetry rows (``owns[r]``: row r's measurement)."""
        fs, active, estimated = self.followers, self.active, self.estimated
        self.tick = owns[0].tick
        self.brackets()  # the own estimate feeds the estimator's bracket: again every step
        self.v_ff[:] = self.w if estimated else self.v0  # the estimate before this step's update, (7)/(29)
        held = None if self.everyone else (self.proto.snapshot(), self.lve.snapshot() if estimated else None)
        if estimated:
            self.lve.step(self.ew)  # Cao-Ren estimate
        vr = self.proto.step(self.x, self.v, self.ex, self.evc, self.v_ff)  # the protocol, every row
        if held is not None:  # the idle rows did not step
            idle = ~np.array(active, dtype=np.bool_)
            self.proto.restore_rows(held[0], idle)
            if estimated:
                self.lve.restore_rows(held[1], idle)
        first, self.has_stepped = not self.has_stepped, True
        self.bridging = False
        if self.rows is not None:  # the block wire: every row steps
            self.rows.stale += self.stale
            for f in fs if first else ():
                f.has_stepped = True
        else:
            for r, f in enumerate(fs):
                if active[r]:
                    f.stale_inputs += self.stale[r]
                    f.has_stepped = True
        if not publish:
            return
        if self.wire is not None:
            self._publish_blocks(node, k, owns[0], vr, ages)
            return
        if estimated:  # the neighbours need them for the next tick: sent before the commands
            for r, f in enumerate(fs):
                if active[r] and self.sends_estimate[r]:
                    f.publish_estimate(node, k, self.w[r])
        proto, dh = self.proto, self.proto.dh_hat
        for r, f in enumerate(fs):
            if active[r]:
                f.publish_command(
                    node, k, owns[r], vr[r], proto.sliding[r], None if dh is None else dh[r], self.v_ff[r], ages[r],
                    self.stale[r],
                )  # fmt: skip

    def _publish_blocks(self, node: Publisher, k: int, own, vr, ages) -> None:
        """The block wire's step out: the estimates blocks, the commands block, and the rows'
        telemetry (``own``: the states block stepped on; ``ages``: each row's oldest input)."""
        t, wire, proto = k / self.sc.rate_hz, self.wire, self.proto
        if self.estimated:
            wire.publish_estimates(node, k + 1, t, self.w)  # for the neighbours' tick k + 1
        wire.publish_commands(node, k, t, own, vr, self.active)
        self.rows.add(own.tick, vr, proto.sliding, proto.dh_hat, self.v_ff, ages, self.stale)
