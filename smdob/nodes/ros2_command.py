"""``smdob bridge ros2-command RUN_JSON --agent I``: follower I's command from ROS 2.

Started by ``smdob run --external I --ros2``, it joins the run as follower I's controller, with
that controller's identity and rights, and forwards to the plant each command a ROS 2 node
publishes on ``/smdob/<run>/agent_I/cmd`` (``vr``, m values; an optional ``sliding`` block of m
more goes into the telemetry), and, with the estimated leader velocity, each estimate on
``agent_I/leader_estimate`` (``w``, m values). A command is stamped with the newest measurement
of follower I the relay has heard, as a controller stamps the state it computed on.
"""

from __future__ import annotations

import threading

import numpy as np
import zenoh

from transport import keys, ros2
from transport.messages import DecodeError, decode
from transport.node import Node
from transport.security import LOG_FILTER
from transport.usage import ProcessUsage

from .ros2_bridge import BridgeError, RosNode, domain_id, load_place, ros_session


class CommandRelay:
    """What the ROS 2 node publishes for follower ``agent``, checked, toward the run."""

    def __init__(self, node: Node, run: str, agent: int, m: int, rate_hz: float, estimated: bool):
        self.node, self.run, self.agent, self.m, self.h = node, run, agent, m, 1.0 / rate_hz
        self.enc = ros2.Encoder()
        self.lock = threading.Lock()
        self.state = None  # (tick, stamp_ns) of the newest own measurement
        self.forwarded = {"cmd": 0, "leader_estimate": 0}
        self.rejected: dict[str, int] = {}
        self.cmd_key, self.tel_key = keys.cmd(run, agent), keys.telemetry(run, agent)
        self.est_key = keys.leader_estimate(run, agent) if estimated else None
        for key in (self.cmd_key, self.tel_key, *([self.est_key] if estimated else [])):
            node.publisher(key)

    def reject(self, reason: str) -> None:
        with self.lock:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def on_state(self, sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), kind="state", agent=self.agent)
        except DecodeError as exc:
            self.reject(f"state-{exc.reason}")
            return
        with self.lock:
            if self.state is None or msg.tick >= self.state[0]:
                self.state = (msg.tick, msg.stamp_ns)

    def _fields(self, sample, want: tuple[str, ...]) -> dict | None:
        """The named blocks of a ROS 2 message's layout, each of m finite values; None (counted) otherwise."""
        try:
            layout, data = self.enc.decode(sample.payload.to_bytes())
        except Exception:
            self.reject("cdr")
            return None
        if not layout:  # a bare array: the first field alone
            layout = ((want[0], int(data.size)),)
        out, at = {}, 0
        for label, size in layout:
            if label in want and size == self.m and at + size <= data.size:
                out[label] = data[at : at + size]
            at += size
        if want[0] not in out or at != data.size or not all(np.isfinite(v).all() for v in out.values()):
            self.reject("layout")
            return None
        return out

    def on_cmd(self, sample) -> None:
        fields = self._fields(sample, ("vr", "sliding"))
        with self.lock:
            state = self.state
        if fields is None:
            return
        if state is None:
            self.reject("before-state")
            return
        tick, stamp = state
        vr = fields["vr"].copy()
        self.node.publish(
            self.cmd_key,
            "cmd",
            self.agent,
            tick,
            tick * self.h,
            {"vr": vr},
            {"state_tick": tick, "state_stamp_ns": stamp},
        )
        sliding = fields.get("sliding", np.zeros(self.m))
        row = {"ticks": np.array([float(tick)]), "vr": vr[None], "sliding": np.asarray(sliding, dtype=float)[None]}
        self.node.publish(self.tel_key, "telemetry", self.agent, tick, tick * self.h, row)
        with self.lock:
            self.forwarded["cmd"] += 1

    def on_estimate(self, sample) -> None:
        fields = self._fields(sample, ("w",))
        with self.lock:
            state = self.state
        if fields is None or self.est_key is None:
            return
        tick = state[0] + 1 if state is not None else 0
        self.node.publish(self.est_key, "leader_estimate", self.agent, tick, tick * self.h, {"w": fields["w"].copy()})
        with self.lock:
            self.forwarded["leader_estimate"] += 1


def run_command_relay(run_json, agent: int, *, domain=None, ros: dict, report_path=None, ready_timeout=60.0) -> int:
    name = f"controller-{agent}"
    info, spec = load_place(run_json, name)
    joining = info.get("external", {}).get(name)
    if joining is None:
        raise BridgeError(f"{run_json}: {name} is not left to an outside process (smdob run --external {agent} --ros2)")
    bridge = info["processes"].get("bridge", {}).get("ros2", {})
    d = domain_id(domain if domain is not None else bridge.get("domain"))
    if not any(ros.get(k) for k in ("listen", "connect", "config")):
        # where the bridge's ROS 2 session is: its router, or the bridge itself where it listens
        # (two sessions cannot listen on one endpoint)
        ros = {"connect": list(bridge.get("connect") or []) + list(bridge.get("listen") or [])}
    zenoh.init_log_from_env_or(LOG_FILTER)
    run = info["run"]
    rsession = ros_session(ros)
    usage = ProcessUsage()
    # the plant's wait for this controller ends on its ready token: declared once the relay is
    # subscribed on both sides
    with Node([name], run, joining["listen"], joining["connect"], joining.get("zenoh_config")) as node:
        node.install_signal_handlers()
        estimated = joining["law"]["leader_velocity"] == "estimated"
        relay = CommandRelay(node, run, agent, int(joining["m"]), float(joining["rate_hz"]), estimated)
        state_sub = node.session.declare_subscriber(keys.state(run, agent), relay.on_state)
        rnode = RosNode(rsession, d, ros2.namespace(run))
        subs = [rnode.subscription(ros2.topic(run, "cmd", agent), relay.on_cmd)]
        if relay.est_key is not None:
            subs.append(rnode.subscription(ros2.topic(run, "leader_estimate", agent), relay.on_estimate))
        ok = node.handshake(spec["expect"], ready_timeout)
        print(f"smdob bridge ros2-command: {name} from {ros2.topic(run, 'cmd', agent)}, ROS domain {d}", flush=True)
        # until the launcher stops it, as every controller of the run: a relay that ended with the
        # plant's token could exit before the launcher saw the plant's own exit, which it takes
        # for a controller dead early
        if ok:
            node.stop.wait()
        for sub in (*subs, state_sub):
            sub.undeclare()
        rnode.close()
        with relay.lock:
            report = {"role": "ros2-command", "agent": agent, "forwarded": dict(relay.forwarded),
                      "rejected_ros2": dict(relay.rejected), "timing": usage.report()}  # fmt: skip
        if not ok:
            rc = node.handshake_failed(report_path, report)
        else:
            node.write_report(report_path, report)
            rc = 0
    rsession.close()
    return rc
