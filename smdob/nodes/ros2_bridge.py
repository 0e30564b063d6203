"""``smdob bridge ros2 RUN_JSON``: the run as ROS 2 topics, in ``rmw_zenoh``'s wire format.

A process of the run (``smdob run --ros2`` starts it as ``bridge``) with two zenoh sessions:

- inside the run, as ``bridge``: the generated credentials and an access-control table that
  lets it receive the telemetry of the plant and of every controller, as the recorder does,
  and put nothing.  The telemetry carries every tick's states, leader, inputs, commands,
  estimates and observer values, so the real-time processes gain no subscriber for it;
- toward ROS 2: a plain session (no credentials: what a ROS 2 machine's ``rmw_zenoh``
  opens), by default a peer connecting to the zenoh router at ``tcp/localhost:7447`` as
  ``rmw_zenoh``'s sessions do, or a router on ``--ros2-listen`` endpoints.  It is connected to
  none of the run's processes, so nothing a ROS 2 node publishes reaches the run through it.

Every telemetry message becomes one ``std_msgs/msg/Float64MultiArray`` a tick on each of its
topics (:mod:`transport.ros2`), stamped (the attachment's source timestamp) with the wall
clock at which the sender had that tick's data, as ``recording.mcap``'s log time.  A topic
that no subscriber matches (zenoh's matching status) costs no put, and the bridge subscribes
inside the run only to the telemetry whose topics are heard: an idle bridge receives nothing.
The topics stay in the ROS 2 graph either way.  The node
``/smdob/<run>/smdob_bridge`` and its publishers declare their liveliness tokens, so the
topics appear in ``ros2 node list`` and ``ros2 topic list``.  A malformed telemetry message
is counted (per reason, in the report) and dropped.  Puts toward ROS 2 use congestion control
DROP: a slow ROS 2 subscriber never holds the bridge back.

The command relay of ``--external I --ros2`` is :mod:`smdob.nodes.ros2_command`.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np
import zenoh

from transport import keys, ros2
from transport.messages import DecodeError, decode
from transport.node import Node
from transport.security import LOG_FILTER
from transport.usage import ProcessUsage

FIFO = 1 << 17  # telemetry samples; the recorder's size
POLL_S = 0.02  # the bridge drains its subscriptions this often, as the recorder does
ROUTER = "tcp/localhost:7447"  # where rmw_zenoh's sessions look for the router


class BridgeError(ValueError):
    """A run.json or an option the bridge cannot work with (one line for the command line)."""


def domain_id(given) -> int:
    """The ROS domain id: ``given``, else ``ROS_DOMAIN_ID``, else 0; BridgeError unless 0-232."""
    raw = given if given is not None else os.environ.get("ROS_DOMAIN_ID", "0") or "0"
    try:
        d = int(raw)
    except (TypeError, ValueError):
        d = -1
    if not 0 <= d <= 232:
        raise BridgeError(f"ROS domain id {raw!r}: expected a number from 0 to 232")
    return d


def ros_session(ros: dict) -> zenoh.Session:
    """The session toward ROS 2: rmw_zenoh's defaults (peer, multicast scouting off, the
    router at tcp/localhost:7447) unless endpoints or a configuration file are given.  With
    ``listen`` endpoints (and no file) it is a router there, as ``rmw_zenohd`` would be: zenoh
    peers do not forward for each other, and a ROS 2 node and the command relay, each
    connected to the bridge, must hear each other through it."""
    listen, connect = list(ros.get("listen") or []), list(ros.get("connect") or [])
    if ros.get("config"):
        try:
            conf = zenoh.Config.from_file(str(ros["config"]))
        except Exception as exc:
            raise BridgeError(f"--ros-zenoh-config {ros['config']}: {exc}") from None
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"router"' if listen else '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
    if not ros.get("config") and not listen and not connect:
        connect = [ROUTER]
    try:
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        raise BridgeError(f"ROS 2 side: {exc}") from None


def load_place(run_json, name: str) -> tuple[dict, dict]:
    info = json.loads(open(run_json, encoding="utf-8").read())
    spec = info.get("processes", {}).get(name)
    if spec is None:
        hint = "smdob run --ros2" if name == "bridge" else f"smdob run --external {name.split('-')[-1]} --ros2"
        raise BridgeError(f"{run_json}: the run has no place for {name} (start it with {hint})")
    return info, spec


class RosNode:
    """The bridge's ROS 2 node on the ROS 2 session: its liveliness token, its publishers
    (each a zenoh publisher on its data key, its token, gid and sequence number)."""

    def __init__(self, session: zenoh.Session, domain: int, ns: str):
        self.session, self.domain, self.ns = session, domain, ns
        self.zid = str(session.info.zid())
        self.tokens = [session.liveliness().declare_token(ros2.node_token(domain, self.zid, ns))]
        self.pubs: dict[str, list] = {}  # topic -> [publisher, gid, next sequence number, heard]
        self.listeners = []
        self.entities = 0
        self.changes = 0  # matching changes so far

    def publisher(self, topic: str) -> None:
        """A publisher on ``topic``, its token, and whether a subscriber matches it now
        (zenoh's matching status, kept by a listener that runs only when it changes)."""
        self.entities += 1
        key = ros2.data_key(self.domain, topic)
        token = ros2.entity_token("MP", self.domain, self.zid, self.ns, self.entities, topic)
        pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)
        entry = self.pubs[topic] = [pub, ros2.gid(token), 1, False]

        def on_matching(status, entry=entry):
            entry[3] = bool(status.matching)
            self.changes += 1  # read by the main thread: an int's increment needs no lock there

        self.listeners.append(pub.declare_matching_listener(on_matching))
        entry[3] = entry[3] or bool(pub.matching_status.matching)
        self.tokens.append(self.session.liveliness().declare_token(token))

    def heard(self, topic: str) -> bool:
        """Whether a subscriber (a ROS 2 node's, a router's on its behalf) matches ``topic``."""
        return self.pubs[topic][3]

    def any_heard(self) -> bool:
        return any(entry[3] for entry in self.pubs.values())

    def subscription(self, topic: str, handler):
        self.entities += 1
        token = ros2.entity_token("MS", self.domain, self.zid, self.ns, self.entities, topic)
        sub = self.session.declare_subscriber(ros2.data_key(self.domain, topic), handler)
        self.tokens.append(self.session.liveliness().declare_token(token))
        return sub

    def put(self, topic: str, payload: bytes, stamp_ns: int) -> None:
        entry = self.pubs[topic]
        entry[0].put(payload, attachment=ros2.attachment(entry[2], stamp_ns, entry[1]))
        entry[2] += 1

    def close(self) -> None:
        for listener in self.listeners:
            listener.undeclare()
        for tok in self.tokens:
            tok.undeclare()
        for entry in self.pubs.values():
            entry[0].undeclare()


class Republisher:
    """Telemetry messages of the run to ROS 2 messages, one a tick on each topic.

    A message's fields are joined once for all its rows (one array per topic kind, a row per
    tick), and each ROS 2 payload is then the layout's CDR prefix and a row's bytes
    (``tests/test_ros2.py`` holds every payload equal to rosbags' serialisation; the bridge's
    CPU in a run is its line of ``summary.json``, README)."""

    def __init__(self, rnode: RosNode, run: str, n: int, rate_hz: float, estimated: bool, skip_cmd=()):
        self.rnode, self.run, self.n = rnode, run, n
        self.period_ns = int(round(1e9 / rate_hz))
        self.enc = ros2.Encoder()
        self.topics = {}
        for name, kind, agent in ros2.topics(run, n, estimated):
            if kind == "cmd" and agent in skip_cmd:
                continue  # a ROS 2 node publishes it (--external I --ros2)
            rnode.publisher(name)
            self.topics[(kind, agent)] = name
        self.published = 0
        self.unheard = 0  # ROS 2 messages not sent: no subscriber matched their topic
        self.idle = 0  # telemetry messages not even decoded: no subscriber matched any of their topics
        self.rejected: dict[str, int] = {}
        self._prefixes: dict[tuple, bytes] = {}

    def reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def prefix(self, kind: str, fields: dict) -> bytes:
        """The CDR bytes before the values, for ``kind`` with the fields (name: one row's values)."""
        key = (kind, *((name, int(np.size(v))) for name, v in fields.items()))
        pre = self._prefixes.get(key)
        if pre is None:
            pre = self._prefixes[key] = self.enc.prefix(ros2.layout_of(kind, fields))
        return pre

    def _rows(self, kind: str, agent: int, rows: dict, stamps: list[int]) -> None:
        """Publish on ``kind``'s topic of ``agent`` one message per tick: ``rows`` the fields,
        each an array with a row per tick, in the order of :data:`transport.ros2.FIELDS`."""
        name = self.topics.get((kind, agent))
        if name is None:
            return
        if not self.rnode.heard(name):  # nobody subscribes: nothing to send (the topic stays in the graph)
            self.unheard += len(stamps)
            return
        pre = self.prefix(kind, {k: v[0] for k, v in rows.items()})
        joined = np.concatenate([v.reshape(len(stamps), -1) for v in rows.values()], axis=1).astype("<f8", copy=False)
        put = self.rnode.put
        for r, stamp in enumerate(stamps):
            put(name, pre + joined[r].tobytes(), stamp)
        self.published += len(stamps)

    def wanted(self, kind: str, agent: int) -> bool:
        """Whether a telemetry message of ``kind`` from ``agent`` feeds a topic that is heard."""
        if kind == "plant":
            names = [self.topics.get(("leader", 0)), self.topics.get(("plant", 0))]
            names += [self.topics.get(("state", i + 1)) for i in range(self.n)]
        else:
            names = [self.topics.get((k, agent)) for k in ("cmd", "telemetry", "leader_estimate")]
        return any(name is not None and self.rnode.heard(name) for name in names)

    def handle(self, key: str, payload: bytes) -> None:
        if not self.rnode.any_heard():
            self.idle += 1
            return
        try:
            kind, agent = keys.parse(key)
        except ValueError:
            self.reject("key")
            return
        if kind not in ("plant", "telemetry") or (kind == "telemetry" and not 1 <= agent <= self.n):
            self.reject("agent" if kind == "telemetry" else "kind")
            return
        if not self.wanted(kind, agent):  # none of its topics is heard: not worth its decode
            self.idle += 1
            return
        try:
            msg = decode(payload, kind=kind, agent=agent)
            if kind == "plant" and (msg.arrays["x"].ndim != 3 or msg.arrays["x"].shape[1] != self.n):
                raise DecodeError("shape", f"plant telemetry of {msg.arrays['x'].shape[1:]} states")
        except DecodeError as exc:
            self.reject(exc.reason)
            return
        a = msg.arrays
        ticks = a["ticks"].astype(int).tolist()
        if not ticks:
            return
        last = ticks[-1]
        stamps = [msg.stamp_ns - (last - tk) * self.period_ns for tk in ticks]  # the sender had tick tk's data then
        if kind == "plant":
            self._rows("leader", 0, {"x0": a["x0"], "v0": a["v0"]}, stamps)
            xv = np.concatenate((a["x"], a["v"]), axis=2)  # (ticks, n, 2m): x then v of each follower
            m = a["x"].shape[2]
            for i in range(self.n):
                self._rows("state", i + 1, {"x": xv[:, i, :m], "v": xv[:, i, m:]}, stamps)
            self._rows("plant", 0, {"u": a["u"], "fallback": (a["fallback"] > 0).astype(float)}, stamps)
            return
        self._rows("cmd", agent, {"vr": a["vr"]}, stamps)
        self._rows("telemetry", agent, {k: a[k] for k in ros2.FIELDS["telemetry"] if k in a}, stamps)
        if "w" in a:
            self._rows("leader_estimate", agent, {"w": a["w"]}, stamps)


class Telemetry:
    """The bridge's subscriptions inside the run: the telemetry of the followers (and the plant)
    whose topics a ROS 2 subscriber hears, and no other, declared and undeclared as matching
    changes (in the main thread, never in zenoh's): an idle bridge receives nothing."""

    def __init__(self, session: zenoh.Session, run: str, rep: Republisher):
        self.session, self.rep, self.seen = session, rep, -1
        self.keys = {keys.plant_telemetry(run): ("plant", 0)}
        self.keys.update({keys.telemetry(run, i): ("telemetry", i) for i in range(1, rep.n + 1)})
        self.subs: dict[str, zenoh.Subscriber] = {}

    def update(self) -> None:
        if self.rep.rnode.changes == self.seen:
            return
        self.seen = self.rep.rnode.changes
        for key, (kind, agent) in self.keys.items():
            wanted, sub = self.rep.wanted(kind, agent), self.subs.get(key)
            if wanted and sub is None:
                self.subs[key] = self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(FIFO))
            elif sub is not None and not wanted:
                self.drain_one(key, sub)
                sub.undeclare()
                del self.subs[key]

    def drain_one(self, key: str, sub) -> int:
        n = 0
        while (sample := sub.try_recv()) is not None:
            self.rep.handle(key, sample.payload.to_bytes())
            n += 1
        return n

    def drain(self) -> int:
        return sum(self.drain_one(key, sub) for key, sub in self.subs.items())

    def close(self) -> None:
        for sub in self.subs.values():
            sub.undeclare()
        self.subs.clear()


def run_bridge(run_json, *, domain=None, ros: dict, report_path=None, ready_timeout: float = 60.0) -> int:
    info, spec = load_place(run_json, "bridge")
    bridge = spec.get("ros2", {})
    d = domain_id(domain if domain is not None else bridge.get("domain"))
    ros = {k: ros.get(k) or bridge.get(k) for k in ("listen", "connect", "config")}
    zenoh.init_log_from_env_or(LOG_FILTER)
    run, view = info["run"], spec["view"]
    rsession = ros_session(ros)
    usage = ProcessUsage()
    with Node(["bridge"], run, spec["listen"], spec["connect"], spec.get("zenoh_config")) as node:
        node.install_signal_handlers()
        rnode = RosNode(rsession, d, ros2.namespace(run))
        rep = Republisher(
            rnode,
            run,
            int(view["n"]),
            float(view["rate_hz"]),
            bool(view["estimated"]),
            set(spec.get("ros2_commands", [])),
        )
        print(
            f"smdob bridge ros2: run {run} as {ros2.namespace(run)} on ROS domain {d}, zenoh id {rnode.zid}, "
            f"{len(rep.topics)} topics of {ros2.TYPE}",
            flush=True,
        )
        wait_s = float(bridge.get("wait_s") or 0.0)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and not rnode.any_heard() and not node.stop.is_set():
            node.stop.wait(0.02)  # --ros2-wait: the run starts once a ROS 2 subscriber is there
        telemetry = Telemetry(node.session, run, rep)
        telemetry.update()
        ok = node.handshake(spec["expect"], ready_timeout)
        active = []  # the process's CPU from the plant's first tick on (the run's ticks, not its start)
        while ok and not node.stop.wait(POLL_S):
            telemetry.update()
            telemetry.drain()
            if not active and node.seen("ready") >= {"plant"}:
                active.append(ProcessUsage())
        telemetry.drain()
        telemetry.close()
        rnode.close()
        report = {
            "role": "bridge",
            "ros2": {
                "domain": d,
                "zid": rnode.zid,
                "namespace": ros2.namespace(run),
                "topics": sorted(rep.topics.values()),
            },
            "published": rep.published,
            "unheard": rep.unheard,
            "idle_telemetry": rep.idle,
            "rejected_telemetry": rep.rejected,
            "timing": usage.report(),
            "republishing": active[0].report() if active else None,
        }
        if not ok:
            rc = node.handshake_failed(report_path, report)
        else:
            node.write_report(report_path, report)
            rc = 0
    rsession.close()
    return rc
