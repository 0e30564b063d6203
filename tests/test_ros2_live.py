"""Issue 34, live: ``smdob run --ros2`` with real processes, and zenoh-ros2-sdk (an rmw_zenoh
client this project did not write, tests/ros2_peer.py) as the ROS 2 subscriber of agent 1's
state; the run's bag export against its recording."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys
import time

import numpy as np
import pytest
from gauge import HostGauge
from test_ros2 import assert_bag_equals_recording  # tests/ is on pytest's path

from smdob.results.mcap_io import read_mcap
from transport import keys, ros2
from transport.session import free_port

pytestmark = pytest.mark.realtime  # real processes on deadlines: run alone

pytest.importorskip("rosbags")
pytest.importorskip("zenoh_ros2_sdk")

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
RATE = 200


def _wait_file(path: pathlib.Path, proc: subprocess.Popen, timeout: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists():
            try:
                return json.loads(path.read_text())
            except ValueError:
                pass  # being written
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    proc.kill()
    raise AssertionError(f"{path} never came: {proc.communicate()}")


def _recorded_state(out: pathlib.Path, run: str, agent: int) -> list[list[float]]:
    """Follower ``agent``'s states in the recording, in tick order (its log times may swap two)."""
    rows = [
        (f["tick"], [*f["x"], *f["v"]])
        for key, kind, a, f in read_mcap(out / "recording.mcap")
        if kind == "state" and a == agent and key == keys.state(run, agent)
    ]
    return [r for _, r in sorted(rows, key=lambda r: r[0])]


def test_an_independent_ros2_subscriber_gets_agent_1_s_state_at_the_run_s_rate_as_recorded(tmp_path):
    out, port = tmp_path / "run", free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run_cmd = [sys.executable, "-m", "smdob.cli", "run", str(PAPER), "--out", str(out), "--no-figures", "--duration",
               "5", "--set", f"controller.rate_hz={RATE}", "--ros2", "--ros2-listen", endpoint,
               "--ros2-wait", "30"]  # fmt: skip
    proc = subprocess.Popen(run_cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    info = _wait_file(out / "run.json", proc)
    run = info["run"]
    topic = ros2.topic(run, "state", 1)
    peer_out = tmp_path / "peer.json"
    peer = subprocess.Popen(
        [sys.executable, str(ROOT / "tests" / "ros2_peer.py"), endpoint, topic, "40", str(peer_out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    p_out, p_err = peer.communicate(timeout=60)
    assert peer.returncode == 0 and peer_out.exists(), p_err
    got = json.loads(peer_out.read_text())

    # the SDK found the type hash from the .msg texts itself, and the topic in its graph
    assert got["type_hash"] == ros2.TYPE_HASH and got["key"] == ros2.data_key(0, topic)
    graph = {name: types for name, types in got["graph"]}
    want = {name for name, _, _ in ros2.topics(run, 4, estimated=True)}
    assert want <= set(graph), got["graph"]
    assert all(graph[name] == [ros2.TYPE] for name in want)

    # the bridge's tokens, exactly as the rules build them from its zenoh id: a node, a publisher a topic
    zid, ns = json.loads((out / "reports" / "bridge.json").read_text())["ros2"]["zid"], ros2.namespace(run)
    expected = {ros2.node_token(0, zid, ns)}
    expected |= {
        ros2.entity_token("MP", 0, zid, ns, k, name) for k, (name, _, _) in enumerate(ros2.topics(run, 4, True), 1)
    }
    assert {t for t in got["tokens"] if f"/{zid}/" in t} == expected

    # decoded to the recording's values: a run of consecutive ticks, none missing, none changed
    recorded = _recorded_state(out, run, 1)
    msgs = got["messages"]
    # (--ros2-wait: the run started once the subscriber was there, so it heard every tick)
    assert all(m["layout"] == [["x", 1], ["v", 1]] for m in msgs)
    assert [m["data"] for m in msgs] == recorded

    # the attachment, strictly: 33 bytes, sequence numbers one by one, one gid, stamps at the rate
    att = [bytes.fromhex(a) for a in got["attachments"]]
    parsed = [ros2.parse_attachment(a) for a in att]  # raises unless the exact 33-byte form
    seqs, stamps, gids = zip(*parsed)
    assert list(seqs) == list(range(seqs[0], seqs[0] + len(seqs))) and len(set(gids)) == 1
    rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9)
    assert abs(rate - RATE) < 0.02 * RATE, rate
    assert len(att) >= len(msgs)

    # the bridge took every telemetry message, and kept its place: no malformed one
    report = json.loads((out / "reports" / "bridge.json").read_text())
    assert report["rejected_telemetry"] == {} and report["published"] > 0
    # only the heard topic was put (the others stay in the graph), and every put arrived
    assert report["published"] == len(msgs) == len(att)
    assert report["ros2"]["topics"] == sorted(want)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["timing"]["processes"]["bridge"]["cpu_per_s"] is not None

    # and the run's bag holds every message the recorder kept
    r = subprocess.run(
        [sys.executable, "-m", "smdob.cli", "export", str(out), "--ros2-bag", str(out / "bag")],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    counts = assert_bag_equals_recording(out, out / "bag")
    assert counts[topic] == len(recorded)
    assert np.isfinite(np.array(recorded)).all()


def test_a_ros2_node_is_follower_2_s_controller_through_the_command_relay(tmp_path):
    """``--external 2 --ros2``: a zenoh-ros2-sdk node (tests/ros2_controller.py) hears follower 2's
    state and the leader's from the bridge and commands follower 2 on ``agent_2/cmd``; the relay,
    as controller-2, hands each command to the plant."""
    out, port = tmp_path / "run", free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run_cmd = [sys.executable, "-m", "smdob.cli", "run", str(PAPER), "--out", str(out), "--no-figures", "--duration",
               "5", "--set", f"controller.rate_hz={RATE}", "--external", "2", "--ros2",
               "--ros2-listen", endpoint, "--ros2-wait", "30"]  # fmt: skip
    with HostGauge(RATE) as gauge:  # the node is a Python loop in a seventh process: the host's to hold
        proc = subprocess.Popen(run_cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        info = _wait_file(out / "run.json", proc)
        node_out = tmp_path / "node.json"
        node = subprocess.Popen(
            [sys.executable, str(ROOT / "tests" / "ros2_controller.py"), endpoint, ros2.namespace(info["run"]), "2",
             "60", str(node_out)],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        stdout, stderr = proc.communicate(timeout=120)
        n_out, n_err = node.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    assert node.returncode == 0 and node_out.exists(), n_err
    sent = json.loads(node_out.read_text())["sent"]
    relay = json.loads((out / "reports" / "controller-2.json").read_text())
    bridge = json.loads((out / "reports" / "bridge.json").read_text())
    ticks = 5 * RATE
    assert relay["rejected_ros2"].get("layout", 0) == 0 and relay["rejected_ros2"].get("cdr", 0) == 0
    assert len(sent) >= relay["forwarded"]["cmd"]
    assert ros2.topic(info["run"], "cmd", 2) not in bridge["ros2"]["topics"]  # the ROS 2 node publishes it
    # the commands the plant applied for follower 2 are the node's, value for value
    recorded = [f["vr"] for key, kind, a, f in read_mcap(out / "recording.mcap") if kind == "cmd" and a == 2]
    sent_set = {tuple(v) for v in sent}
    assert all(tuple(v) in sent_set for v in recorded)
    summary = json.loads((out / "summary.json").read_text())
    fallback = summary["timing"]["fallback_ticks"][1]
    forwarded = relay["forwarded"]["cmd"]
    short = f"{forwarded} commands forwarded, {len(recorded)} recorded, {fallback} ticks on the safe command"
    if min(forwarded, len(recorded)) < 0.8 * ticks or fallback >= 0.2 * ticks:
        gauge.did_not_hold(f"{short} of {ticks} ticks")
    assert summary["stable"], summary
