"""A plain zenoh ping-pong between two processes: the network baseline of the benchmark.

Plain: raw zenoh publishers and subscribers with the same session settings as the
control loop (peer mode on loopback, queued puts with congestion control BLOCK), a
64-byte payload, no codec.  The pong process re-publishes every ping from its
subscriber callback; the pinger waits for each pong on a ``threading.Event`` (no busy
polling), one ping at a time.  A pong that does not come within a second is counted
as lost, not as a round trip.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

import zenoh

from transport.session import free_port, open_session

PING, PONG = "smdob/pingpong/ping", "smdob/pingpong/pong"


def _publisher(session, key):
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)


def pong(listen: str, connect: str) -> int:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    with open_session([listen], [connect]) as session:
        pub = _publisher(session, PONG)
        sub = session.declare_subscriber(PING, lambda sample: pub.put(sample.payload.to_bytes()))
        stop.wait()
        sub.undeclare()
    return 0


def ping(count: int = 2000, warmup: int = 200) -> dict:
    """Round trips [s] of ``count`` pings after ``warmup``, the pong in a subprocess."""
    a, b = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "smdob.bench.pingpong", "pong", b, a], stdin=subprocess.DEVNULL)
    got = threading.Event()
    try:
        with open_session([a], [b]) as session:
            sub = session.declare_subscriber(PONG, lambda sample: got.set())
            pub = _publisher(session, PING)
            payload = bytes(64)
            deadline = time.monotonic() + 30
            while not got.is_set():  # until the pong process answers
                if time.monotonic() > deadline:
                    raise RuntimeError("pong process did not come up")
                pub.put(payload)
                got.wait(0.1)
            rtts, lost = [], 0
            for k in range(count + warmup):
                got.clear()
                t0 = time.perf_counter()
                pub.put(payload)
                if not got.wait(1.0):
                    lost += 1
                    continue
                if k >= warmup:
                    rtts.append(time.perf_counter() - t0)
            sub.undeclare()
        return {"rtt_s": rtts, "lost": lost}
    finally:
        proc.terminate()
        proc.wait(5)


if __name__ == "__main__":
    if sys.argv[1] == "pong":
        sys.exit(pong(sys.argv[2], sys.argv[3]))
    import numpy as np

    r = np.array(ping()["rtt_s"]) * 1e6
    print(f"rtt p50 {np.percentile(r, 50):.0f} us, p99 {np.percentile(r, 99):.0f} us, min {r.min():.0f} us")
