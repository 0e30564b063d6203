"""``smdob recorder``: records every message of a run to disk as it arrives.

It subscribes to the telemetry of every follower and of the plant (the only
subscriptions over all agents, for the recorder alone; the plant's telemetry carries
the states and inputs of every tick, so the recorder needs none of the per-tick
control traffic) into a large FIFO, drains it every 20 ms into the recording and flushes; no
Python runs in zenoh's threads.  SIGTERM drains, flushes and closes, so everything
received up to then is on disk and readable.
"""

from __future__ import annotations

import zenoh

from transport import keys
from transport.inbox import arrival_ns
from transport.node import Node
from transport.recording import RecordingWriter
from transport.usage import ProcessUsage

FIFO = 1 << 17  # samples; about 20 ms of a run is a few hundred


def run_recorder(node: Node, path, *, expect: list[str], report_path=None, ready_timeout: float = 60.0) -> int:
    subs = [
        node.session.declare_subscriber(key, zenoh.handlers.FifoChannel(FIFO)) for key in keys.all_telemetry(node.run)
    ]
    writer = RecordingWriter(path)
    if not node.handshake(expect, ready_timeout):
        for sub in subs:
            sub.undeclare()
        writer.close()
        return node.handshake_failed(report_path)

    def drain():
        for sub in subs:
            while (sample := sub.try_recv()) is not None:
                writer.write(str(sample.key_expr), arrival_ns(sample), sample.payload.to_bytes())
        writer.flush()

    usage = ProcessUsage()
    while not node.stop.wait(0.02):
        drain()
    drain()  # what arrived up to the stop, then no more
    for sub in subs:
        sub.undeclare()
    writer.close()
    node.write_report(report_path, {"role": "recorder", "frames": writer.frames, "timing": usage.report()})
    return 0
