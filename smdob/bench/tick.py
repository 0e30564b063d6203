"""``smdob bench --tick``: the pieces of one real-time tick, in process, each beside its baseline.

What a controller process and the plant do every tick, without zenoh (the puts and the
polls are the zenoh floor's: ``smdob bench --network``): decoding a state message (the fast
path beside the full step-by-step validation), encoding one, the three row brackets (one
compiled call beside three ``Graph.row_disagreement``), a whole ``Follower.step`` on the
paper scenario, and the plant's per-tick pieces (its states encoded, a command taken, the
telemetry row, the snapshot beside ``np.savez``), and last a process hosting 50 followers:
the batch's tick beside 50 ``Follower.step`` calls (:mod:`smdob.bench.pack`).  Medians over repeats of ``timeit``
blocks, in microseconds: these machines are noisy, and a figure means something only
beside the baseline measured in the same command.
"""

from __future__ import annotations

import io
import statistics
import time
import timeit

import numpy as np

from transport.messages import Message, decode, decode_full, encode

from ..follower import Follower
from ..nodes.plant import PlantProcess, snapshot_bytes
from ..scenario import load
from .pack import run_pack_bench

FOLLOWER = 1  # follower 2 of the paper's graph: two in-neighbours, not pinned, estimated


class _Encoding:
    """A publisher that encodes what it is given and sends nothing (the put is zenoh's)."""

    run = "bench"

    def __init__(self):
        self.inbox = self

    def publish(self, key, kind, agent, tick, t, arrays, scalars=None) -> int:
        encode(Message(kind, agent, 0, tick, t, time.time_ns(), arrays, scalars or {}, 1))
        return 0

    def publisher(self, key) -> None:
        pass


def _us(fn, number: int, repeat: int) -> float:
    return statistics.median(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def _follower_inputs(sc, f: Follower):
    m, now = sc.m, time.time_ns()
    state = lambda a: Message("state", a, 0, 0, 0.0, now, {"x": np.full(m, 0.1 * a), "v": np.ones(m)}, {}, 1)
    own, nbr = state(f.i + 1), {j: state(j + 1) for j in f.nbrs}
    leader = Message("leader", 0, 0, 0, 0.0, now, {"x0": np.zeros(m), "v0": np.ones(m)}, {}, 1)
    est = {j: Message("leader_estimate", j + 1, 0, 0, 0.0, now, {"w": np.ones(m)}, {}, 1) for j in f.nbrs}
    return own, nbr, leader, est


def run_tick_bench(paper, repeat: int = 7, number: int = 2000) -> int:
    sc = load(paper)
    f, pub = Follower(sc, "bench", FOLLOWER), _Encoding()
    own, nbr, leader, est = _follower_inputs(sc, f)
    f.start_estimate(pub, own, leader)
    ages = {key: 0.001 for key in (f.own_key, *f.nbr_keys.values(), *f.est_keys.values())}
    g, i, m = sc.graph, f.i, sc.m
    payload = encode(own)
    shapes = {name: (m,) for name in ("x", "v", "x0", "v0", "w")}
    xs = {j: msg.arrays["x"] for j, msg in nbr.items()}
    rb = g.row_brackets(i, m)
    w = np.zeros(m)

    def step():
        f.step(pub, 0, own, nbr, leader, est, ages=ages)
        f.tel.clear()

    def three_rows():
        for _ in range(3):
            g.row_disagreement(i, own.arrays["x"], xs, None)

    rows = [
        ("decode a state message", lambda: decode(payload, kind="state", agent=i + 1, shapes=shapes)),
        ("  baseline: the full validation", lambda: decode_full(payload, kind="state", agent=i + 1, shapes=shapes)),
        ("encode a state message", lambda: encode(own)),
        ("three row brackets, one compiled call", lambda: rb(own.arrays["x"], own.arrays["v"], w)),
        ("  baseline: Graph.row_disagreement x3", three_rows),
        ("Follower.step (follower 2, paper)", step),
    ]
    proc = PlantProcess(sc, pub)
    cmd = (Message("cmd", 1, 5, 5, 0.0, 1, {"vr": np.ones(m)}, {"state_tick": 1, "state_stamp_ns": 1}, 3), 10)
    fallback = np.zeros(sc.n, dtype=bool)

    def record():
        proc.record(fallback)
        for vals in proc.tel.values():
            vals.clear()

    rows += [
        ("plant: its states and the leader's encoded", lambda: proc.publish_state(5)),
        ("plant: one command taken", lambda: proc.take(0, cmd)),
        ("plant: the telemetry row", record),
        ("plant: one RK4 period", lambda: proc.plant.step(proc.held)),
        ("plant: snapshot bytes", lambda: snapshot_bytes(proc.plant, proc.held)),
        ("  baseline: np.savez to memory", lambda: np.savez(io.BytesIO(), y=proc.plant.y, held=proc.held)),
    ]
    print(f"smdob bench --tick: one tick's pieces in process, median of {repeat} blocks of {number}, us")
    for name, fn in rows:
        print(f"  {name:<46} {_us(fn, number, repeat):8.1f}")
    run_pack_bench(paper.parent / "ring1000.toml")
    return 0
