"""``smdob bench --tick``, last section: one real-time tick of a process hosting many
followers, the batch (:mod:`smdob.nodes.pack`) beside each follower stepping its own objects.

Both on the same messages, in process, publishing through an encoder that sends nothing
(the puts and the polls are the zenoh floor's).  The batch's tick is the whole of
:func:`smdob.nodes.controller.real_time_tick` (ages, stale checks, edge figures, the steps,
the estimates, commands and telemetry); the baseline is each follower's ``Follower.step``
on its messages (what a process did per follower before the batch, minus its bookkeeping).
Medians of per-tick times, in milliseconds.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from transport import keys
from transport.messages import Message, encode

from ..follower import Follower
from ..nodes.controller import real_time_tick
from ..nodes.edges import EdgeTimes
from ..nodes.pack import Pack
from ..scenario import load
from ..wiring import telemetry_batch


class _Node:
    """The newest message per key, and a publish that encodes and sends nothing."""

    def __init__(self):
        self.items: dict = {}
        self.inbox = self

    def latest(self, key):
        return self.items.get(key)

    def publish(self, key, kind, agent, tick, t, arrays, scalars=None) -> int:
        encode(Message(kind, agent, 0, tick, t, time.time_ns(), arrays, scalars or {}, 1))
        return 0


def _fill(node: _Node, run: str, n: int, m: int, k: int, rng) -> None:
    now = time.time_ns()
    for i in range(n):
        arrays = {"x": rng.normal(size=m), "v": rng.normal(size=m)}
        node.items[keys.state(run, i + 1)] = (Message("state", 0, k, k, 0.0, now, arrays), now)
        est = {"w": rng.normal(size=m)}
        node.items[keys.leader_estimate(run, i + 1)] = (Message("leader_estimate", i + 1, k, k, 0.0, now, est), now)
    lead = {"x0": rng.normal(size=m), "v0": rng.normal(size=m)}
    node.items[keys.leader(run)] = (Message("leader", 0, k, k, 0.0, now, lead), now)


def run_pack_bench(ring, n: int = 100, hosted: int = 50, ticks: int = 300) -> None:
    sc = load(ring, [f"graph.generate.agents={n}", "controller.rate_hz=100"])
    run, rng, node = "bench", np.random.default_rng(0), _Node()
    every = telemetry_batch(sc.rate_hz, hosted)
    singles = [Follower(sc, run, i, every) for i in range(hosted)]
    pack = Pack(sc, [Follower(sc, run, i, every) for i in range(hosted)], local=True)
    edges = EdgeTimes(pack.keys)
    batch, alone = [], []
    for k in range(ticks):
        _fill(node, run, n, sc.m, k, rng)
        t0 = time.perf_counter()
        real_time_tick(node, pack, k, time.time_ns(), edges, 100, True)
        t1 = time.perf_counter()
        for f in singles:
            if k == 0:
                f.start_estimate(node, node.items[f.own_key][0], node.items[f.leader_key][0])
            f.step(node, k, *f.messages(node.items.__getitem__), ages={})
            f.flush(node)
        t2 = time.perf_counter()
        batch.append(t1 - t0)
        alone.append(t2 - t1)
    b, a = statistics.median(batch[20:]) * 1e3, statistics.median(alone[20:]) * 1e3
    print(f"\n  one process hosting {hosted} of {n} ring followers (100 Hz telemetry), ms a tick:")
    print(f"    {f'each follower own step, {hosted} calls':<44} {a:8.2f}")
    print(f"    {'the batch, whole tick (smdob/nodes/pack.py)':<44} {b:8.2f}   ({a / b:.1f}x less)")
