"""Issue 12: the block wire (:mod:`smdob.nodes.blocks`).  A process's blocks carry exactly
what its rows subscribe to; a batch fed by blocks computes, bit for bit, what it computes
fed by a key per follower; the plant takes each row of a commands block as it takes a
follower's command; a block laid out for another process is refused and counted.  No zenoh:
a fake bus keeps the newest payload per key, and each reader decodes it with its own
subscription (the decoder's full validation, layout included)."""

from __future__ import annotations

import pathlib
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import Graph
from smdob.follower import Follower
from smdob.nodes.blocks import PackWire, PlantWire
from smdob.nodes.controller import real_time_tick
from smdob.nodes.edges import EdgeTimes
from smdob.nodes.pack import Pack
from smdob.scenario import load
from smdob.wiring import block_layout, flows, group_name, groups_of, subscriptions
from transport import keys
from transport.messages import DecodeError, Message, decode, decode_full, encode
from transport.stats import Recent

ROOT = pathlib.Path(__file__).resolve().parent.parent
RING = "scenarios/ring1000.toml"
NOW = 10**18
RUN = "r"


class Bus:
    """The newest encoded payload per key, shared by every fake node."""

    def __init__(self):
        self.payloads: dict[str, tuple[bytes, int]] = {}
        self.seq = 0


class FakeNode:
    """A node on the bus: ``publish`` encodes; ``inbox.latest`` decodes with the subscription."""

    def __init__(self, bus: Bus):
        self.bus, self.specs, self.now, self.rejected = bus, {}, NOW, []
        self.inbox = self
        self.sent: list[tuple[str, Message]] = []

    def subscribe(self, key, kind, agent, shapes=None, agents=None, needs=()):
        self.specs[key] = (kind, agent, shapes, agents, needs)

    def publisher(self, key):
        pass

    def publish(self, key, kind, agent, tick, t, arrays, scalars=None):
        self.bus.seq += 1
        msg = Message(kind, agent, self.bus.seq, tick, t, self.now, arrays, scalars or {}, 1)
        self.bus.payloads[key] = (encode(msg), self.now)
        self.sent.append((key, msg))
        return self.now

    def latest(self, key):
        if key not in self.bus.payloads:
            return None
        payload, arrival = self.bus.payloads[key]
        kind, agent, shapes, agents, needs = self.specs.get(key, (None, None, None, None, ()))
        try:
            return decode(payload, kind=kind, agent=agent, shapes=shapes, agents=agents, needs=needs), arrival
        except DecodeError as exc:
            self.rejected.append(exc.reason)
            return None


def scenario(n: int, extra=()):
    return load(RING, [f"graph.generate.agents={n}", "controller.rate_hz=100", *extra])


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(2, 14),
    per=st.integers(1, 6),
    seed=st.integers(0, 2**31 - 1),
    estimated=st.booleans(),
)
def test_a_process_s_blocks_carry_exactly_what_its_rows_subscribe_to(n, per, seed, estimated):
    """Random digraphs and pinnings, any packing: the states block is the union of the rows'
    state subscriptions, the leader is in it when a row hears the leader, the estimates from
    each other process are the rows' estimate subscriptions on that process, and what a
    process sends another is what that one hears from it."""
    rng = np.random.default_rng(seed)
    adj = (rng.random((n, n)) < 0.3) * rng.uniform(0.1, 1.0, (n, n))
    np.fill_diagonal(adj, 0.0)
    adj[np.arange(1, n), np.arange(n - 1)] += 0.5  # a chain from the pinned follower 1: all reach the leader
    pin = (rng.random(n) < 0.4) * 0.5
    pin[0] = 0.5
    graph = Graph(adj, pin)
    groups = groups_of(n, per)
    layout = block_layout(graph, estimated, groups)
    host = {i: group_name([a + 1 for a in g]) for g in groups for i in g}
    assert list(layout) == [group_name([a + 1 for a in g]) for g in groups]
    for g in groups:
        b = layout[host[g[0]]]
        subs = [s for i in g for s in subscriptions(graph, estimated, RUN, i)]
        assert b.agents == tuple(g)
        assert set(b.states) == {agent - 1 for _, kind, agent in subs if kind == "state"}
        assert list(b.states) == sorted(b.states)
        assert b.leader == any(kind == "leader" for _, kind, _ in subs)
        heard = {agent - 1 for _, kind, agent in subs if kind == "leader_estimate" and host[agent - 1] != b.name}
        assert {j for js in b.est_in.values() for j in js} == heard
        for src, js in b.est_in.items():
            assert all(host[j] == src for j in js)
            assert layout[src].est_out[b.name] == js
    assert sum(len(b.est_out) for b in layout.values()) == sum(len(b.est_in) for b in layout.values())


def feed(bus_nodes, sc, rng, k, groups, hosted, now, est_stamp):
    """Tick k's random plant state (stamped ``now``) and the other processes' estimates
    (stamped ``est_stamp``), on both wires: per-follower keys to ``bus_nodes["agents"]``,
    blocks (the plant's own writer) to ``bus_nodes["blocks"]``."""
    n, m, t = sc.n, sc.m, k / sc.rate_hz
    x, v = rng.normal(size=(n, m)), rng.normal(size=(n, m))
    x0, v0 = rng.normal(size=m), rng.normal(size=m)
    w = rng.normal(size=(n, m))
    per_agent, blocks = bus_nodes["agents"], bus_nodes["blocks"]
    for node in bus_nodes.values():
        node.now = now
    per_agent.publish(keys.leader(RUN), "leader", 0, k, t, {"x0": x0, "v0": v0})
    for i in range(n):
        per_agent.publish(keys.state(RUN, i + 1), "state", i + 1, k, t, {"x": x[i], "v": v[i]})
    layout = block_layout(sc.graph, sc.estimated, groups)
    PlantWire(RUN, layout, n, m).publish_state(blocks, k, t, x, v, x0, v0)
    for node in bus_nodes.values():
        node.now = est_stamp
    for i in sorted(set(range(n)) - hosted):
        per_agent.publish(keys.leader_estimate(RUN, i + 1), "leader_estimate", i + 1, k, t, {"w": w[i]})
    for name, b in layout.items():
        if set(b.agents) & hosted:
            continue
        for dst, js in b.est_out.items():
            arrays = {"agents": np.array([j + 1 for j in js], dtype=float), "w": w[list(js)]}
            blocks.publish(keys.group_estimates(RUN, name, dst), "estimates", b.agents[0] + 1, k, t, arrays)
    for node in bus_nodes.values():
        node.now = now


def two_wires(sc):
    """Two processes of six followers each: the first one's ``(groups, hosted, nodes,
    wire)``, ``nodes`` the fake sessions of its two wires (``agents``, ``blocks``), ``wire``
    its block wire, subscribed."""
    groups = groups_of(sc.n, 6)
    layout = block_layout(sc.graph, sc.estimated, groups)
    bus = Bus()
    nodes = {"agents": FakeNode(bus), "blocks": FakeNode(bus)}
    wire = PackWire(RUN, layout[group_name([a + 1 for a in groups[0]])], layout, sc.m)
    wire.subscribe(nodes["blocks"])
    return groups, set(groups[0]), nodes, wire


def outputs(sent):
    """``({follower: command}, {follower: estimate sent out})`` of one tick's messages."""
    cmds, ests = {}, {}
    for _, msg in sent:
        if msg.kind == "cmd":
            cmds[msg.agent] = msg.arrays["vr"]
        elif msg.kind == "cmds":
            cmds.update((int(a), msg.arrays["vr"][r]) for r, a in enumerate(msg.arrays["agents"]))
        elif msg.kind == "leader_estimate":
            ests[msg.agent] = msg.arrays["w"]
        elif msg.kind == "estimates":
            ests.update((int(a), msg.arrays["w"][r]) for r, a in enumerate(msg.arrays["agents"]))
    return cmds, ests


@pytest.mark.parametrize(
    "extra",
    [(), ("controller.leader_velocity=broadcast",), ("controller.protocol=theorem7",), ("controller.scheme=euler",)],
)
def test_a_batch_fed_by_blocks_computes_what_it_computes_fed_by_a_key_per_follower(extra):
    """Twelve ring followers in two processes of six: the first process's batch on the block
    wire and on a key per follower, 25 ticks of the same random samples (the other process's
    estimates aged past the stale timeout on ticks 10-12): the same commands, estimates sent
    out and telemetry rows, bit for bit, and the same counters."""
    sc = scenario(12, extra)
    groups, hosted, nodes, wire = two_wires(sc)
    packs = {
        "agents": Pack(sc, [Follower(sc, RUN, i) for i in groups[0]], local=True),
        "blocks": Pack(sc, [Follower(sc, RUN, i) for i in groups[0]], wire=wire),
    }
    edges = {name: EdgeTimes(p.keys) for name, p in packs.items()}
    rng = np.random.default_rng(7)
    stale = NOW - int(2e9 * sc.stale.timeout_s)
    for k in range(25):
        now = NOW + k * 10_000_000
        idle = k in (18, 19)  # the states themselves stale: every row idles
        feed(nodes, sc, rng, k, groups, hosted, stale if idle else now, stale if 10 <= k <= 12 else now)
        for node in nodes.values():
            node.now = now
        got = {}
        for name, pack in packs.items():
            nodes[name].sent.clear()
            real_time_tick(nodes[name], pack, k, now, edges[name], 100, True)
            got[name] = outputs(nodes[name].sent)
        (cmd_a, est_a), (cmd_b, est_b) = got["agents"], got["blocks"]
        assert sorted(cmd_a) == sorted(cmd_b) == ([] if idle else [i + 1 for i in groups[0]]), k
        for a in cmd_a:
            np.testing.assert_array_equal(cmd_b[a], cmd_a[a], err_msg=f"tick {k}, follower {a}")
        outside = {j + 1 for js in wire.block.est_out.values() for j in js}
        assert set(est_b) == (outside if sc.estimated and not idle else set())
        for a in est_b:
            np.testing.assert_array_equal(est_b[a], est_a[a], err_msg=f"tick {k}, estimate of {a}")
        tel = {name: {m.agent: m.arrays for _, m in nodes[name].sent if m.kind == "telemetry"} for name in nodes}
        assert sorted(tel["blocks"]) == sorted(tel["agents"]) == ([] if idle else [i + 1 for i in groups[0]]), k
        for a, arrays in tel["agents"].items():  # the telemetry rows too, age and stale counts included
            assert sorted(tel["blocks"][a]) == sorted(arrays), (k, a)
            for name, want in arrays.items():
                np.testing.assert_array_equal(tel["blocks"][a][name], want, err_msg=f"tick {k}, {a} {name}")
    assert not nodes["blocks"].rejected
    packs["blocks"].rows.settle(packs["blocks"].followers)  # the block's counters, as each follower's
    for name in ("stepped", "idle", "reused", "caught_up", "lost"):
        assert [getattr(f, name) for f in packs["blocks"].followers] == [
            getattr(f, name) for f in packs["agents"].followers
        ], name
    assert packs["blocks"].followers[0].idle == 2
    if sc.estimated:  # the stale spell reached the stale policy on both wires alike
        assert [f.stale_inputs for f in packs["blocks"].followers] == [
            f.stale_inputs for f in packs["agents"].followers
        ]
        assert sum(f.stale_inputs for f in packs["blocks"].followers) > 0


def test_the_plant_takes_each_row_of_a_commands_block_as_a_follower_s_command():
    """Two processes of three: an inactive row keeps its last command until the watchdog's
    timeout; a command beyond ``plant.max_command`` falls back and is counted once however
    long it is held; a restarted sender (a new origin, its sequence from 0) is heard."""
    sc = scenario(6)
    layout = block_layout(sc.graph, sc.estimated, groups_of(6, 3))
    bus = Bus()
    plant_node, ctl = FakeNode(bus), FakeNode(bus)
    wire = PlantWire(RUN, layout, 6, sc.m)
    wire.prepare(SimpleNamespace(inbox=plant_node, publisher=lambda key: None))
    proc = SimpleNamespace(
        sc=sc, held=np.zeros((6, sc.m)), safe=np.full((6, sc.m), sc.guard.safe_command), refused=[0] * 6,
        latency=Recent(), cmd_net=Recent(),
    )  # fmt: skip
    timeout = int(sc.guard.command_timeout_s * 1e9)
    names = list(layout)

    def send(b, vr, active, origin=1):
        agents = np.array([a + 1 for a in layout[names[b]].agents], dtype=float)
        msg = Message("cmds", int(agents[0]), bus.seq + 1, 0, 0.0, ctl.now,
                      {"agents": agents, "vr": np.array(vr, dtype=float).reshape(3, sc.m),
                       "active": np.array(active, dtype=float)},
                      {"state_tick": 0, "state_stamp_ns": ctl.now}, origin)  # fmt: skip
        bus.seq += 1
        bus.payloads[keys.group_cmds(RUN, names[b])] = (encode(msg), ctl.now)

    big = 2 * sc.guard.max_command
    send(0, [1.0, 2.0, 3.0], [1, 1, 1])
    send(1, [4.0, big, 6.0], [1, 1, 1])
    fb = wire.take(plant_node, proc, NOW, timeout)
    np.testing.assert_array_equal(proc.held[:, 0], [1.0, 2.0, 3.0, 4.0, sc.guard.safe_command, 6.0])
    assert fb.tolist() == [False, False, False, False, True, False]
    ctl.now = NOW + timeout // 2
    send(0, [7.0, 8.0, 9.0], [1, 0, 1])  # row 2 idled: no new command for follower 2
    fb = wire.take(plant_node, proc, ctl.now, timeout)
    np.testing.assert_array_equal(proc.held[:3, 0], [7.0, 2.0, 9.0])
    assert proc.refused == [0, 0, 0, 0, 1, 0]  # once, though held over two ticks
    fb = wire.take(plant_node, proc, NOW + timeout + 1, timeout)  # past follower 2's timeout only
    assert fb.tolist() == [False, True, False, True, True, True]
    bus.seq = -1  # a restarted sender: a new origin, its sequence from 0
    ctl.now = NOW + 2 * timeout
    send(1, [1.5, 1.5, 1.5], [1, 1, 1], origin=2)
    fb = wire.take(plant_node, proc, ctl.now, timeout)
    np.testing.assert_array_equal(proc.held[3:, 0], [1.5, 1.5, 1.5])
    assert fb[3:].tolist() == [False, False, False]


def block(kind="states", agents=(2, 3, 5), rows=None, m=1, **extra):
    rows = len(agents) if rows is None else rows
    arrays = {"agents": np.array(agents, dtype=float), "x": np.ones((rows, m)), "v": np.ones((rows, m)), **extra}
    return encode(Message(kind, 0, 1, 1, 0.0, NOW, arrays, {}, 1))


def test_a_block_for_another_process_or_with_rows_that_do_not_fit_is_refused_with_its_reason():
    want = (2, 3, 5)
    good = decode(block(), kind="states", agents=want)
    assert good.arrays["x"].shape == (3, 1)
    cases = {
        "layout": block(agents=(2, 3, 6)),
        "shape": block(rows=2),
        "range": block(agents=(3, 2, 5)),
    }
    for reason, payload in cases.items():
        with pytest.raises(DecodeError) as exc:
            decode(payload, kind="states", agents=want)
        assert exc.value.reason == reason, (reason, exc.value)
    with pytest.raises(DecodeError) as exc:  # no layout asked: the rows are still checked
        decode(block(agents=(2.5, 3, 5)))
    assert exc.value.reason == "range"
    with pytest.raises(DecodeError) as exc:  # half the leader's state
        decode(block(x0=np.zeros(1)))
    assert exc.value.reason == "field"
    with pytest.raises(DecodeError) as exc:  # a process whose rows hear the leader needs it
        decode(block(), kind="states", agents=want, needs=("x0", "v0"))
    assert exc.value.reason == "field"
    assert decode(block(x0=np.zeros(1), v0=np.ones(1)), agents=want, needs=("x0", "v0")).arrays["v0"][0] == 1.0
    cmds = {"agents": np.array([1.0, 2.0]), "vr": np.zeros((2, 1)), "active": np.array([1.0, 0.5])}
    with pytest.raises(DecodeError) as exc:
        decode(encode(Message("cmds", 1, 1, 1, 0.0, NOW, cmds, {"state_tick": 1, "state_stamp_ns": NOW}, 1)))
    assert exc.value.reason == "range"
    flat = encode(
        Message("states", 0, 1, 1, 0.0, NOW, {"agents": np.array([1.0]), "x": np.ones(1), "v": np.ones(1)}, {}, 1)
    )
    assert decode(flat).arrays["x"].shape == (1,)  # one follower, m = 1: a flat row is a row each
    assert decode(flat).arrays.keys() == decode_full(flat).arrays.keys()


def test_the_access_control_flows_of_the_block_wire_are_its_blocks_only():
    """Each controller process may receive its states block and the estimates blocks meant
    for it, and send its commands block, its estimates blocks and its followers' telemetry;
    no per-follower state, command or estimate key is in any flow."""
    sc = scenario(12)
    layout = block_layout(sc.graph, sc.estimated, groups_of(12, 4))
    procs = {"plant": {}, "recorder": {}, **{name: {"agents": [a + 1 for a in b.agents]} for name, b in layout.items()}}
    fl = flows(sc.graph, sc.estimated, RUN, procs, layout)
    for name, b in layout.items():
        heard = set().union(*(fl[name][peer]["in"] for peer in fl[name]))
        sent = set().union(*(fl[name][peer]["out"] for peer in fl[name]))
        assert heard == {keys.group_states(RUN, name), *(keys.group_estimates(RUN, s, name) for s in b.est_in)}
        assert sent == {
            keys.group_cmds(RUN, name),
            *(keys.group_estimates(RUN, name, d) for d in b.est_out),
            *(keys.telemetry(RUN, a + 1) for a in b.agents),
        }
    everything = {k for p in fl.values() for q in p.values() for k in q["in"] | q["out"]}
    assert not {k for k in everything if k.endswith(("/state", "/cmd", "/leader_estimate"))}


@pytest.mark.parametrize(
    "argv, says",
    [
        (
            ["run", "scenarios/paper.toml", "--lockstep", "--wire", "blocks"],
            "--wire blocks: the block wire is for real time",
        ),
        (
            ["run", "scenarios/paper.toml", "--set", "network.seed=3", "--wire", "blocks"],
            "--wire blocks: a [network] table needs a key per link",
        ),
        (
            ["controller", "scenarios/paper.toml", "--agent", "2,3", "--blocks", "2"],
            "--blocks 2: followers 2,3 are not",
        ),
        (["plant", "scenarios/paper.toml", "--blocks", "0"], "--blocks 0: expected a number"),
        (
            ["controller", "scenarios/paper.toml", "--agent", "2,1", "--blocks", "2"],
            "--blocks 2: followers 2,1 are not",
        ),
        (["plant", "scenarios/paper.toml", "--set", "network.seed=3", "--blocks", "2"], "--blocks: a [network] table"),
    ],
)
def test_a_block_wire_that_cannot_be_is_one_line_and_status_2(argv, says, tmp_path):
    """Refused before any process or session starts."""
    r = subprocess.run(
        [sys.executable, "-m", "smdob.cli", *argv, *(["--out", str(tmp_path)] if argv[0] == "run" else [])],
        capture_output=True, text=True, cwd=ROOT, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    assert says in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_a_batch_on_the_block_wire_resumed_from_its_snapshot_crosses_its_gap_as_on_a_key_per_follower():
    """Issue 14 on the block wire: the two batches of the test above stepped 10 ticks, each
    resumed from its own snapshot by a new batch (``controller.bridge = "catch_up"``), whose
    first samples are tick 20's: both cross the 10 periods on samples interpolated between
    their snapshot's and tick 20's, and command the same, bit for bit."""
    sc = scenario(12, ())
    groups, hosted, nodes, wire = two_wires(sc)

    def batch(name):
        followers = [Follower(sc, RUN, i) for i in groups[0]]
        return Pack(sc, followers, local=True) if name == "agents" else Pack(sc, followers, wire=wire)

    packs = {name: batch(name) for name in nodes}
    edges = {name: EdgeTimes(p.keys) for name, p in packs.items()}
    rng = np.random.default_rng(8)
    states: dict = {}  # each process's snapshot of tick 9
    for k in [*range(10), 20]:
        now = NOW + k * 10_000_000
        feed(nodes, sc, rng, k, groups, hosted, now, now)
        for node in nodes.values():
            node.now = now
        if k == 20:  # the processes restarted: new batches from the snapshots of tick 9
            packs = {name: batch(name) for name in nodes}
            for name, pack in packs.items():
                pack.resume(states[name], catch_up=True)
        got = {}
        for name, pack in packs.items():
            nodes[name].sent.clear()
            real_time_tick(nodes[name], pack, k, now, edges[name], 100, True)
            got[name] = outputs(nodes[name].sent)[0]
        if k == 9:  # after its step
            states = {name: pack.state() for name, pack in packs.items()}
    assert [p.bridged for p in packs.values()] == [("catch_up", 11)] * 2
    assert sorted(got["agents"]) == sorted(got["blocks"]) == [i + 1 for i in groups[0]]
    for a in got["agents"]:
        np.testing.assert_array_equal(got["blocks"][a], got["agents"][a], err_msg=f"follower {a}")
