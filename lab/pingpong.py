"""A plain zenoh ping-pong between two processes: the network baseline of the benchmark.

``python -m lab.pingpong pong LISTEN CONNECT`` answers every ping; the pinger measures the
round trip with the same messages, codec and inbox as the control loop, one ping at a
time, waiting for each pong on a condition (no busy polling).
"""
from __future__ import annotations

import subprocess
import sys
import time

import numpy as np

from transport.node import Node
from transport.session import free_port

RUN = "pingpong"


def pong(listen: str, connect: str) -> int:
    node = Node("pong", RUN, [listen], [connect])
    node.install_signal_handlers()
    node.publisher("smdob/pingpong/pong")

    def on_ping(sample):
        node._pubs["smdob/pingpong/pong"].put(sample.payload.to_bytes())

    sub = node.session.declare_subscriber("smdob/pingpong/ping", on_ping)
    node.handshake(["ping"], 30.0)
    node.stop.wait()
    sub.undeclare()
    node.close()
    return 0


def ping(count: int = 2000, warmup: int = 200) -> dict:
    """Round-trip times [s] of ``count`` pings (after ``warmup``), with the pong in a subprocess."""
    a, b = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "lab.pingpong", "pong", b, a], stdin=subprocess.DEVNULL)
    node = Node("ping", RUN, [a], [b], mode="callback")
    try:
        node.inbox.subscribe("smdob/pingpong/pong", "state", 1)
        node.publisher("smdob/pingpong/ping")
        if not node.handshake(["pong"], 30.0):
            raise RuntimeError("pong process did not come up")
        time.sleep(0.2)
        rtts = []
        x = np.zeros(1)
        for k in range(count + warmup):
            t0 = time.perf_counter()
            node.publish("smdob/pingpong/ping", "state", 1, k, 0.0, {"x": x, "v": x})
            node.inbox.wait_for(lambda: (item := node.inbox.latest("smdob/pingpong/pong")) is not None
                                and item[0].tick == k, 1.0)
            if k >= warmup:
                rtts.append(time.perf_counter() - t0)
        return {"rtt_s": rtts}
    finally:
        node.close()
        proc.terminate()
        proc.wait(5)


if __name__ == "__main__":
    if sys.argv[1] == "pong":
        sys.exit(pong(sys.argv[2], sys.argv[3]))
    r = np.array(ping()["rtt_s"]) * 1e6
    print(f"rtt p50 {np.percentile(r, 50):.0f} us, p99 {np.percentile(r, 99):.0f} us, min {r.min():.0f} us")
