"""A follower's controller written from docs/protocol.md alone: plain zenoh, msgpack and numpy.

It imports nothing of smdob.  It joins a run started with ``smdob run ... --external I``:

    python examples/outside_agent.py RUN_DIR/run.json --agent I

and runs the ``none`` law (consensus tracking with no disturbance observer):
``vr = -f(x, v) - eta evc - k ev``, ``ev = v - (-eta ex + w)``, where ``ex``, ``evc`` are the
row's disagreements of positions and velocities, ``w`` its leader-velocity estimate (Cao and
Ren: ``w -= h beta sign(b (w - v0) + sum_j a_ij (w - w_j))``) or the leader's v0 when broadcast.
Everything it needs is in run.json's ``external`` entry for its name.
"""

from __future__ import annotations

import argparse
import json
import random
import struct
import sys
import threading
import time

import msgpack
import numpy as np
import zenoh

VERSION = 1  # the schema version this agent speaks (docs/protocol.md)


def encode(kind, agent, origin, seq, tick, t, arrays, scalars=None) -> bytes:
    """One message: a msgpack map of the ten envelope fields; arrays as [shape, little-endian float64]."""
    packed = {}
    for name, value in arrays.items():
        a = np.ascontiguousarray(value, dtype="<f8")
        packed[name] = [list(a.shape), a.tobytes()]
    return msgpack.packb(
        {"version": VERSION, "kind": kind, "agent": agent, "origin": origin, "seq": seq, "tick": tick, "t": t,
         "stamp_ns": time.time_ns(), "arrays": packed, "scalars": scalars or {}},
        use_bin_type=True,
    )  # fmt: skip


def decode(payload: bytes):
    """``(envelope, arrays)`` of a message, or None when it is not one of this schema version."""
    try:
        msg = msgpack.unpackb(payload, raw=False)
        if msg.get("version") != VERSION:
            return None
        arrays = {}
        for name, (shape, data) in msg["arrays"].items():
            arrays[name] = np.array(struct.unpack(f"<{len(data) // 8}d", data)).reshape(shape)
        return msg, arrays
    except Exception:  # malformed: counted and dropped, never a crash
        return None


class Latest:
    """The newest message per subscribed key (decoded in zenoh's callback: this agent is small)."""

    def __init__(self):
        self.lock, self.items, self.dropped = threading.Lock(), {}, 0

    def callback(self, key: str):
        def on_sample(sample):
            got = decode(sample.payload.to_bytes())
            with self.lock:
                if got is None:
                    self.dropped += 1
                else:
                    self.items[key] = got

        return on_sample

    def get(self, key: str):
        with self.lock:
            return self.items.get(key)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_json")
    ap.add_argument("--agent", type=int, required=True)
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for the others at the start")
    args = ap.parse_args(argv)
    info = json.load(open(args.run_json, encoding="utf-8"))
    me = info["external"][f"controller-{args.agent}"]
    prefix, i, m, law = me["prefix"], me["agent"], me["m"], me["law"]
    h = 1.0 / me["rate_hz"]

    conf = zenoh.Config.from_file(me["zenoh_config"]) if me["zenoh_config"] else zenoh.Config()
    conf.insert_json5("listen/endpoints", json.dumps(me["listen"]))
    conf.insert_json5("connect/endpoints", json.dumps(me["connect"]))
    session = zenoh.open(conf)

    latest = Latest()
    subs = [session.declare_subscriber(key, latest.callback(key)) for key in me["subscribe"]]
    pubs = {key: session.declare_publisher(key) for key in me["publish"]}
    alive_seen, cond = set(), threading.Condition()

    def on_token(sample):
        with cond:
            if sample.kind == zenoh.SampleKind.PUT:
                alive_seen.add(str(sample.key_expr))
            else:
                alive_seen.discard(str(sample.key_expr))
            cond.notify_all()

    watch = session.liveliness().declare_subscriber(f"{prefix}/alive/*", on_token, history=True)
    tokens = [session.liveliness().declare_token(me["liveliness"]["declare"][0])]  # alive
    want = set(me["liveliness"]["wait_for_alive"])
    with cond:
        if not cond.wait_for(lambda: want <= alive_seen, timeout=args.timeout):
            print(f"outside agent: the others did not come: missing {sorted(want - alive_seen)}", file=sys.stderr)
            return 3
    tokens.append(session.liveliness().declare_token(me["liveliness"]["declare"][1]))  # ready

    own_key, leader_key = f"{prefix}/agent/{i}/state", f"{prefix}/leader/state"
    nbrs = {int(j): float(a) for j, a in law["in_neighbours"].items()}
    b_i, eta, k_gain, beta = law["pinning"], law["eta"], law["k"], law["beta"]
    fa, fb, fbc = (np.asarray(law["drift"][c], dtype=float) for c in ("a", "b", "bc"))
    estimated = law["leader_velocity"] == "estimated"
    origin, seq = random.getrandbits(31) + 1, {key: 0 for key in pubs}
    w, started, steps, plant_key = None, False, 0, f"{prefix}/alive/plant"

    def put(key, kind, tick, arrays, scalars=None):
        pubs[key].put(encode(kind, i, origin, seq[key], tick, tick * h, arrays, scalars))
        seq[key] += 1

    next_t, last_tick = time.perf_counter(), -1
    while True:
        next_t += h
        time.sleep(max(0.0, next_t - time.perf_counter()))
        with cond:
            plant_here = plant_key in alive_seen
        if started and not plant_here:
            break  # the plant is gone: the run is over
        own = latest.get(own_key)
        if own is None:
            continue
        env, a = own
        x, v = a["x"], a["v"]
        leader = latest.get(leader_key)
        x0 = leader[1]["x0"] if leader else None
        v0 = leader[1]["v0"] if leader else None
        if estimated and w is None:
            if b_i > 0 and v0 is None:
                continue
            w = (v0 if b_i > 0 else v).copy()  # the measured start: v0 when pinned, else the own velocity
        heard = {j: latest.get(f"{prefix}/agent/{j}/state") for j in nbrs}
        est = {j: latest.get(f"{prefix}/agent/{j}/leader_estimate") for j in nbrs} if estimated else {}
        if any(s is None for s in heard.values()) or any(e is None for e in est.values()) or (b_i > 0 and x0 is None):
            if estimated:  # the neighbours need it to start: publish the first estimate until stepping
                put(f"{prefix}/agent/{i}/leader_estimate", "leader_estimate", env["tick"], {"w": w})
            continue
        started = True
        ex = b_i * (x - x0) if b_i > 0 else np.zeros(m)
        evc = b_i * (v - v0) if b_i > 0 else np.zeros(m)
        d = b_i * (w - v0) if (estimated and b_i > 0) else np.zeros(m)
        for j, a_ij in nbrs.items():
            ex = ex + a_ij * (x - heard[j][1]["x"])
            evc = evc + a_ij * (v - heard[j][1]["v"])
            if estimated:
                d = d + a_ij * (w - est[j][1]["w"])
        v_ff = w.copy() if estimated else v0
        ev = v - (-eta * ex + v_ff)
        f = (fb - fbc * x * x) * v - fa * x
        vr = -(f + eta * evc) - k_gain * ev  # the none law
        tick = env["tick"]
        if estimated:
            w = w - h * beta * np.sign(d)  # Cao-Ren, explicit Euler
            put(f"{prefix}/agent/{i}/leader_estimate", "leader_estimate", tick + 1, {"w": w})
        put(f"{prefix}/agent/{i}/cmd", "cmd", tick, {"vr": vr}, {"state_tick": tick, "state_stamp_ns": env["stamp_ns"]})
        row = {"ticks": [float(tick)], "vr": vr[None], "sliding": ev[None]}
        if estimated:
            row["w"] = v_ff[None]
        put(f"{prefix}/agent/{i}/telemetry", "telemetry", tick, row)
        steps += 1
        last_tick = tick
        if tick >= me["end_tick"]:
            break  # the plant's final states: the run is over
    for t in tokens:
        t.undeclare()
    watch.undeclare()
    for s in subs:
        s.undeclare()
    session.close()
    print(f"outside agent {i}: {steps} steps, last state tick {last_tick}, {latest.dropped} messages dropped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
