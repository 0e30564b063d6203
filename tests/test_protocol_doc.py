"""Issue 13: docs/protocol.md against the code, so that the two cannot drift apart.

Every key of :mod:`transport.keys` and of the liveliness handshake, every envelope field the
codec writes, every kind with its arrays and scalars, the limits, the decode reasons, the
settings' defaults and the access-control vocabulary are in the document, each in its own
section, and the document names nothing the code does not have.  What the plant and a
controller actually publish (through :class:`transport.node.Node` on a recording fake zenoh
session) is checked against the document's key and kind tables, shapes included.  The worked
examples must be the codec's own bytes, and the document's stand-alone Python codec must speak
the protocol.  Each check returns its problems, so that :func:`test_the_checks_catch_a_drift`
can show that a mutilated document fails them.
"""

from __future__ import annotations

import ast
import json
import math
import pathlib
import re
import time
from collections import defaultdict
from types import SimpleNamespace

import msgpack
import numpy as np
import pytest
import zenoh

import transport.inbox
import transport.messages
import transport.node
from smdob.follower import Follower
from smdob.nodes.blocks import PackWire, PlantWire
from smdob.nodes.outside import join_info
from smdob.nodes.pack import Pack
from smdob.nodes.plan import plan
from smdob.nodes.plant import TELEMETRY, PlantProcess
from smdob.scenario import load
from smdob.scenario.parts import CONTROLLER_DEFAULTS, CommandGuard, StalePolicy
from smdob.wiring import block_layout, groups_of
from transport import keys
from transport.messages import BATCHED, BLOCKS, SCHEMAS, DecodeError, Message, decode, encode
from transport.node import Node
from transport.security import LIVELINESS, acl

ROOT = pathlib.Path(__file__).resolve().parent.parent
DOC = (ROOT / "docs" / "protocol.md").read_text(encoding="utf-8")
RUN = "doc-run"
RATE = 1000.0
PLANT_N, PLANT_M, PLANT_ROWS = 3, 2, 4  # distinct, so that a shape naming the wrong symbol fails


# --- reading the document -------------------------------------------------------------------


def _lines(doc: str):
    """``(line, in_code)`` for every line: headings and tables count only outside code fences."""
    fenced = False
    for line in doc.splitlines():
        if line.startswith("```"):
            fenced = not fenced
            yield line, True
        else:
            yield line, fenced


def section(doc: str, title: str) -> str:
    """The text under the heading ``title`` (its number aside), up to the next heading of its level or above."""
    body, level = None, 0
    for line, code in _lines(doc):
        heading = None if code else re.match(r"(#+) (?:\d+\. )?(.*)", line)
        if body is None:
            if heading and heading.group(2).strip() == title:
                body, level = [], len(heading.group(1))
        elif heading and len(heading.group(1)) <= level:
            break
        else:
            body.append(line)
    assert body is not None, f"docs/protocol.md has no heading with {title!r}"
    return "\n".join(body)


def table(text: str) -> dict[str, list[str]]:
    """Rows of the tables in ``text`` whose first cell is code: ``{name: [other cells]}``, backticks removed."""
    out = {}
    for line, code in _lines(text):
        if code or not line.startswith("| `"):
            continue
        cells = [c.strip().replace("`", "") for c in line.strip().strip("|").split("|")]
        out[cells[0]] = cells[1:]
    return out


def fences(text: str) -> list[tuple[str, str]]:
    """``(info string, body)`` of every fenced code block of ``text``."""
    out, info, body = [], None, []
    for line in text.splitlines():
        if line.startswith("```"):
            if info is None:
                info, body = line[3:].strip(), []
            else:
                out.append((info, "\n".join(body)))
                info = None
        elif info is not None:
            body.append(line)
    return out


def flat(text: str) -> str:
    """``text`` with every run of white space one space: phrases found across line breaks."""
    return " ".join(text.split())


def pattern(key: str) -> str:
    """A concrete key with the run, the follower and the liveliness name as the document's placeholders."""
    key = key.replace(f"smdob/{RUN}/", "smdob/<run>/")
    key = re.sub(r"/agent/\d+/", "/agent/<i>/", key)
    key = re.sub(r"/group/[^/]+/", "/group/<process>/", key)
    key = re.sub(r"/estimates/[^/]+$", "/estimates/<receiver>", key)
    return re.sub(r"/(alive|ready)/[^/*]+$", r"/\1/<name>", key)


def _shape(text: str, sizes: dict[str, int]) -> tuple | None:
    """``"(rows, n, m)"`` evaluated with ``sizes``; None for a shape the document leaves open."""
    names = [s.strip() for s in text.strip("()").split(",") if s.strip()]
    if "..." in names:
        return None
    return tuple(sizes[s] if s in sizes else int(s) for s in names)


# --- a zenoh session that records what a Node asks of it ------------------------------------


class _Handle:
    def undeclare(self):
        pass


class _Publisher(_Handle):
    def __init__(self, session, key):
        self.session, self.key = session, key

    def put(self, payload, timestamp_instrumentation=None):
        self.session.puts.append((self.key, payload, timestamp_instrumentation))


class _Liveliness:
    def __init__(self, session):
        self.session = session

    def declare_token(self, key):
        self.session.tokens.append(key)
        return _Handle()

    def declare_subscriber(self, key, handler, history=False):
        self.session.watched.append((key, history))
        return _Handle()


class FakeSession:
    """The calls :class:`transport.node.Node` and its inbox make on a zenoh session, recorded."""

    def __init__(self):
        self.puts, self.tokens, self.watched, self.subscribed = [], [], [], []
        self.congestion: dict[str, object] = {}

    def liveliness(self):
        return _Liveliness(self)

    def declare_publisher(self, key, congestion_control=None):
        self.congestion[key] = congestion_control
        return _Publisher(self, key)

    def declare_subscriber(self, key, handler=None):
        self.subscribed.append(key)
        return _Handle()

    def close(self):
        pass


class _FakePlant:
    tick = 0
    x, v = np.zeros((PLANT_N, PLANT_M)), np.ones((PLANT_N, PLANT_M))

    def leader_state(self):
        return np.full(PLANT_M, 0.5), np.full(PLANT_M, -0.5)

    def measured(self):  # ideal sensors: what the plant publishes is the state
        return self.x, self.v


def _plant_traffic() -> Node:
    """The plant's subscriptions, one tick's states and a batch of its telemetry, through a real Node."""
    node = Node("plant", RUN)
    n, m = PLANT_N, PLANT_M
    proc = SimpleNamespace(
        sc=SimpleNamespace(n=n, m=m, rate_hz=RATE, network=None),
        node=node,
        run=RUN,
        plant=_FakePlant(),
        cmd_keys=[keys.cmd(RUN, i + 1) for i in range(n)],
        wire=None,  # a key per follower (the block wire's traffic: _block_traffic)
        tel={name: [] for name in TELEMETRY},
        batch=PLANT_ROWS,
        missed=3,  # as in real time: the loop's deadline misses so far
    )
    PlantProcess.prepare(proc, lockstep=False)
    PlantProcess.publish_state(proc, 5)
    for row in range(PLANT_ROWS):
        proc.plant.tick = 5 + row
        PlantProcess.record(proc, np.array([True, False, False]), u=np.zeros((n, m)))
    PlantProcess.flush(proc, force=True)
    node.handshake([], timeout=0.0)
    return node


def _block_traffic(sc) -> list[tuple[str, Message]]:
    """One tick of the block wire through real Nodes on their own fake session: the plant's
    states blocks, and a batch's start estimates, estimates and commands (ten ring followers
    in processes of four)."""
    session = FakeSession()
    layout = block_layout(sc.graph, sc.estimated, groups_of(sc.n, 4))
    name = next(iter(layout))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(transport.node, "open_session", lambda *args: session)
        plant = Node("plant", RUN)
        wire = PlantWire(RUN, layout, sc.n, sc.m)
        wire.prepare(plant)
        x = np.arange(sc.n * sc.m, dtype=float).reshape(sc.n, sc.m)
        wire.publish_state(plant, 5, 5 / sc.rate_hz, x, -x, np.ones(sc.m), np.zeros(sc.m))
        b = layout[name]
        node = Node([f"controller-{a + 1}" for a in b.agents], RUN)
        pack = Pack(sc, [Follower(sc, RUN, i) for i in b.agents], wire=PackWire(RUN, b, layout, sc.m))
        pack.wire.subscribe(node.inbox)
        pack.wire.publishers(node)
        states = _fake_states(sc, b, plant, session)
        pack.start_block_estimates(node, states)
        pack.step(node, 5, [states], np.zeros(len(b.agents)))  # on the block wire: each row's oldest input
    return _sent(session)


def _fake_states(sc, b, plant, session) -> Message:
    """The states block the plant put for process ``b``, decoded."""
    key = keys.group_states(RUN, b.name)
    payload = next(p for k, p, _ in session.puts if k == key)
    return decode(payload, kind="states", agents=tuple(j + 1 for j in b.states))


def _controller_traffic(sc) -> tuple[Node, Follower]:
    """Follower 2's start estimate, estimate, two commands and their telemetry batch, through a real Node."""
    f = Follower(sc, RUN, 1, telemetry_every=2)
    f.loop = SimpleNamespace(missed=2)  # as in real time (a process that reads no loop ignores it)
    node = Node([f"controller-{f.i + 1}"], RUN)
    for key in (f.cmd_key, f.est_key, f.tel_key):
        node.publisher(key)
    m = sc.m
    own = Message("state", 2, 9, 9, 9 / RATE, time.time_ns(), {"x": np.zeros(m), "v": np.ones(m)}, {}, 9)
    leader = Message("leader", 0, 9, 9, 9 / RATE, time.time_ns(), {"x0": np.zeros(m), "v0": np.ones(m)}, {}, 9)
    f.start_estimate(node, own, leader)
    for k in (3, 4):
        f.publish_estimate(node, k, np.zeros(m))
        f.publish_command(node, k, own, np.ones(m), np.zeros(m), np.zeros(m), np.zeros(m), {f.own_key: 0.001}, 0)
    f.flush(node)
    node.handshake([], timeout=0.0)
    return node, f


@pytest.fixture(scope="module")
def scenario():
    return load(ROOT / "scenarios" / "paper.toml")


@pytest.fixture(scope="module")
def wire(scenario):
    """``(session, plant node, controller node, follower)``: everything both processes asked of zenoh."""
    session = FakeSession()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(transport.node, "open_session", lambda *args: session)
        plant = _plant_traffic()
        controller, follower = _controller_traffic(scenario)
    return session, plant, controller, follower


def _sent(session: FakeSession) -> list[tuple[str, Message]]:
    """Every put, decoded as a receiver on its key would."""
    out = []
    for key, payload, _ in session.puts:
        kind, agent = keys.parse(key)  # a block's sender is in the message, not the key
        out.append((key, decode(payload, kind=kind, agent=None if kind in BLOCKS else agent)))
    return out


# --- the checks: each returns what disagrees ------------------------------------------------

_TYPES = {int: "int", float: "float", str: "str", dict: "map"}


def envelope_problems(doc: str) -> list[str]:
    raw = msgpack.unpackb(encode(Message("state", 1, 0, 0, 0.0, 1, {"x": np.zeros(1), "v": np.zeros(1)})), raw=False)
    rows = table(section(doc, "The envelope"))
    problems = [f"envelope field {f} not in the document" for f in raw if f not in rows]
    problems += [f"envelope field {f} in the document, not written by encode" for f in rows if f not in raw]
    problems += [
        f"envelope field {f}: the document says {rows[f][0]!r}, encode writes {_TYPES[type(v)]}"
        for f, v in raw.items()
        if f in rows and rows[f][0] != _TYPES[type(v)]
    ]
    if not problems and list(rows) != list(raw):
        problems.append(f"the envelope table's order {list(rows)} is not encode's {list(raw)}")
    return problems


def kind_problems(doc: str) -> list[str]:
    documented = set(re.findall(r"^### Kind `(\w+)`", doc, flags=re.M))
    problems = [f"kind {k} has no section" for k in SCHEMAS if k not in documented]
    problems += [f"kind {k} documented, unknown to the codec" for k in documented - set(SCHEMAS)]
    for kind in sorted(set(SCHEMAS) & documented):
        required, optional, scalars = SCHEMAS[kind]
        rows = table(section(doc, f"Kind `{kind}`"))
        want = {
            ("array", "required"): set(required),
            ("array", "optional"): set(optional),
            ("scalar", "required"): set(scalars),
        }
        have = defaultdict(set)
        for name, cells in rows.items():
            have[(cells[0], cells[1].split()[0])].add(name)
        have.pop(("scalar", "extra"), None)  # the codec takes any scalar: the writers' test checks these
        for part in sorted(set(want) | set(have)):
            for name in sorted(want.get(part, set()) - have[part]):
                problems.append(f"{kind}: {part[1]} {part[0]} {name} not in its table")
            for name in sorted(have[part] - want.get(part, set())):
                problems.append(f"{kind}: {name} in its table as a {part[1]} {part[0]}, not so in the codec")
    return problems


def _code_keys() -> dict[str, str]:
    """Every key pattern of transport.keys and of the handshake, with its kind."""
    out = {}
    for make in (keys.state, keys.cmd, keys.leader_estimate, keys.telemetry):
        key = make(RUN, 3)
        out[pattern(key)] = keys.parse(key)[0]
    for key in (
        keys.leader(RUN), keys.plant_telemetry(RUN), keys.group_states(RUN, "controller-1-to-5"),
        keys.group_cmds(RUN, "controller-1-to-5"), keys.group_estimates(RUN, "controller-1-to-5", "controller-6"),
    ):  # fmt: skip
        out[pattern(key)] = keys.parse(key)[0]
    for phase in ("alive", "ready"):
        out[f"smdob/<run>/{phase}/<name>"] = "liveliness token"
    return out


def key_problems(doc: str, code_keys: dict[str, str] | None = None) -> list[str]:
    code_keys = _code_keys() if code_keys is None else code_keys
    text = section(doc, "Keys")
    rows = table(text)
    problems = [f"key {k} not in the key table" for k in code_keys if k not in rows]
    problems += [f"key {k} in the key table, not a key of the code" for k in rows if k not in code_keys]
    problems += [
        f"key {k}: kind {rows[k][0]!r} in the document, {kind!r} in the code"
        for k, kind in code_keys.items()
        if k in rows and rows[k][0] != kind
    ]
    problems += [
        f"recorder subscription {p} not in the keys section"
        for p in map(pattern, keys.all_telemetry(RUN))
        if f"`{p}`" not in text
    ]
    return problems


_LIMITS = ("SCHEMA_VERSION", "MAX_PAYLOAD", "MAX_ELEMENTS", "MAX_INT")


def limit_problems(doc: str) -> list[str]:
    rows = table(section(doc, "Limits"))
    problems = []
    for name in _LIMITS:
        value = getattr(transport.messages, name)
        if name not in rows:
            problems.append(f"limit {name} not in the limits table")
        elif int(rows[name][0].split()[0]) != value:
            problems.append(f"limit {name}: {rows[name][0]} in the document, {value} in the code")
    problems += [f"limit {name} in the table, not in the codec" for name in rows if name not in _LIMITS]
    return problems


def _code_reasons() -> set[str]:
    codec = pathlib.Path(transport.messages.__file__).read_text(encoding="utf-8")
    inbox = pathlib.Path(transport.inbox.__file__).read_text(encoding="utf-8")
    return set(re.findall(r'DecodeError\(\s*"(\w+)"', codec)) | set(re.findall(r'rejected\["(\w+)"\]', inbox))


def reason_problems(doc: str) -> list[str]:
    rows, code = table(section(doc, "Decode errors")), _code_reasons()
    return [f"reason {r} not in the decode errors table" for r in sorted(code - set(rows))] + [
        f"reason {r} in the document, counted nowhere in the code" for r in sorted(set(rows) - code)
    ]


def _defaults() -> dict[str, object]:
    guard, stale = CommandGuard(), StalePolicy()
    return {
        "controller.rate_hz": CONTROLLER_DEFAULTS["rate_hz"],
        "controller.leader_velocity": CONTROLLER_DEFAULTS["leader_velocity"],
        "plant.command_timeout_s": guard.command_timeout_s,
        "plant.safe_command": guard.safe_command,
        "plant.max_command": guard.max_command,
        "controller.stale_timeout_s": stale.timeout_s,
        "controller.stale_policy": stale.policy,
        "controller.clock": stale.clock,
        "controller.catch_up": stale.catch_up,
        "controller.bridge": stale.bridge,
    }


def setting_problems(doc: str) -> list[str]:
    rows, problems = table(section(doc, "Settings")), []
    for name, value in _defaults().items():
        if name not in rows:
            problems.append(f"setting {name} not in the settings table")
            continue
        text = rows[name][0]
        same = text == value if isinstance(value, str) else math.isclose(float(text), value)
        if not same:
            problems.append(f"setting {name}: default {text} in the document, {value!r} in the code")
    return problems + [f"setting {name} in the table, not checked here" for name in rows if name not in _defaults()]


def writer_problems(doc: str, sent: list[tuple[str, Message]], n: int, m: int) -> list[str]:
    """What was published against the key table and the kind tables, shapes and scalar types included."""
    key_rows, problems = table(section(doc, "Keys")), []
    for key, msg in sent:
        p = pattern(key)
        if p not in key_rows or key_rows[p][0] != msg.kind:
            problems.append(f"{key}: kind {msg.kind} is not the key table's")
            continue
        agent_cell = key_rows[p][1]
        first = re.search(r"/group/controller-(\d+)", key)  # a block's sender: its process's first follower
        if (
            str(msg.agent) != agent_cell
            and not (agent_cell == "i" and f"/agent/{msg.agent}/" in key)
            and not (agent_cell == "the process's first follower" and first and int(first[1]) == msg.agent)
        ):
            problems.append(f"{key}: agent {msg.agent}, the key table says {agent_cell}")
        rows = table(section(doc, f"Kind `{msg.kind}`"))
        sizes = {"m": m, "n": n, "rows": len(msg.arrays["ticks"]) if msg.kind in BATCHED else 0}
        if msg.kind in BLOCKS:  # S, K and E: the followers a block carries
            sizes.update(dict.fromkeys("SKE", len(msg.arrays["agents"])))
        for name, arr in msg.arrays.items():
            if name not in rows or rows[name][0] != "array":
                problems.append(f"{msg.kind}: writes array {name}, not in its table")
            elif (want := _shape(rows[name][2], sizes)) is not None and arr.shape != want:
                problems.append(f"{msg.kind}.{name}: shape {arr.shape} written, {rows[name][2]} documented")
        for name, value in msg.scalars.items():
            if name not in rows or rows[name][0] != "scalar":
                problems.append(f"{msg.kind}: writes scalar {name}, not in its table")
            elif rows[name][2] != _TYPES[type(value)]:
                problems.append(f"{msg.kind}.{name}: {type(value).__name__} written, {rows[name][2]} documented")
    return problems


# --- the tests --------------------------------------------------------------------------------


def external_problems(doc: str) -> list[str]:
    """The fields of ``run.json``'s ``external`` (and of its ``law``) against the document's
    two tables, both ways: an outside agent reads no field the document does not list."""
    text = section(doc, "Joining as an outside controller: `run.json` `external`")
    fields, _, law = text.partition("**The plant and `law`.**")
    sc = load(ROOT / "scenarios" / "paper.toml")
    got = join_info(sc, plan(sc, RUN, groups_of(sc.n, 1), lockstep=False), 2, None, "scenario.json")
    problems = []
    for where, documented, written in (("external", table(fields), got), ("law", table(law), got["law"])):
        problems += [f"{where}: {name} not in the document" for name in sorted(set(written) - set(documented))]
        problems += [f"{where}: {name} not in run.json" for name in sorted(set(documented) - set(written))]
    return problems


def test_the_envelope_table_is_what_encode_writes():
    assert envelope_problems(DOC) == []


def test_every_kind_has_its_table_with_the_codecs_names():
    assert kind_problems(DOC) == []


def test_the_key_table_is_every_key_of_the_code():
    assert key_problems(DOC) == []


def test_the_limits_and_the_schema_version_are_the_codecs():
    assert limit_problems(DOC) == []
    assert f"`version` is {transport.messages.SCHEMA_VERSION}" in section(DOC, "The schema version rule")


def test_the_decode_reasons_are_every_reason_the_code_counts():
    assert reason_problems(DOC) == []


def test_the_settings_defaults_are_the_scenarios():
    assert setting_problems(DOC) == []


def test_what_the_block_wire_publishes_is_in_the_document():
    sc = load(ROOT / "scenarios" / "ring1000.toml", ["graph.generate.agents=10"])
    sent = _block_traffic(sc)
    assert {msg.kind for _, msg in sent} == set(BLOCKS)
    assert writer_problems(DOC, sent, sc.n, sc.m) == []


def test_what_the_plant_and_a_controller_publish_is_in_the_document(wire, scenario):
    session, *_ = wire
    sent = _sent(session)
    kinds = {msg.kind for _, msg in sent}
    assert kinds == set(SCHEMAS) - BLOCKS, f"the fake traffic misses kinds {set(SCHEMAS) - BLOCKS - kinds}"
    plant = [(k, msg) for k, msg in sent if msg.agent == 0 or k.endswith("/state")]
    controller = [(k, msg) for k, msg in sent if (k, msg) not in plant]
    assert writer_problems(DOC, plant, PLANT_N, PLANT_M) == []
    assert writer_problems(DOC, controller, scenario.n, scenario.m) == []
    extras = {
        (kind, name)
        for kind in SCHEMAS
        for name, cells in table(section(DOC, f"Kind `{kind}`")).items()
        if cells[:2] == ["scalar", "extra"]
    }
    written = {(msg.kind, name) for _, msg in sent for name in msg.scalars}
    assert extras <= written, f"documented, written by nobody: {sorted(extras - written)}"
    assert {pattern(k) for k in session.subscribed} == {"smdob/<run>/agent/<i>/cmd"}  # the plant's
    assert "plant" in table(section(DOC, "Keys"))["smdob/<run>/agent/<i>/cmd"][3]


def test_sequence_numbers_lifetimes_stamps_and_times_are_as_documented(wire):
    session, plant, controller, follower = wire
    seqs, origins = defaultdict(list), defaultdict(set)
    now = time.time_ns()
    for key, msg in _sent(session):
        seqs[key].append(msg.seq)
        origins[plant.origin if msg.agent == 0 or key.endswith("/state") else controller.origin].add(msg.origin)
        assert abs(now - msg.stamp_ns) < 60e9, "stamp_ns: the wall clock at publish, ns since the epoch"
        if msg.kind == "leader_estimate" and msg.tick != 9:  # after a step: tick k + 1, t = k / rate
            assert msg.t == (msg.tick - 1) / RATE
        else:  # every other message, and the start estimate: t = tick / rate
            assert msg.t == msg.tick / RATE
    assert all(s == list(range(len(s))) for s in seqs.values()), "seq: 0, then +1 per message on a key"
    assert all(o == {k} for k, o in origins.items()), "origin: one per process, in all its messages"
    assert all(1 <= node.origin <= 2**31 for node in (plant, controller))
    estimates = [msg for key, msg in _sent(session) if msg.kind == "leader_estimate"]
    assert [m.tick for m in estimates] == [9, 4, 5]  # the start (own state's tick), then k + 1 for k = 3, 4
    commands = [msg for key, msg in _sent(session) if msg.kind == "cmd"]
    assert [(c.tick, c.scalars["state_tick"]) for c in commands] == [(3, 9), (4, 9)]  # own loop tick, state's tick
    doc = flat(section(DOC, "Sequence numbers and sender lifetimes"))
    assert "from 1 to 2^31" in doc and "0 for the process's first message" in doc


def test_publishers_block_and_ask_for_the_receive_stamp(wire):
    session, *_ = wire
    assert session.congestion and all(c == zenoh.CongestionControl.BLOCK for c in session.congestion.values())
    assert all(i.is_instrumented(zenoh.InterceptionPoint.RECEIVE) for _, _, i in session.puts)
    text = flat(section(DOC, "Sessions and publishers"))
    assert "congestion control **BLOCK**" in text and "RECEIVE" in text


def test_liveliness_tokens_and_their_watchers_are_as_documented(wire):
    session, *_ = wire
    tokens = [pattern(t) for t in session.tokens]
    assert tokens == ["smdob/<run>/alive/<name>", "smdob/<run>/ready/<name>"] * 2  # plant, then controller
    assert {(pattern(k), h) for k, h in session.watched} == {
        ("smdob/<run>/alive/*", True),
        ("smdob/<run>/ready/*", True),
    }
    assert key_problems(DOC, {**_code_keys(), **{t: "liveliness token" for t in tokens}}) == []
    steps = section(DOC, "Liveliness and the start handshake")
    assert "`smdob/<run>/alive/*`" in steps and "`smdob/<run>/ready/*`" in steps and "with history" in steps


def test_the_parsers_map_and_array_limits_are_the_documents():
    scalars = {"state_tick": 1, "state_stamp_ns": 1}
    base = Message("cmd", 1, 0, 0, 0.0, 1, {"vr": np.zeros(1)}, scalars)
    base.scalars.update({f"s{j}": 0 for j in range(64 - len(scalars))})
    decode(encode(base))  # 64 entries in a map: accepted
    base.scalars["one_more"] = 0
    with pytest.raises(DecodeError) as exc:
        decode(encode(base))
    assert exc.value.reason == "malformed"
    assert "any msgpack map of more than 64 entries" in flat(section(DOC, "Limits and validation"))


def test_what_run_json_tells_an_outside_agent_is_in_the_document():
    assert external_problems(DOC) == []


def test_the_access_control_vocabulary_is_the_generated_tables():
    peers = {"plant": {"out": {keys.cmd(RUN, 2)}, "in": {keys.state(RUN, 2)}}}
    table_ = acl(RUN, "controller-2", peers, {"plant": "1" + "0" * 31})
    text = section(DOC, "Access control")
    assert f'default_permission: "{table_["default_permission"]}"' in text
    ids = {rule["id"].replace("plant", "<peer>") for rule in table_["rules"]}
    messages = {msg for rule in table_["rules"] for msg in rule["messages"]}
    key_exprs = {
        pattern(k) for rule in table_["rules"] if rule["id"].startswith("handshake") for k in rule["key_exprs"]
    }
    missing = [w for w in sorted(ids | messages | set(LIVELINESS) | key_exprs) if f"`{w}`" not in text]
    assert not missing, f"not in the access-control section: {missing}"
    flows = {flow for rule in table_["rules"] for flow in rule["flows"]}
    assert all(flow in text for flow in flows)


def _examples() -> tuple[list[bytes], list[str], list[dict]]:
    """The worked examples' hex payloads, their byte-by-byte listing, and their decoded maps."""
    blocks = fences(section(DOC, "Worked examples"))
    payloads = [bytes.fromhex("".join(body.split())) for info, body in blocks if info == "hex"]
    listings = [body for info, body in blocks if info == "text"]
    decoded = []
    for info, body in blocks:
        if info == "":
            body = re.sub(r"<bin ([0-9a-f ]+)>", lambda mt: '"bin:' + mt.group(1).replace(" ", "") + '"', body)
            decoded.append(json.loads(body))
    return payloads, listings, decoded


def _bin_as_text(value):
    if isinstance(value, bytes):
        return "bin:" + value.hex()
    if isinstance(value, dict):
        return {k: _bin_as_text(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_bin_as_text(v) for v in value]
    return value


def test_the_worked_examples_are_the_codecs_own_bytes():
    payloads, listings, decoded = _examples()
    assert [len(p) > 0 for p in payloads] == [True, True] and len(decoded) == 2 and len(listings) == 1
    for payload, shown, kind in zip(payloads, decoded, ("state", "cmd")):
        msg = decode(payload, kind=kind, agent=2, shapes={"x": (1,), "v": (1,), "vr": (1,)})
        assert encode(msg) == payload, f"the {kind} example is not what encode writes for its fields"
        assert _bin_as_text(msgpack.unpackb(payload, raw=False)) == shown
    listed = "".join(line.split()[0] for line in listings[0].splitlines() if line.strip())
    assert bytes.fromhex(listed) == payloads[0], "the byte-by-byte listing is not the state example"


def _agent_blocks() -> list[str]:
    return [body for info, body in fences(section(DOC, "A minimal agent in Python")) if info == "python"]


def test_the_documents_python_codec_speaks_the_protocol(wire):
    codec = {}
    exec(compile(_agent_blocks()[0], "docs/protocol.md", "exec"), codec)  # the block imports msgpack and numpy only
    assert {k: tuple(map(set, v)) for k, v in codec["SCHEMAS"].items()} == {
        k: (set(a), set(b), set(c)) for k, (a, b, c) in SCHEMAS.items() if k not in BLOCKS
    }  # an outside agent speaks per follower: the block wire's kinds are not the minimal codec's
    assert set(codec["BATCHED"]) == BATCHED
    assert codec["TOP"] == tuple(msgpack.unpackb(_examples()[0][0], raw=False))
    assert [codec[name] for name in _LIMITS] == [getattr(transport.messages, name) for name in _LIMITS]
    for payload, kind in zip(_examples()[0], ("state", "cmd")):
        msg = decode(payload)
        mine = codec["pack"](
            msg.kind, msg.agent, msg.seq, msg.tick, msg.t, msg.arrays, msg.scalars, msg.stamp_ns, msg.origin
        )
        assert mine == payload, f"the document's pack does not write the {kind} example"
    session, *_ = wire
    for key, payload, _ in session.puts:  # what the project writes, the document's unpack reads
        kind, agent = keys.parse(key)
        got = codec["unpack"](payload, kind, agent, 1 if kind in ("cmd", "leader_estimate") else None)
        assert got is not None and got["seq"] == decode(payload).seq, key
    state = codec["pack"]("state", 2, 0, 0, 0.0, {"x": np.zeros(1), "v": np.zeros(1)})
    decode(state, kind="state", agent=2, shapes={"x": (1,), "v": (1,)})
    raw = msgpack.unpackb(state, raw=False)
    for bad in (
        {**raw, "version": 2},
        {**raw, "agent": 3},
        {**raw, "t": 0},
        {**raw, "arrays": {**raw["arrays"], "x": [[1], np.array([math.nan]).tobytes()]}},
        {**raw, "arrays": {"x": raw["arrays"]["x"]}},
    ):
        assert codec["unpack"](msgpack.packb(bad, use_bin_type=True), "state", 2, 1) is None
    assert codec["unpack"](b"\xc1", "state", 2, 1) is None


def test_the_documents_agent_loop_is_python():
    blocks = _agent_blocks()
    assert len(blocks) == 2
    tree = ast.parse(blocks[1])
    called = {n.func.attr for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)}
    assert {"declare_subscriber", "declare_publisher", "declare_token", "put", "try_recv"} <= called


def test_every_path_the_document_cites_exists():
    cited = set(re.findall(r"`((?:transport|smdob|controller|plant_sim|tests|docs|scenarios|examples)/[\w./-]+)`", DOC))
    assert cited, "the document cites no file"
    missing = sorted(p for p in cited if not (ROOT / p).exists())
    assert not missing, missing
    assert not re.search(r"(?<![\w<>.])/(?:work|root|home|tmp|usr)/", DOC), "an absolute path of a machine"


def _without(doc: str, line_start: str) -> str:
    lines = doc.splitlines()
    kept = [line for line in lines if not line.startswith(line_start)]
    assert len(kept) == len(lines) - 1, line_start
    return "\n".join(kept)


@pytest.mark.parametrize(
    "mutate, check, expect",
    [
        (
            lambda d: _without(d, "| `state_stamp_ns` | scalar | required | int | that `state`"),
            kind_problems,
            "cmd: required scalar state_stamp_ns",
        ),
        (lambda d: _without(d, "| `dh_hat` |"), kind_problems, "telemetry: optional array dh_hat"),
        (
            lambda d: d.replace(
                "| `v0` | array | required | (m,) |",
                "| `v0` | array | required | (m,) |\n| `a0` | array | required | (m,) |",
            ),
            kind_problems,
            "leader: a0 in its table",
        ),
        (lambda d: d.replace("### Kind `plant`", "### Kind `plants`"), kind_problems, "kind plant has no section"),
        (lambda d: _without(d, "| `smdob/<run>/agent/<i>/cmd` |"), key_problems, "smdob/<run>/agent/<i>/cmd not in"),
        (lambda d: _without(d, "| `smdob/<run>/ready/<name>` |"), key_problems, "ready/<name> not in"),
        (lambda d: d.replace("| `stamp_ns` | int |", "| `stamp_ns` | float |"), envelope_problems, "stamp_ns"),
        (lambda d: _without(d, "| `origin` |"), envelope_problems, "origin not in"),
        (lambda d: d.replace("| `MAX_ELEMENTS` | 65536 |", "| `MAX_ELEMENTS` | 65535 |"), limit_problems, "65535"),
        (lambda d: _without(d, "| `non_finite` |"), reason_problems, "non_finite"),
        (lambda d: _without(d, "| `end_tick` |"), external_problems, "external: end_tick not in the document"),
        (lambda d: _without(d, "| `beta` |"), external_problems, "law: beta not in the document"),
        (
            lambda d: d.replace("| `plant.command_timeout_s` | 0.05 |", "| `plant.command_timeout_s` | 0.5 |"),
            setting_problems,
            "0.5",
        ),
    ],
)
def test_the_checks_catch_a_drift(mutate, check, expect):
    problems = check(mutate(DOC))
    assert any(expect in p for p in problems), problems


def test_a_writer_check_catches_an_undocumented_array(wire):
    session, *_ = wire
    (key, msg), *_ = [(k, m) for k, m in _sent(session) if m.kind == "cmd"]
    msg.arrays["gain"] = np.zeros(1)
    assert writer_problems(DOC, [(key, msg)], 4, 1) == ["cmd: writes array gain, not in its table"]
