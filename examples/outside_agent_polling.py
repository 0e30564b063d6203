"""Follower I's controller for ``smdob run --external I``, written from docs/protocol.md alone,
with no callbacks: every subscriber, the liveliness one included, is a channel read from the
main thread, which sleeps to when the next sample is due instead of spinning.

    python examples/outside_agent_polling.py DIR/run.json --agent 2

It reads only the fields of ``run.json``'s ``external`` that docs/protocol.md lists (section
12), runs the ``none`` law with the leader-velocity estimator, steps each plant tick once all
of its row's states of that tick are in or half a period after its own state came (section
11), and exits at the run's final tick or when the plant's token goes after it has stepped.
It imports nothing of the project: plain ``zenoh``, ``msgpack`` and ``numpy``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import msgpack
import numpy as np
import zenoh

KINDS = {"state": ("x", "v"), "leader": ("x0", "v0"), "leader_estimate": ("w",)}


def encode(kind, agent, origin, seq, tick, t, arrays, scalars=None) -> bytes:
    packed = {n: [list(np.shape(a)), np.ascontiguousarray(a, dtype="<f8").tobytes()] for n, a in arrays.items()}
    return msgpack.packb({
        "version": 1, "kind": kind, "agent": agent, "origin": origin, "seq": seq, "tick": tick, "t": float(t),
        "stamp_ns": time.time_ns(), "arrays": packed, "scalars": scalars or {},
    })  # fmt: skip


def decode(payload: bytes, kind: str, m: int) -> dict | None:
    """The message, or None for anything section 7 would refuse that this agent relies on."""
    try:
        msg = msgpack.unpackb(payload, raw=False, strict_map_key=True)
        if not isinstance(msg, dict) or msg.get("version") != 1 or msg.get("kind") != kind:
            return None
        arrays = {}
        for name in KINDS[kind]:
            shape, data = msg["arrays"][name]
            a = np.frombuffer(data, dtype="<f8")
            if list(shape) != [m] or a.size != m or not np.isfinite(a).all():
                return None
            arrays[name] = a.copy()
        if not all(isinstance(msg[f], int) and not isinstance(msg[f], bool) for f in ("origin", "seq", "tick")):
            return None
        return {"origin": msg["origin"], "seq": msg["seq"], "tick": msg["tick"], "stamp_ns": msg["stamp_ns"], **arrays}
    except (ValueError, KeyError, TypeError, msgpack.ExtraData):
        return None


class Row:
    """The newest valid message of each key (by lifetime and sequence number, section 9)."""

    def __init__(self, subs: dict, m: int):
        self.subs, self.m, self.newest, self.came = subs, m, {}, {}

    def drain(self) -> None:
        for key, (kind, sub) in self.subs.items():
            while (sample := sub.try_recv()) is not None:
                msg = decode(sample.payload.to_bytes(), kind, self.m)
                old = self.newest.get(key)
                if msg is None or (old and old["origin"] == msg["origin"] and msg["seq"] <= old["seq"]):
                    continue
                self.newest[key], self.came[key] = msg, time.monotonic()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_json")
    ap.add_argument("--agent", type=int, required=True)
    args = ap.parse_args(argv)
    me = json.load(open(args.run_json, encoding="utf-8"))["external"][f"controller-{args.agent}"]
    i, m, prefix, law, period = me["agent"], me["m"], me["prefix"], me["law"], 1.0 / me["rate_hz"]
    conf = zenoh.Config.from_file(me["zenoh_config"]) if me["zenoh_config"] else zenoh.Config()
    conf.insert_json5("listen/endpoints", json.dumps(me["listen"]))
    conf.insert_json5("connect/endpoints", json.dumps(me["connect"]))
    with zenoh.open(conf) as session:
        return control(session, me, i, m, prefix, law, period)


def control(session, me, i, m, prefix, law, period) -> int:
    estimated = law["leader_velocity"] == "estimated"
    subs = {}
    for key in me["subscribe"]:  # the row, declared before the alive token (section 10)
        kind = "leader" if key.endswith("/leader/state") else key.rsplit("/", 1)[-1]
        subs[key] = (kind, session.declare_subscriber(key, zenoh.handlers.RingChannel(1)))
    block = zenoh.CongestionControl.BLOCK
    pubs = {key: session.declare_publisher(key, congestion_control=block) for key in me["publish"]}
    tokens = session.liveliness().declare_subscriber(f"{prefix}/alive/*", zenoh.handlers.FifoChannel(256), history=True)
    alive: set[str] = set()

    def watch() -> None:
        while (s := tokens.try_recv()) is not None:
            (alive.add if s.kind == zenoh.SampleKind.PUT else alive.discard)(str(s.key_expr))

    declared = [session.liveliness().declare_token(me["liveliness"]["declare"][0])]
    deadline = time.monotonic() + 60.0
    while not set(me["liveliness"]["wait_for_alive"]) <= alive:
        if time.monotonic() > deadline:
            print("outside agent: the others did not come", file=sys.stderr)
            return 3
        time.sleep(0.01)
        watch()
    declared.append(session.liveliness().declare_token(me["liveliness"]["declare"][1]))

    origin, seq = int.from_bytes(os.urandom(4), "big") % (1 << 31) + 1, dict.fromkeys(pubs, 0)

    def put(key, kind, tick, t, arrays, scalars=None):
        pubs[key].put(encode(kind, i, origin, seq[key], tick, t, arrays, scalars))
        seq[key] += 1

    own_key, leader_key = f"{prefix}/agent/{i}/state", f"{prefix}/leader/state"
    nbrs = {int(j): a_ij for j, a_ij in law["in_neighbours"].items()}
    states = [own_key] + [f"{prefix}/agent/{j}/state" for j in nbrs] + ([leader_key] if leader_key in subs else [])
    b_i, eta, k_gain, beta = law["pinning"], law["eta"], law["k"], law["beta"]
    a, b, bc = (np.asarray(law["drift"][c], dtype=float) for c in ("a", "b", "bc"))
    row, w, last, steps = Row(subs, m), None, -1, 0
    while True:
        row.drain()
        watch()
        own = row.newest.get(own_key)
        if steps and f"{prefix}/alive/plant" not in alive:
            break  # the plant gone after the run started: over (or an outage we do not ride out)
        if own is None or own["tick"] <= last:
            time.sleep(period / 10)  # the next state is due within a period
            continue
        k = own["tick"]
        # all of tick k's row states in, or half a period after the own one came (section 11)
        while any(row.newest.get(s, {}).get("tick") != k for s in states):
            if time.monotonic() > row.came[own_key] + period / 2:
                break
            time.sleep(period / 20)
            row.drain()
        got = {key: row.newest.get(key) for key in subs}
        x, v = own["x"], own["v"]
        leader = got.get(leader_key)
        if estimated and w is None and (b_i == 0 or leader is not None):
            w = (leader["v0"] if b_i > 0 else v).copy()  # the start estimate
        if any(msg is None for msg in got.values()) or (estimated and w is None):
            if w is not None:
                put(f"{prefix}/agent/{i}/leader_estimate", "leader_estimate", k, k * period, {"w": w})
            last = k
            continue
        ex = sum(a_ij * (x - got[f"{prefix}/agent/{j}/state"]["x"]) for j, a_ij in nbrs.items()) + np.zeros(m)
        evc = sum(a_ij * (v - got[f"{prefix}/agent/{j}/state"]["v"]) for j, a_ij in nbrs.items()) + np.zeros(m)
        if b_i > 0:
            ex, evc = ex + b_i * (x - leader["x0"]), evc + b_i * (v - leader["v0"])
        v_ff = w.copy() if estimated else leader["v0"]
        ev = v - (-eta * ex + v_ff)  # eq. (7), (8)
        vr = -((b - bc * x * x) * v - a * x + eta * evc) - k_gain * ev  # the none law
        if estimated:
            d = sum(a_ij * (w - got[f"{prefix}/agent/{j}/leader_estimate"]["w"]) for j, a_ij in nbrs.items())
            d = d + (b_i * (w - leader["v0"]) if b_i > 0 else 0.0)
            w = w - period * beta * np.sign(d)  # Cao-Ren, explicit Euler
            put(f"{prefix}/agent/{i}/leader_estimate", "leader_estimate", k + 1, k * period, {"w": w})
        stamps = {"state_tick": k, "state_stamp_ns": own["stamp_ns"]}
        put(f"{prefix}/agent/{i}/cmd", "cmd", k, k * period, {"vr": vr}, stamps)
        put(f"{prefix}/agent/{i}/telemetry", "telemetry", k, k * period,
            {"ticks": [float(k)], "vr": vr[None], "sliding": ev[None]})  # fmt: skip
        last, steps = k, steps + 1
        if k >= me["end_tick"]:
            break  # the plant's final states: the run is over
    for token in declared:
        token.undeclare()
    print(f"outside agent {i}: {steps} steps, last state tick {last}")
    return 0 if math.isfinite(float(np.sum(vr if steps else 0.0))) else 1


if __name__ == "__main__":
    sys.exit(main())
