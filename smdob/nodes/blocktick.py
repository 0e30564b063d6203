"""A real-time tick of a batch on the block wire: the bookkeeping once for all rows.

Every row's own state comes in the one ``states`` block, so the rows reuse a sample, idle
and step together; a row's inputs are at most as old as its blocks.  What
:func:`smdob.nodes.controller.real_time_tick` does row by row (ages, the idle rule, counters,
telemetry rows: about 17 us a row here, 8.5 ms a tick for a process of 500) is done here
once a tick on arrays (:class:`BlockRows`); only the stale policy, when an estimates block
is stale, still looks at each row.  The steps and what is published are the same: a test
holds both ticks' commands, estimates and telemetry equal.
"""

from __future__ import annotations

import numpy as np


class BlockRows:
    """A block's per-follower counters and telemetry rows, kept for all its rows at once and
    handed to the followers by :meth:`settle` and :meth:`flush`."""

    def __init__(self, pack, est_keys: list[str], every: int):
        k, m = len(pack.followers), pack.sc.m
        self.stepped = self.reused = self.caught_up = self.lost = self.idle = 0
        self.stale = np.zeros(k, dtype=np.int64)  # stale inputs summed, per row
        self.last_seq = -1
        # per row, the estimates blocks it reads (its inputs' ages are these and the states')
        self.row_est = np.array([[block in row for block in est_keys] for row in pack.row_keys], dtype=bool)
        self.batch, self.rows = every, 0
        self.ticks, self.age, self.stale_rows = np.zeros(every), np.zeros((every, k)), np.zeros((every, k))
        self.vr, self.sliding = np.zeros((every, k, m)), np.zeros((every, k, m))
        self.dh = np.zeros((every, k, m)) if pack.proto.dh_hat is not None else None
        self.w = np.zeros((every, k, m)) if pack.estimated else None

    def ages(self, states_age: float, est_ages: np.ndarray) -> np.ndarray:
        """Each row's oldest input, in seconds."""
        if not est_ages.size:
            return np.full(len(self.stale), states_age)
        return np.maximum(states_age, np.where(self.row_est, est_ages, 0.0).max(axis=1))

    def add(self, tick: int, vr, sliding, dh, w, age, stale) -> None:
        """One step's telemetry rows, every row at once (as ``Follower.note_command``)."""
        r = self.rows
        self.ticks[r], self.vr[r], self.sliding[r], self.age[r], self.stale_rows[r] = tick, vr, sliding, age, stale
        if self.dh is not None:
            self.dh[r] = dh
        if self.w is not None:
            self.w[r] = w
        self.rows = r + 1

    def flush(self, node, followers, force: bool = False) -> None:
        """Each follower's telemetry message (its rows of the batch), once the batch is full."""
        n = self.rows
        if not n or not (force or n >= self.batch):
            return
        tick0 = int(self.ticks[0])
        loop = followers[0].loop
        scalars = None if loop is None else {"missed": loop.missed}
        for r, f in enumerate(followers):
            arrays = {
                "ticks": self.ticks[:n].copy(),
                "vr": self.vr[:n, r].copy(),
                "sliding": self.sliding[:n, r].copy(),
            }
            if self.dh is not None:
                arrays["dh_hat"] = self.dh[:n, r].copy()
            if self.w is not None:
                arrays["w"] = self.w[:n, r].copy()
            arrays["age_max"], arrays["stale"] = self.age[:n, r].copy(), self.stale_rows[:n, r].copy()
            node.publish(f.tel_key, "telemetry", f.i + 1, tick0, tick0 / f.sc.rate_hz, arrays, scalars)
        self.rows = 0

    def settle(self, followers) -> None:
        """The block's counters as each follower's (for the process's report)."""
        for r, f in enumerate(followers):
            f.stepped, f.reused, f.caught_up, f.lost, f.idle = (
                self.stepped,
                self.reused,
                self.caught_up,
                self.lost,
                self.idle,
            )
            f.stale_inputs = int(self.stale[r])


def block_tick(node, pack, k: int, now: int, edges, cap: int, plant_present: bool) -> None:
    """The batch at loop tick k on the block wire, on the newest blocks: hold until every
    block has been heard (starting the estimates meanwhile); idle when the states block is
    stale; else step every row (catching up after a stall), as ``real_time_tick`` does."""
    wire, rows = pack.wire, pack.rows
    latest = {key: node.inbox.latest(key) for key in pack.keys}
    states = latest[wire.states_key]
    if states is not None:
        pack.start_block_estimates(node, states[0])
    if any(item is None for item in latest.values()):
        return  # not everything heard yet: hold
    own = states[0]
    rows.reused += own.seq == rows.last_seq
    rows.last_seq = own.seq
    states_age = (now - own.stamp_ns) / 1e9
    if states_age > pack.timeout:  # every row's own measurement is stale: the block idles
        rows.idle += 1
        pack.last_k = None  # resume with one period, not the spell
        return
    est_ages = np.array([(now - latest[key][0].stamp_ns) / 1e9 for key in wire.est_in])
    if (est_ages > pack.timeout).any() or not all(pack.nominal):  # the stale policy, row by row
        full = wire.expand(latest)
        age_of = {key: (now - item[0].stamp_ns) / 1e9 for key, item in full.items()}
        pack.set_weights([{key: age_of[key] for key in row} for row in pack.row_keys], True)
    else:
        pack.set_weights(None, False)
    pack.load(latest)
    if plant_present:
        edges.note([latest[key] for key in edges.keys], now)
    steps, lost = pack.catch_up(node, k, [own], rows.ages(states_age, est_ages), cap)
    rows.lost += lost
    rows.caught_up += steps - 1
    rows.stepped += steps
    rows.flush(node, pack.followers)
