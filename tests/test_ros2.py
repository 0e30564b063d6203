"""Issue 34: a run as ROS 2 sees it.  The rmw_zenoh key expressions, liveliness tokens and
attachment built by hand from the rules of rmw_zenoh's design document and sources; the
type hash and the CDR payloads against rosbags and zenoh-ros2-sdk (implementations this
project did not write); the bag export read back with rosbags, count for count and value for
value; the bridge's grants; bad input.  The live bridge, with real processes, is
tests/test_ros2_live.py."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import zenoh

from smdob.cli.commands import sim_run_id
from smdob.results.mcap_io import mcap_from_trajectories, read_mcap
from smdob.scenario import load
from smdob.sim.runner import simulate
from smdob.wiring import flows
from transport import keys, ros2
from transport.messages import Message, encode
from transport.security import acl

rosbags = pytest.importorskip("rosbags")

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
F64 = "std_msgs::msg::dds_::Float64MultiArray_"


def test_type_hash_is_what_rosbags_and_zenoh_ros2_sdk_compute(tmp_path, monkeypatch):
    from rosbags.typesys import Stores, get_typestore

    assert get_typestore(Stores.ROS2_JAZZY).hash_rihs01(ros2.TYPE) == ros2.TYPE_HASH
    # the SDK computes it from the .msg texts; a local directory of them, and no clone allowed
    sdk = pytest.importorskip("zenoh_ros2_sdk")
    from zenoh_ros2_sdk import utils
    from zenoh_ros2_sdk.message_registry import MessageRegistry

    for name, text in ros2.MSG_DEFS.items():
        f = tmp_path / f"{name}.msg"
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)
    monkeypatch.setattr(sdk.message_registry, "get_message_file_path", lambda *a, **k: pytest.fail("would clone"))
    deps = utils.load_dependencies_recursive(ros2.TYPE, ros2.MSG_DEFS[ros2.TYPE], MessageRegistry(str(tmp_path)))
    assert set(deps) == {"std_msgs/msg/MultiArrayLayout", "std_msgs/msg/MultiArrayDimension"}
    assert utils.get_type_hash(ros2.TYPE, ros2.MSG_DEFS[ros2.TYPE], deps) == ros2.TYPE_HASH
    assert ros2.DDS_TYPE == F64


def test_keys_and_tokens_are_the_design_document_s_built_by_hand():
    """``<domain>/<topic>/<type>/<hash>``; ``@ros2_lv/<domain>/<zid>/<nid>/<id>/<kind>/<enclave>/
    <namespace>/<node>[/<topic>/<type>/<hash>/<qos>]``, every ``/`` of a name written ``%``."""
    run, zid, h = "paper-3f2a1c", "1f2e3d4c5b6a79881f2e3d4c5b6a7988", ros2.TYPE_HASH
    assert ros2.namespace(run) == "/smdob/paper_3f2a1c" and ros2.ros_name("7x-y") == "r7x_y"
    assert ros2.ros_name("a--b") == "a_b" and ros2.ros_name("a__b") == "a_b"  # ROS names have no "__"
    t = ros2.topic(run, "state", 1)
    assert t == "/smdob/paper_3f2a1c/agent_1/state"
    assert ros2.data_key(7, t) == f"7/smdob/paper_3f2a1c/agent_1/state/{F64}/{h}"
    node = ros2.node_token(7, zid, ros2.namespace(run))
    assert node == f"@ros2_lv/7/{zid}/0/0/NN/%/%smdob%paper_3f2a1c/smdob_bridge"
    pub = ros2.entity_token("MP", 7, zid, ros2.namespace(run), 3, t)
    assert pub == (
        f"@ros2_lv/7/{zid}/0/3/MP/%/%smdob%paper_3f2a1c/smdob_bridge/%smdob%paper_3f2a1c%agent_1%state/{F64}/{h}/"
        "1:2:1,10:,:,:,,"
    )
    # strict checks rmw_zenoh applies on receipt: 9 parts for a node, 13 for a publisher, none empty;
    # and zenoh takes each as a key expression
    assert len(node.split("/")) == 9 and len(pub.split("/")) == 13
    assert all(node.split("/")) and all(pub.split("/"))
    for k in (node, pub, ros2.data_key(7, t)):
        assert str(zenoh.KeyExpr(k)) == k
    qos = pub.split("/")[-1].split(":")  # reliability, durability, history, deadline, lifespan, liveliness
    assert qos[:3] == ["1", "2", "1,10"] and qos[3:] == [",", ",", ",,"]
    topics = ros2.topics(run, 4, estimated=True)
    assert len(topics) == 2 + 4 * 4 and len({n for n, _, _ in topics}) == len(topics)
    assert all(n.startswith("/smdob/paper_3f2a1c/") for n, _, _ in topics)


def test_attachment_is_33_bytes_sequence_stamp_and_gid():
    g = ros2.gid("@ros2_lv/0/abc/0/1/MP/x")
    raw = ros2.attachment(5, 1_700_000_000_123_456_789, g)
    assert len(raw) == 33 and len(g) == 16
    assert int.from_bytes(raw[0:8], "little") == 5 and int.from_bytes(raw[8:16], "little") == 1_700_000_000_123_456_789
    assert raw[16] == 0x10 and raw[17:] == g
    assert ros2.parse_attachment(raw) == (5, 1_700_000_000_123_456_789, g)
    for bad in (raw[:-1], raw[:16] + b"\x0f" + g):
        with pytest.raises(ValueError):
            ros2.parse_attachment(bad)
    assert ros2.gid("a") != ros2.gid("b")


def test_payloads_equal_rosbags_serialisation_and_decode_back():
    enc = ros2.Encoder()
    rng = np.random.default_rng(34)
    for _ in range(200):
        fields = int(rng.integers(1, 5))
        layout = tuple((f"f{k}" + "x" * int(rng.integers(0, 4)), int(rng.integers(1, 7))) for k in range(fields))
        data = rng.normal(size=sum(s for _, s in layout)) * 10.0 ** rng.integers(-5, 5)
        raw = enc.encode(layout, data)
        assert raw == enc.serialize(layout, data), layout
        assert raw[:4] == ros2.CDR_HEADER
        back_layout, back = enc.decode(raw)
        assert back_layout == layout and np.array_equal(back, data)
    for size in (0, 1, 5):  # a bare array, no layout: as a ROS 2 node may publish one
        data = rng.normal(size=size)
        assert enc.encode((), data) == enc.serialize((), data)


def _sim_run(tmp_path):
    sc = load(PAPER, ["duration_s=1", "controller.rate_hz=200"])
    run = sim_run_id(sc)
    mcap_from_trajectories(sc, simulate(sc), tmp_path / "recording.mcap", run)
    return sc, run


def assert_bag_equals_recording(run_dir, bag):
    """Every message of run_dir/recording.mcap in the bag, on its topic, in order, value for value."""
    from smdob.results.ros2_bag import read_bag

    want: dict[str, list] = {}
    offset = None
    for key, kind, agent, fields, log_ns, pub_ns in read_mcap(pathlib.Path(run_dir) / "recording.mcap", times=True):
        offset = log_ns - pub_ns if offset is None else offset  # the bag's clock: the run's start
        name = ros2.topic(key.split("/")[1], kind, agent)
        want.setdefault(name, []).append((pub_ns + offset, ros2.layout_of(kind, fields), ros2.values_of(kind, fields)))
    for rows in want.values():  # in tick order (the recording's log times may swap two ticks)
        rows.sort(key=lambda r: r[0])
    got: dict[str, list] = {}
    for name, stamp, layout, data in read_bag(bag):
        got.setdefault(name, []).append((stamp, layout, data))
    assert {k: len(v) for k, v in got.items()} == {k: len(v) for k, v in want.items()}
    for name, rows in want.items():
        for (s0, l0, d0), (s1, l1, d1) in zip(rows, got[name]):
            assert s0 == s1 and l0 == l1 and np.array_equal(d0, d1), name
    return {k: len(v) for k, v in got.items()}


def test_bag_export_holds_every_recorded_message_count_for_count_and_value_for_value(tmp_path):
    from rosbags.rosbag2 import Reader

    sc, run = _sim_run(tmp_path)
    out = tmp_path / "bag"
    r = subprocess.run(
        [sys.executable, "-m", "smdob.cli", "export", str(tmp_path), "--ros2-bag", str(out)],
        cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    counts = assert_bag_equals_recording(tmp_path, out)
    assert counts[ros2.topic(run, "state", 1)] == sc.ticks + 1 and counts[ros2.topic(run, "cmd", 4)] == sc.ticks
    assert set(counts) == {n for n, _, _ in ros2.topics(run, sc.n, sc.estimated)}
    with Reader(out) as reader:  # the connections as rosbags reads them back
        assert {c.msgtype for c in reader.connections} == {ros2.TYPE}
        assert {c.ext.serialization_format for c in reader.connections} == {"cdr"}
    from ruamel.yaml import YAML  # rosbags' own YAML reader: metadata.yaml, what ros2 bag info reads

    meta = YAML(typ="safe").load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap" and meta["message_count"] == sum(counts.values())
    assert {t["topic_metadata"]["type_description_hash"] for t in meta["topics_with_message_count"]} == {ros2.TYPE_HASH}
    assert all(f["path"].endswith(".mcap") for f in meta["files"])
    # a second reader: the mcap package with mcap-ros2-support decodes the bag's file from the
    # ros2msg schema stored in it (what rosbag2's MCAP storage plays back), to the same messages
    mcap_ros2 = pytest.importorskip("mcap_ros2.decoder")
    from mcap.reader import make_reader

    (file,) = out.glob("*.mcap")
    with open(file, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[mcap_ros2.DecoderFactory()])
        schemas = {(sc.name, sc.encoding) for sc in reader.get_summary().schemas.values()}
        decoded = [(ch.topic, [(d.label, d.size) for d in m.layout.dim], list(m.data))
                   for _, ch, _, m in reader.iter_decoded_messages()]  # fmt: skip
    assert schemas == {(ros2.TYPE, "ros2msg")}
    from smdob.results.ros2_bag import read_bag

    assert decoded == [(t, [tuple(x) for x in lay], list(data)) for t, _, lay, data in read_bag(out)]
    # the recording keeps its JSON channels
    assert all(isinstance(f, dict) for *_, f in read_mcap(tmp_path / "recording.mcap"))


@pytest.mark.parametrize(
    "argv, says",
    [
        (["export", "{tmp}", "--ros2-bag", "{tmp}/bag"], "no recording.mcap"),
        (["export", "{tmp}/r", "--ros2-bag", "{tmp}/r"], "exists already"),
        (["export", "{tmp}"], "--ros2-bag"),
        (["bridge", "ros2", "{tmp}"], "no run.json"),
        (["bridge", "ros2", "{tmp}/r/run.json"], "no place for bridge"),
        (["bridge", "ros2", "{tmp}/r/run.json", "--domain", "x"], "invalid int"),
        (["bridge", "ros2", "{tmp}/r/run.json", "--domain", "500"], "no place for bridge"),
        (["run", str(PAPER), "--ros2-domain", "3"], "need --ros2"),
        (["run", str(PAPER), "--ros2-wait", "3"], "need --ros2"),
        (["run", str(PAPER), "--ros2", "--ros2-wait", "-1"], "0 to 3600"),
        (["run", str(PAPER), "--ros2", "--ros2-domain", "300"], "0 to 232"),
    ],
)
def test_bad_arguments_are_one_line_and_status_2(tmp_path, argv, says):
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "recording.mcap").write_bytes(b"")
    (tmp_path / "r" / "run.json").write_text(json.dumps({"run": "x", "processes": {}}))
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    r = subprocess.run([sys.executable, "-m", "smdob.cli", *argv], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and says in r.stderr, r.stderr


def test_the_bridge_is_granted_the_telemetry_and_nothing_else():
    sc = load(PAPER, [])
    run = "r1"
    procs = {"plant": {}, "recorder": {}, "bridge": {}, **{f"controller-{i}": {"agents": [i]} for i in range(1, 5)}}
    f = flows(sc.graph, sc.estimated, run, procs)
    assert all(not peer["out"] for peer in f["bridge"].values())
    heard = set().union(*(peer["in"] for peer in f["bridge"].values()))
    assert heard == {keys.plant_telemetry(run), *(keys.telemetry(run, i) for i in range(1, 5))}
    assert f["bridge"]["plant"]["in"] == {keys.plant_telemetry(run)}
    table = acl(run, "bridge", f["bridge"], {p: f"{k + 1:x}" * 8 for k, p in enumerate(procs)})
    puts = [r for r in table["rules"] if "put" in r["messages"]]
    assert puts and all(r["flows"] == ["ingress"] for r in puts)  # it receives; it sends to no one
    assert table["default_permission"] == "deny"


class FakeRos:
    """The ROS 2 side of a bridge, in process: what it was asked to publish; ``deaf`` topics
    have no subscriber."""

    def __init__(self, deaf=()):
        self.sent: list[tuple[str, bytes, int]] = []
        self.deaf = set(deaf)
        self.topics = []

    def publisher(self, topic):
        self.topics.append(topic)

    def heard(self, topic):
        return topic not in self.deaf

    def any_heard(self):
        return bool(set(self.topics) - self.deaf)

    def put(self, topic, payload, stamp):
        self.sent.append((topic, payload, stamp))


def test_the_republisher_maps_a_telemetry_message_row_by_row_and_drops_malformed_ones():
    from smdob.nodes.ros2_bridge import Republisher

    n, m, rate, run = 3, 2, 200.0, "r1"
    fake = FakeRos()
    rep = Republisher(fake, run, n, rate, estimated=True)
    rng = np.random.default_rng(7)
    arrays = {
        "ticks": np.array([10.0, 11.0]), "x": rng.normal(size=(2, n, m)), "v": rng.normal(size=(2, n, m)),
        "x0": rng.normal(size=(2, m)), "v0": rng.normal(size=(2, m)), "u": rng.normal(size=(2, n, m)),
        "fallback": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]),
    }  # fmt: skip
    stamp = 1_000_000_000_000
    rep.handle(keys.plant_telemetry(run), encode(Message("plant", 0, 3, 11, 0.055, stamp, arrays, {}, 9)))
    bad = [b"", b"\x00garbage", encode(Message("plant", 0, 4, 12, 0.06, stamp, {**arrays, "x": arrays["x"][:, :2]}))]
    for payload in bad:
        rep.handle(keys.plant_telemetry(run), payload)
    rep.handle("smdob/r1/agent/9/telemetry", b"\x80")
    assert sum(rep.rejected.values()) == 4 and rep.published == 2 * (n + 2)
    enc = ros2.Encoder()
    by_topic: dict[str, list] = {}
    for topic, payload, st in fake.sent:
        by_topic.setdefault(topic, []).append((enc.decode(payload), st))
    (lay, data), st = by_topic[ros2.topic(run, "state", 2)][0]
    assert lay == (("x", m), ("v", m)) and np.array_equal(data, np.concatenate((arrays["x"][0, 1], arrays["v"][0, 1])))
    assert st == stamp - 5_000_000  # tick 10 of a batch stamped at tick 11, one period earlier
    (lay, data), _ = by_topic[ros2.topic(run, "plant")][0]
    assert lay == (("u", n * m), ("fallback", n)) and np.array_equal(data[n * m :], [0.0, 1.0, 0.0])
    for _topic, payload, _ in fake.sent:  # each payload is rosbags' serialisation of what it decodes to
        lay, data = enc.decode(payload)
        assert enc.serialize(lay, data) == payload


def test_a_topic_nobody_hears_costs_no_put_and_no_subscriber_at_all_no_decode():
    from smdob.nodes.ros2_bridge import Republisher

    run, n = "r1", 2
    names = [t for t, _, _ in ros2.topics(run, n, estimated=False)]
    arrays = {"ticks": np.array([3.0]), "x": np.ones((1, n, 1)), "v": np.ones((1, n, 1)), "x0": np.ones((1, 1)),
              "v0": np.ones((1, 1)), "u": np.ones((1, n, 1)), "fallback": np.zeros((1, n))}  # fmt: skip
    payload = encode(Message("plant", 0, 0, 3, 0.015, 10**12, arrays, {}, 1))
    fake = FakeRos(deaf=[t for t in names if t != ros2.topic(run, "state", 2)])
    rep = Republisher(fake, run, n, 200.0, estimated=False)
    rep.handle(keys.plant_telemetry(run), payload)
    assert [t for t, _, _ in fake.sent] == [ros2.topic(run, "state", 2)] and rep.unheard == n + 1
    rep.handle(keys.telemetry(run, 1), b"not decoded: none of agent 1's topics is heard")
    assert rep.idle == 1 and not rep.rejected
    deaf = FakeRos(deaf=names)
    rep = Republisher(deaf, run, n, 200.0, estimated=False)
    rep.handle(keys.plant_telemetry(run), b"not even msgpack")
    assert rep.idle == 1 and not rep.rejected and not deaf.sent


class FakeNode:
    """A run-side node, in process: what the relay publishes."""

    def __init__(self):
        self.out: list[tuple] = []

    def publisher(self, key):
        pass

    def publish(self, key, kind, agent, tick, t, arrays, scalars=None):
        self.out.append((key, kind, agent, tick, arrays, scalars))


class Sample:
    def __init__(self, payload: bytes):
        self.payload = SimpleNamespace(to_bytes=lambda: payload)


def test_the_command_relay_forwards_a_ros2_command_and_counts_what_it_drops():
    from smdob.nodes.ros2_command import CommandRelay

    node, run, m = FakeNode(), "r1", 2
    relay = CommandRelay(node, run, 2, m, 200.0, estimated=True)
    enc = ros2.Encoder()
    good = enc.encode((("vr", m),), np.array([0.5, -1.0]))
    relay.on_cmd(Sample(good))  # before any state of follower 2: nothing to stamp it with
    state = encode(Message("state", 2, 0, 40, 0.2, 123456789, {"x": np.zeros(m), "v": np.zeros(m)}, {}, 5))
    relay.on_state(Sample(state))
    relay.on_state(Sample(b"junk"))
    for bad in (b"", b"\x00\x01\x00\x00junk", enc.encode((("vr", m + 1),), np.zeros(m + 1)),
                enc.encode((("vr", m),), np.array([np.nan, 0.0])), enc.encode((("u", m),), np.zeros(m))):  # fmt: skip
        relay.on_cmd(Sample(bad))
    relay.on_cmd(Sample(good))
    relay.on_cmd(Sample(enc.encode((), np.array([2.0, 3.0]))))  # a bare array of m values is vr
    relay.on_estimate(Sample(enc.encode((("w", m),), np.array([1.0, 1.0]))))
    assert relay.rejected == {"before-state": 1, "state-malformed": 1, "cdr": 2, "layout": 3}
    assert relay.forwarded == {"cmd": 2, "leader_estimate": 1}
    cmds = [o for o in node.out if o[1] == "cmd"]
    assert [c[4]["vr"].tolist() for c in cmds] == [[0.5, -1.0], [2.0, 3.0]]
    assert all(c[0] == keys.cmd(run, 2) and c[3] == 40 and c[5] == {"state_tick": 40, "state_stamp_ns": 123456789}
               for c in cmds)  # fmt: skip
    tel = [o for o in node.out if o[1] == "telemetry"]
    assert len(tel) == 2 and tel[0][4]["vr"].shape == (1, m) and tel[0][4]["ticks"].tolist() == [40.0]
    est = [o for o in node.out if o[1] == "leader_estimate"]
    assert est[0][0] == keys.leader_estimate(run, 2) and est[0][3] == 41


def test_names_keys_and_hash_agree_with_pamoja_ros2():
    """pamoja-ros2, another implementation of ROS 2's names and rmw_zenoh's keys (it cannot
    subscribe, so it checks the rules only): every topic name valid, the data keys, the DDS type
    name, the mangling and the hash's digest the same."""
    p = pytest.importorskip("pamoja.ros2")
    rng = np.random.default_rng(5)
    runs = ["paper-3f2a1c", "7x-y", "a--b", "x.y", "_x_", "".join(rng.choice(list("ab-_9"), size=12))]
    for run in runs:
        for name, _, _ in ros2.topics(run, 3, estimated=True):
            assert p.is_valid_name(name), (run, name)
            assert p.entity_key(4, name, ros2.TYPE, ros2.TYPE_HASH) == ros2.data_key(4, name)
            assert p.percent_mangle(name) == ros2.mangle(name)
    assert p.dds_type_name(ros2.TYPE) == ros2.DDS_TYPE
    assert p.type_hash_digest(ros2.TYPE_HASH).hex() == ros2.TYPE_HASH.removeprefix("RIHS01_")
