"""A ROS 2 subscriber that this project did not write: zenoh-ros2-sdk's, on one topic of a run's
bridge, as a separate process (its session and callbacks live until it exits).

    python tests/ros2_peer.py ENDPOINT TOPIC SECONDS OUT.json [--domain D]

It connects to ENDPOINT (where a router would be: the bridge's --ros2-listen here), loads the
message definitions from a local directory (the SDK otherwise clones message repositories at
run time; a clone here fails the run), computes the type hash itself, subscribes to TOPIC as
``std_msgs/msg/Float64MultiArray`` and writes to OUT.json what it decoded (each message's
layout and data), the graph its discovery saw (topics and types), and, from plain zenoh beside
it, each sample's attachment (hex) and the domain's liveliness tokens, for strict checks.
It stops after SECONDS, or 1.5 s after messages stop coming.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import threading
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from transport import ros2  # noqa: E402  (the topic's key and the .msg texts only)


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("endpoint")
    p.add_argument("topic")
    p.add_argument("seconds", type=float)
    p.add_argument("out")
    p.add_argument("--domain", type=int, default=0)
    args = p.parse_args()
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="ros2-peer-"))
    os.environ["ZENOH_ROS2_SDK_CACHE"] = str(tmp / "cache")  # nothing there: a clone would be tried, and fail
    for name, text in ros2.MSG_DEFS.items():
        f = tmp / "msgs" / f"{name}.msg"
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)

    import zenoh_ros2_sdk._cache as cache
    import zenoh_ros2_sdk.message_registry as registry

    def no_clone(*a, **k):
        raise RuntimeError("zenoh-ros2-sdk tried to clone a message repository")

    cache.clone_to_cache = registry.clone_to_cache = no_clone
    registry.get_registry(str(tmp / "msgs"))
    from zenoh_ros2_sdk import ROS2Subscriber, ZenohSession, get_topic_names_and_types

    host, port = args.endpoint.removeprefix("tcp/").rsplit(":", 1)
    got, attachments, lock, last = [], [], threading.Lock(), [time.monotonic()]

    def on_msg(msg):
        with lock:
            got.append({"layout": [[d.label, int(d.size)] for d in msg.layout.dim], "data": list(map(float, msg.data))})
            last[0] = time.monotonic()

    sub = ROS2Subscriber(args.topic, ros2.TYPE, on_msg, domain_id=args.domain, router_ip=host, router_port=int(port))
    session = ZenohSession.get_instance(host, int(port)).session

    def on_sample(sample):
        raw = sample.attachment.to_bytes() if sample.attachment is not None else b""
        with lock:
            attachments.append(raw.hex())

    plain = session.declare_subscriber(ros2.data_key(args.domain, args.topic), on_sample)
    t0, graph, tokens = time.monotonic(), None, []
    while time.monotonic() - t0 < args.seconds:
        time.sleep(0.1)
        with lock:
            heard, quiet = len(got), got and time.monotonic() - last[0] > 1.5
        if graph is None and heard >= 50:  # the bridge is up and publishing: its graph, as ros2 topic list sees it
            try:
                found = get_topic_names_and_types(domain_id=args.domain, router_ip=host, router_port=int(port))
                graph = [list(t) for t in found]
            except Exception as exc:  # the SDK's discovery: reported, not fatal
                graph = [["error", repr(exc)]]
            # and every liveliness token of the domain, as plain zenoh sees them
            tokens = [str(r.ok.key_expr) for r in session.liveliness().get(f"@ros2_lv/{args.domain}/**") if r.ok]
        if quiet:
            break
    plain.undeclare()
    sub.close()
    with lock:
        out = {"type_hash": sub.type_hash, "key": sub.keyexpr, "messages": got, "attachments": attachments}
    out["graph"], out["tokens"] = graph, tokens
    pathlib.Path(args.out).write_text(json.dumps(out))
    sys.stdout.flush()
    os._exit(0)  # zenoh's teardown at exit can hang with callback subscribers (shared/ZENOH.md)


if __name__ == "__main__":
    sys.exit(main())
