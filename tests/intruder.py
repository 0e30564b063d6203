"""An outside zenoh session that attacks a running ``smdob run`` (issue 5's tests).

``python tests/intruder.py RUN_DIR --seconds S`` reads ``RUN_DIR/run.json``, connects to
every process's endpoints and, for ``S`` seconds, publishes on the run's keys: random
bytes, truncated and NaN-laden messages, states of the wrong agent, sequence numbers
going backwards, and well-formed commands far beyond any actuator (a fresh sender
lifetime each, as a restarted controller would look).  It subscribes to ``<prefix>/**``
and prints, as JSON, what it sent per kind and how many samples it received.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import random
import sys
import time

import numpy as np

from transport import keys
from transport.messages import Message, encode
from transport.session import open_session


def _session(endpoints, credentials: str | None):
    if not credentials:
        return open_session(connect=endpoints)
    import tempfile

    user, _, password = credentials.partition(":")
    with tempfile.NamedTemporaryFile("w", suffix=".json5", delete=False) as fh:
        json.dump({"transport": {"auth": {"usrpwd": {"user": user, "password": password}}}}, fh)
    try:
        return open_session(connect=endpoints, config_file=fh.name)
    finally:
        pathlib.Path(fh.name).unlink()


def attack(
    run_dir: pathlib.Path,
    seconds: float,
    rate_hz: float = 200.0,
    seed: int = 0,
    mode: str = "garbage",
    credentials: str | None = None,
    after_ready: bool = False,
    after_listening: bool = False,
) -> dict:
    """``garbage``: malformed messages of every kind.  ``forge``: well-formed commands for
    every follower (a plausible 7.0) and states of every agent far from the truth (x = 100),
    each under a fresh sender lifetime, as a restarted process would send them."""
    info = json.loads((run_dir / "run.json").read_text())
    run = info["run"]
    endpoints = sorted({ep for spec in info["processes"].values() for ep in spec["listen"]})
    n = sum(1 for name in info["processes"] if name.startswith("controller-"))
    rnd = random.Random(seed)
    if after_listening:
        _wait_listening(endpoints)
    session = _session(endpoints, credentials)
    received = {"samples": 0}
    own = random.getrandbits(48) | 1  # the lifetime every forged message carries

    def on_sample(sample):
        """Count what reached us from the run (not our own puts, which zenoh delivers locally)."""
        try:
            import msgpack

            if msgpack.unpackb(sample.payload.to_bytes(), raw=False).get("origin") == own:
                return
        except Exception:
            pass
        received["samples"] += 1

    subs = [session.declare_subscriber(f"{info['prefix']}/**", on_sample)]
    subs += [
        session.declare_subscriber(key, on_sample)
        for i in range(1, n + 1)
        for key in (keys.state(run, i), keys.cmd(run, i), keys.telemetry(run, i))
    ]
    pubs = {}

    def put(key, payload):
        if key not in pubs:
            pubs[key] = session.declare_publisher(key)
        pubs[key].put(payload)

    if after_ready:
        _wait_ready(session, info)
    t_end, period = time.monotonic() + seconds, 1.0 / rate_hz
    try:
        sent = (_forge if mode == "forge" else _garbage)(put, run, n, t_end, period, rnd, own)
    finally:
        for sub in subs:
            sub.undeclare()
        session.close()
    out = {"sent": sent, "received": received["samples"], "endpoints": endpoints}
    if mode == "forge":
        out["origin"] = own
    return out


def _wait_listening(endpoints, timeout: float = 60.0) -> None:
    """Until every ``tcp/HOST:PORT`` endpoint of the run accepts a connection (its process
    has opened its session), for an attack that cannot see the run's liveliness tokens."""
    import socket

    deadline = time.monotonic() + timeout
    for ep in endpoints:
        host, _, port = ep.split("/", 1)[1].rpartition(":")
        while True:
            try:
                with socket.create_connection((host, int(port)), timeout=1.0):
                    break
            except OSError:
                if time.monotonic() > deadline:
                    raise SystemExit(f"intruder: {ep} did not listen within {timeout} s") from None
                time.sleep(0.05)


def _wait_ready(session, info, timeout: float = 60.0) -> None:
    """Until every process of the run holds its ``ready`` liveliness token: an attack meant
    to reach the loops must not spend itself while they are still starting (importing and
    loading compiled kernels takes seconds on a loaded 2-core machine)."""
    names = set(info["processes"])
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        seen = {
            str(reply.ok.key_expr).rsplit("/", 1)[-1]
            for reply in session.liveliness().get(f"{info['prefix']}/ready/*")
            if reply.ok
        }
        if names <= seen:
            return
        time.sleep(0.05)
    raise SystemExit(f"intruder: the run's processes were not all ready within {timeout} s")


def _garbage(put, run, n, t_end, period, rnd, _origin) -> dict:
    sent = {
        "random_bytes": 0,
        "truncated": 0,
        "non_finite": 0,
        "wrong_agent": 0,
        "wrong_kind": 0,
        "oversized_command": 0,
    }
    k = 0
    while time.monotonic() < t_end:
        i = rnd.randrange(1, n + 1)
        state_key, cmd_key = keys.state(run, i), keys.cmd(run, i)
        good = Message(
            "state", i, 0, 0, 0.0, time.time_ns(), {"x": np.zeros(1), "v": np.zeros(1)}, {}, rnd.getrandbits(48)
        )
        what = k % 6
        if what == 0:
            put(
                rnd.choice([state_key, cmd_key, keys.leader_estimate(run, i)]),
                bytes(rnd.getrandbits(8) for _ in range(rnd.randrange(1, 80))),
            )
            sent["random_bytes"] += 1
        elif what == 1:
            put(state_key, encode(good)[:-5])
            sent["truncated"] += 1
        elif what == 2:
            bad = Message(
                "state",
                i,
                10**6,
                10**6,
                0.0,
                time.time_ns(),
                {"x": np.array([np.nan]), "v": np.array([np.inf])},
                {},
                good.origin,
            )
            put(state_key, encode(bad))
            sent["non_finite"] += 1
        elif what == 3:
            put(
                state_key,
                encode(
                    Message(
                        "state",
                        i % n + 1,
                        10**6,
                        10**6,
                        0.0,
                        time.time_ns(),
                        {"x": np.zeros(1), "v": np.zeros(1)},
                        {},
                        good.origin,
                    )
                ),
            )
            sent["wrong_agent"] += 1
        elif what == 4:
            put(
                state_key,
                encode(
                    Message(
                        "leader",
                        0,
                        10**6,
                        10**6,
                        0.0,
                        time.time_ns(),
                        {"x0": np.zeros(1), "v0": np.zeros(1)},
                        {},
                        good.origin,
                    )
                ),
            )
            sent["wrong_kind"] += 1
        else:
            cmd = Message(
                "cmd",
                i,
                10**6 + k,
                10**6,
                0.0,
                time.time_ns(),
                {"vr": np.array([1e9])},
                {"state_tick": 0, "state_stamp_ns": time.time_ns()},
                rnd.getrandbits(48),
            )
            put(cmd_key, encode(cmd))
            sent["oversized_command"] += 1
        k += 1
        time.sleep(period)
    return sent


def _forge(put, run, n, t_end, period, _rnd, origin) -> dict:
    sent = {"forged_command": 0, "forged_state": 0}
    k = 0
    while time.monotonic() < t_end:
        for i in range(1, n + 1):
            put(
                keys.cmd(run, i),
                encode(
                    Message(
                        "cmd",
                        i,
                        k,
                        k,
                        0.0,
                        time.time_ns(),
                        {"vr": np.array([7.0])},
                        {"state_tick": k, "state_stamp_ns": time.time_ns()},
                        origin,
                    )
                ),
            )
            put(
                keys.state(run, i),
                encode(
                    Message(
                        "state", i, k, k, 0.0, time.time_ns(), {"x": np.array([100.0]), "v": np.zeros(1)}, {}, origin
                    )
                ),
            )
            sent["forged_command"] += 1
            sent["forged_state"] += 1
        k += 1
        time.sleep(period)
    return sent


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python tests/intruder.py")
    p.add_argument("run_dir", type=pathlib.Path)
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--rate", type=float, default=200.0)
    p.add_argument("--mode", choices=("garbage", "forge"), default="garbage")
    p.add_argument("--credentials", metavar="USER:PASSWORD", help="authenticate as this user (stolen ones, say)")
    p.add_argument("--after-ready", action="store_true", help="start once every process of the run is ready")
    p.add_argument("--after-listening", action="store_true", help="connect once every process of the run listens")
    args = p.parse_args(argv)
    got = attack(
        args.run_dir,
        args.seconds,
        args.rate,
        mode=args.mode,
        credentials=args.credentials,
        after_ready=args.after_ready,
        after_listening=args.after_listening,
    )
    print(json.dumps(got))
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
