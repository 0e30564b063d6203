"""A ROS 2 node as follower I's controller, written with zenoh-ros2-sdk (not this project's
code), for ``smdob run --external I --ros2``:

    python tests/ros2_controller.py ENDPOINT NAMESPACE I SECONDS OUT.json

It subscribes to the bridge's ``NAMESPACE/agent_I/state`` and ``NAMESPACE/leader/state`` and,
on each state, publishes on ``NAMESPACE/agent_I/cmd`` a PD command toward the leader,
``vr = -4 (x - x0) - 4 (v - v0)``, and on ``agent_I/leader_estimate`` the leader's velocity
as its estimate.  It writes the commands it sent to OUT.json; it stops after SECONDS, or
1.5 s after the states stop.  The message definitions come from a local directory (a clone
fails it).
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

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from transport import ros2  # noqa: E402  (the .msg texts only)


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("endpoint")
    p.add_argument("namespace")
    p.add_argument("agent", type=int)
    p.add_argument("seconds", type=float)
    p.add_argument("out")
    args = p.parse_args()
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="ros2-controller-"))
    os.environ["ZENOH_ROS2_SDK_CACHE"] = str(tmp / "cache")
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
    from zenoh_ros2_sdk import ROS2Publisher, ROS2Subscriber

    host, port = args.endpoint.removeprefix("tcp/").rsplit(":", 1)
    where = {"router_ip": host, "router_port": int(port)}
    ns, i = args.namespace, args.agent
    cmd = ROS2Publisher(f"{ns}/agent_{i}/cmd", ros2.TYPE, node_name="follower_controller", **where)
    est = ROS2Publisher(f"{ns}/agent_{i}/leader_estimate", ros2.TYPE, node_name="follower_controller", **where)
    types = cmd.session_mgr.store.types
    dim, lay = types["std_msgs/msg/MultiArrayDimension"], types["std_msgs/msg/MultiArrayLayout"]
    lock, leader, sent, last = threading.Lock(), [None], [], [time.monotonic()]

    def on_leader(msg):
        with lock:
            leader[0] = np.asarray(msg.data, dtype=float)

    def on_state(msg):
        xv = np.asarray(msg.data, dtype=float)
        with lock:
            x0v0 = leader[0]
            last[0] = time.monotonic()
        if x0v0 is None:
            return
        m = xv.size // 2
        vr = -4.0 * (xv[:m] - x0v0[:m]) - 4.0 * (xv[m:] - x0v0[m:])
        est.publish(layout=lay(dim=[dim(label="w", size=m, stride=m)], data_offset=0), data=x0v0[m:].copy())
        cmd.publish(layout=lay(dim=[dim(label="vr", size=m, stride=m)], data_offset=0), data=vr)
        with lock:
            sent.append(vr.tolist())

    subs = [
        ROS2Subscriber(f"{ns}/leader/state", ros2.TYPE, on_leader, node_name="follower_controller_in", **where),
        ROS2Subscriber(f"{ns}/agent_{i}/state", ros2.TYPE, on_state, node_name="follower_controller_in", **where),
    ]
    t0 = time.monotonic()
    while time.monotonic() - t0 < args.seconds:
        time.sleep(0.1)
        with lock:
            if sent and time.monotonic() - last[0] > 1.5:
                break
    for s in subs:
        s.close()
    with lock:
        pathlib.Path(args.out).write_text(json.dumps({"sent": sent}))
    os._exit(0)  # zenoh's teardown at exit can hang with callback subscribers (shared/ZENOH.md)


if __name__ == "__main__":
    sys.exit(main())
