"""``smdob recorder``: records every message of a run to disk as it arrives.

It subscribes to the whole run (the one wildcard subscription, for the recorder
alone), appends raw frames to the recording and flushes every 50 ms; SIGTERM flushes
and closes, so everything received up to then is on disk and readable.
"""
from __future__ import annotations

import threading
import time
from collections import deque

from transport import keys
from transport.node import Node
from transport.recording import RecordingWriter


def run_recorder(node: Node, path, *, expect: list[str], report_path=None, ready_timeout: float = 60.0) -> int:
    queue: deque = deque()
    lock = threading.Lock()

    def on_sample(sample):
        item = (str(sample.key_expr), time.monotonic_ns(), sample.payload.to_bytes())
        with lock:
            queue.append(item)

    sub = node.session.declare_subscriber(keys.everything(node.run), on_sample)
    writer = RecordingWriter(path)
    if not node.handshake(expect, ready_timeout):
        node.write_report(report_path, {"error": "handshake timed out", "seen": sorted(node.seen("alive"))})
        sub.undeclare()
        writer.close()
        return 3

    def drain():
        with lock:
            items = list(queue)
            queue.clear()
        for item in items:
            writer.write(*item)
        writer.flush()

    while not node.stop.wait(0.05):
        drain()
    sub.undeclare()
    drain()
    writer.close()
    node.write_report(report_path, {"role": "recorder", "frames": writer.frames})
    return 0
