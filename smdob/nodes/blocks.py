"""The block wire: one message a tick between the plant and each controller process.

A process hosting many followers heard one state message per follower and neighbour every
tick and sent a command and an estimate per follower: with 100 followers at 100 Hz that was
30 000 messages a second on two cores, and every process missed most of its deadlines
(issue 12).  On the block wire (``smdob run --wire blocks``, the default for real-time runs
packing several followers a process; :func:`smdob.wiring.block_layout`):

- the plant publishes to each process one ``states`` block with exactly the states its
  rows hear (own and in-neighbours', ascending) and the leader's when a row hears it;
- each process publishes one ``cmds`` block (a row per follower, ``active`` 0 for a row
  that idled) and, to each process with a follower that hears one of its own, one
  ``estimates`` block of those estimates; estimates between its own rows stay in process;
- telemetry stays per follower (already batched; the recorder and the monitor see no change).

A block lists its followers (``agents``, from 1) and a receiver refuses one laid out for
another process (``layout``).  A block's age is the age of every sample in it: the stale
policy, the idle rule and the telemetry see each row's inputs at their block's age.
"""

from __future__ import annotations

import numpy as np

from transport import keys

from ..wiring import Block


def numbers(agents) -> tuple[int, ...]:
    """Followers 0-based -> the numbers a block lists (from 1)."""
    return tuple(int(a) + 1 for a in agents)


class PackWire:
    """A controller process's side of the block wire, for :class:`smdob.nodes.pack.Pack`."""

    def __init__(self, run: str, block: Block, blocks: dict[str, Block], m: int):
        self.block, self.m = block, m
        self.states_key = keys.group_states(run, block.name)
        self.cmds_key = keys.group_cmds(run, block.name)
        self.est_out = [
            (keys.group_estimates(run, block.name, dst), np.array(numbers(js), dtype=float),
             np.array([block.agents.index(j) for j in js]))
            for dst, js in block.est_out.items()
        ]  # fmt: skip
        self.first = {name: b.agents[0] + 1 for name, b in blocks.items()}  # a block's sender (its header's agent)
        self.cmd_agents = np.array(numbers(block.agents), dtype=float)
        self.active = np.zeros(len(block.agents))
        self.vr = np.zeros((len(block.agents), m))
        # where each follower's state and outside estimate sit in the slot arrays, and the
        # block key each per-follower key comes in (a row's ages are its blocks')
        self.state_keys = [keys.state(run, j + 1) for j in block.states]
        self.via = dict.fromkeys([*self.state_keys, keys.leader(run)], self.states_key)
        self.est_in, self.est_at, self.est_keys = {}, {}, []
        for src, js in block.est_in.items():
            key = keys.group_estimates(run, src, block.name)
            self.est_in[key] = (src, js)
            self.est_at[key] = slice(len(self.est_keys), len(self.est_keys) + len(js))
            for j in js:
                self.est_keys.append(keys.leader_estimate(run, j + 1))
                self.via[self.est_keys[-1]] = key
        self.keys = [self.states_key, *self.est_in]

    def subscribe(self, inbox) -> None:
        b, m = self.block, self.m
        s = len(b.states)
        shapes = {"agents": (s,), "x": (s, m), "v": (s, m), "x0": (m,), "v0": (m,)}
        inbox.subscribe(self.states_key, "states", 0, shapes, numbers(b.states), ("x0", "v0") if b.leader else ())
        for key, (src, js) in self.est_in.items():
            inbox.subscribe(key, "estimates", self.first[src], {"agents": (len(js),), "w": (len(js), m)}, numbers(js))

    def publishers(self, node) -> None:
        for key in (self.cmds_key, *(key for key, _, _ in self.est_out)):
            node.publisher(key)

    def expand(self, latest: dict) -> dict | None:
        """The newest block items (``latest[block key]``), also under each per-follower key
        they carry (the batch's reads are by those), or None while a block is missing."""
        if any(item is None for item in latest.values()):
            return None
        out = dict(latest)
        for key, via in self.via.items():
            out[key] = latest[via]
        return out

    def load(self, latest: dict, xs, vs, ws, x0, v0) -> None:
        """A tick's blocks into the batch's slot arrays (states in ``block.states`` order)."""
        arrays = latest[self.states_key][0].arrays
        xs[:], vs[:] = arrays["x"], arrays["v"]
        if self.block.leader:
            x0[:], v0[:] = arrays["x0"], arrays["v0"]
        for key, at in self.est_at.items():
            ws[at] = latest[key][0].arrays["w"]

    def own_velocity(self, states, r: int) -> np.ndarray:
        """Row r's own velocity in the states block ``states`` (a ``measured`` start)."""
        return states.arrays["v"][self.block.states.index(self.block.agents[r])]

    def publish_estimates(self, node, tick: int, t: float, w) -> None:
        """The rows' estimates each neighbouring process hears, one block to each."""
        for key, agents, rows in self.est_out:
            node.publish(key, "estimates", self.block.agents[0] + 1, tick, t, {"agents": agents, "w": w[rows]})

    def publish_commands(self, node, k: int, t: float, own, vr, active: list) -> None:
        """Tick k's commands, a row per follower (an idle row's ``active`` is 0)."""
        self.vr[:] = vr
        self.active[:] = active
        node.publish(
            self.cmds_key,
            "cmds",
            self.block.agents[0] + 1,
            k,
            t,
            {"agents": self.cmd_agents, "vr": self.vr, "active": self.active},
            {"state_tick": own.tick, "state_stamp_ns": own.stamp_ns},
        )


class PlantWire:
    """The plant's side of the block wire: a states block to each controller process, the
    commands out of each process's block, per follower, with their arrival times."""

    def __init__(self, run: str, blocks: dict[str, Block], n: int, m: int):
        self.m = m
        self.out = [
            (keys.group_states(run, name), np.array(b.states), np.array(numbers(b.states), dtype=float), b.leader)
            for name, b in blocks.items()
        ]
        self.inn = [(keys.group_cmds(run, name), np.array(b.agents), numbers(b.agents)) for name, b in blocks.items()]
        self.seq = [(-1, -1)] * len(self.inn)  # per block: (origin, seq) last taken
        self.vr = np.zeros((n, m))  # each follower's newest command and when it came (ns; 0: never)
        self.arrival = np.zeros(n, dtype=np.int64)

    def prepare(self, node) -> None:
        for key, agents, nums in self.inn:
            k = len(agents)
            node.inbox.subscribe(key, "cmds", nums[0], {"agents": (k,), "vr": (k, self.m), "active": (k,)}, nums)
        for key, *_ in self.out:
            node.publisher(key)

    def publish_state(self, node, k: int, t: float, x, v, x0, v0) -> None:
        for key, rows, nums, leader in self.out:
            arrays = {"agents": nums, "x": x[rows], "v": v[rows]}
            if leader:
                arrays["x0"], arrays["v0"] = x0, v0
            node.publish(key, "states", 0, k, t, arrays)

    def take(self, node, proc, now: int, timeout_ns: int) -> np.ndarray:
        """Every follower's command to hold over the next period into ``proc.held``, or the
        safe one (the fallbacks returned): none fresher than ``timeout_ns``, or beyond
        ``plant.max_command`` (refused, counted once per command)."""
        limit = proc.sc.guard.max_command
        new = np.zeros(len(self.vr), dtype=bool)
        for b, (key, rows, _) in enumerate(self.inn):
            item = node.inbox.latest(key)
            if item is None or (item[0].origin, item[0].seq) == self.seq[b]:
                continue
            msg, arrival = item
            self.seq[b] = (msg.origin, msg.seq)
            on = msg.arrays["active"] > 0.5
            self.vr[rows[on]] = msg.arrays["vr"][on]
            self.arrival[rows[on]] = arrival
            new[rows[on]] = True
            proc.latency.append((arrival - int(msg.scalars["state_stamp_ns"])) / 1e9)
            proc.cmd_net.append((arrival - msg.stamp_ns) / 1e9)
        ok = (np.abs(self.vr) <= limit).all(axis=1)
        for i in np.flatnonzero(new & ~ok):  # counted once per command, held every tick
            proc.refused[i] += 1
        use = ok & (self.arrival > 0) & (now - self.arrival <= timeout_ns)
        proc.held[:] = np.where(use[:, None], self.vr, proc.safe)
        return ~use
