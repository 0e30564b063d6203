"""Issue 12: a real-time controller process steps its hosted followers as one batch
(:mod:`smdob.nodes.pack`).  The batch must compute, bit for bit, what each follower's own
objects compute from the same messages (the path lockstep runs), pass hosted neighbours'
estimates in process with the values the network would have carried, and leave an idle
row exactly as it was.  No zenoh here: a fake node holds the newest message per key and
records what is published; time is the messages' stamps."""

from __future__ import annotations

import numpy as np
import pytest

from controller import StateError, crossing
from smdob.follower import Follower
from smdob.nodes.controller import clock_key, held_spell, measured_tick, real_time_tick
from smdob.nodes.edges import EdgeTimes
from smdob.nodes.pack import Pack, in_process
from smdob.nodes.snapshots import controller_snapshot, load_controller_snapshot
from smdob.scenario import BRIDGE_STEPS, load
from transport import keys
from transport.messages import Message

RING = "scenarios/ring1000.toml"
NOW = 10**18  # wall-clock ns of every tick: samples are stamped with it (fresh)


class FakeNode:
    """The newest item per key, as ``Inbox.latest`` gives it, and the published messages."""

    def __init__(self):
        self.items: dict[str, tuple] = {}
        self.sent: list[Message] = []

    class _Inbox:
        def __init__(self, node):
            self.node = node

        def latest(self, key):
            return self.node.items.get(key)

    @property
    def inbox(self):
        return FakeNode._Inbox(self)

    def publish(self, key, kind, agent, tick, t, arrays, scalars=None):
        self.sent.append((key, Message(kind, agent, 0, tick, t, NOW, {k: np.array(v) for k, v in arrays.items()})))
        return NOW


def scenario(n: int, extra=()):
    return load(RING, [f"graph.generate.agents={n}", "controller.rate_hz=100", *extra])


def put_states(node, run, n, m, rng, k, stamp=NOW):
    for i in range(n):
        arrays = {"x": rng.normal(size=m), "v": rng.normal(size=m)}
        node.items[keys.state(run, i + 1)] = (Message("state", 0, k, k, 0.0, stamp, arrays), stamp)
    lead = {"x0": rng.normal(size=m), "v0": rng.normal(size=m)}
    node.items[keys.leader(run)] = (Message("leader", 0, k, k, 0.0, NOW, lead), NOW)


def stepped_batch(n: int, seed: int, ticks: int, run: str = "r"):
    """A batch of n followers of the ring (all hosted, estimates in process) stepped ``ticks``
    ticks on random fresh states; returns ``(sc, node, pack, edges, rng)``."""
    rng = np.random.default_rng(seed)
    sc = scenario(n)
    node = FakeNode()
    pack = Pack(sc, [Follower(sc, run, i) for i in range(n)], local=True)
    edges = EdgeTimes(pack.keys)
    for k in range(ticks):
        put_states(node, run, n, sc.m, rng, k)
        real_time_tick(node, pack, k, NOW, edges, 100, True)
    return sc, node, pack, edges, rng


def make_stale(node, sc, run: str, agent: int, k: int) -> None:
    """Follower ``agent``'s (from 1) state of tick k, aged past the stale timeout."""
    old = NOW - int(2e9 * sc.stale.timeout_s) - 1
    msg = node.items[keys.state(run, agent)][0]
    node.items[keys.state(run, agent)] = (Message("state", 0, k, k, 0.0, old, msg.arrays), old)


def commands(sent) -> dict[int, np.ndarray]:
    return {msg.agent: msg.arrays["vr"] for key, msg in sent if msg.kind == "cmd"}


def estimates(sent) -> dict[str, Message]:
    return {key: msg for key, msg in sent if msg.kind == "leader_estimate"}


@pytest.mark.parametrize(
    "extra",
    [
        (),
        ("controller.leader_velocity=broadcast",),
        ("controller.protocol=theorem7",),
        ("controller.scheme=euler",),
        ("controller.precision=float",),
    ],
)
@pytest.mark.parametrize("local", [True, False])
def test_the_batch_computes_what_each_follower_computes_bit_for_bit(extra, local):
    """Ten followers on a ring, all hosted by one batch, 30 ticks of random samples: every
    command equals the one the follower's own objects compute from the same messages, with
    the neighbours' estimates passed in process (``local``) or read from the messages the
    followers published a tick before."""
    n, run, rng = 10, "r", np.random.default_rng(3)
    sc = scenario(n, extra)
    ref_node, node = FakeNode(), FakeNode()
    singles = [Follower(sc, run, i) for i in range(n)]
    pack = Pack(sc, [Follower(sc, run, i) for i in range(n)], local=local)
    hosted = in_process(sc, run, list(range(n)))  # every neighbour is hosted: all estimates
    assert len(hosted) == (n if sc.estimated else 0)
    assert (hosted & set(pack.keys)) == (set() if local else hosted)  # in process, or over the network
    edges = EdgeTimes(pack.keys)
    sent_before: dict = {}  # the estimates the followers published a tick before
    for k in range(30):
        put_states(ref_node, run, n, sc.m, rng, k)
        ref_node.sent.clear()
        for f in singles:  # the reference: each follower alone, on the messages of tick k
            own, lead = ref_node.items[f.own_key][0], ref_node.items[keys.leader(run)][0]
            f.start_estimate(ref_node, own, lead if f.needs_leader else None)
        sent_before.update(estimates(ref_node.sent))  # tick 0: the first estimates
        ref_node.items.update((key, (msg, NOW)) for key, msg in sent_before.items())
        ref_node.sent.clear()
        for f in singles:
            f.step(ref_node, k, *f.messages(ref_node.items.__getitem__), ages={})
        want = commands(ref_node.sent)
        node.items = {key: item for key, item in ref_node.items.items() if key in pack.keys}
        node.sent.clear()
        real_time_tick(node, pack, k, NOW, edges, 100, True)
        got = commands(node.sent)
        assert sorted(got) == list(range(1, n + 1)), k
        for a in got:
            np.testing.assert_array_equal(got[a], want[a], err_msg=f"tick {k}, follower {a}")
        if sc.estimated and not local:  # and it published the same estimates
            for key, msg in estimates(ref_node.sent).items():
                np.testing.assert_array_equal(estimates(node.sent)[key].arrays["w"], msg.arrays["w"])
        sent_before = estimates(ref_node.sent)


def test_an_idle_row_neither_steps_nor_publishes_and_keeps_its_state():
    """Follower 3's own measurement goes stale for a tick: the batch steps the others, and
    row 3's observers, integrals and estimate are exactly what they were."""
    n, run = 6, "r"
    sc, node, pack, edges, rng = stepped_batch(n, 5, 5, run)
    before = pack.proto.snapshot(), pack.lve.snapshot()
    put_states(node, run, n, sc.m, rng, 5)
    make_stale(node, sc, run, 3, 5)
    node.sent.clear()
    real_time_tick(node, pack, 5, NOW, edges, 100, True)
    assert sorted(commands(node.sent)) == [1, 2, 4, 5, 6]
    assert pack.followers[2].idle == 1 and pack.followers[2].stepped == 5
    after = pack.proto.snapshot(), pack.lve.snapshot()
    for b, a in zip(before, after):
        _same_row(b, a, 2, True)
        _same_row(b, a, 0, False)  # and a stepping row did move


def _same_row(before: dict, after: dict, r: int, equal: bool) -> None:
    rows = []
    for name, value in before.items():
        if isinstance(value, dict):
            _same_row(value, after[name], r, equal) if equal else None
            continue
        if isinstance(value, np.ndarray):
            rows.append(np.array_equal(value[r], after[name][r]))
    if equal:
        assert all(rows)
    elif rows:
        assert not all(rows)


def test_edge_times_count_keys_once_leave_unused_out_and_keep_the_maximum_of_overwritten_rows():
    class M:
        def __init__(self, stamp):
            self.stamp_ns = stamp

    e = EdgeTimes(["a", "b"], size=4)
    for t in range(10):  # b is unused every third tick; the ring wraps twice
        used = None if t % 3 else np.array([True, False])
        e.note([(M(1000 * t), 1000 * t + 10 + t), (M(1000 * t - 5), 1000 * t + 3)], 1000 * t + 50, used)
    r = e.report()
    assert r["a"]["network_s"]["n"] == 10 and r["b"]["network_s"]["n"] == 6
    assert r["a"]["waiting_s"]["max"] == pytest.approx(40e-9)  # tick 0's, long overwritten
    assert r["a"]["network_s"]["p50"] == pytest.approx(17.5e-9)  # over the kept ticks 6-9
    assert r["b"]["age_s"]["max"] == pytest.approx(55e-9)


@pytest.mark.parametrize("catch_up", [False, True])
def test_a_resumed_batch_waits_for_every_row_and_then_bridges_each(catch_up):
    """Resumed from a snapshot, the batch's first step re-anchors every row at once: while
    one row's own measurement is stale it does not step at all (stepping the others would
    leave that row's auxiliary states un-anchored for good), and when all are fresh each
    row's ``sx = zx - x`` is the one the snapshot held, not the jump of its measurement.
    A batch resumed to catch up anchors too once the wait has broken its periods' count."""
    n, run = 4, "r"
    sc, node, pack, edges, rng = stepped_batch(n, 8, 20, run)
    state = pack.state()
    held_sx = state["proto"]["zx"] - state["x"]
    again = Pack(sc, [Follower(sc, run, i) for i in range(n)], local=True)
    again.resume(state, catch_up)
    put_states(node, run, n, sc.m, rng, 40)  # 20 ticks later, the measurements jumped
    make_stale(node, sc, run, 2, 40)
    node.sent.clear()
    real_time_tick(node, again, 40, NOW, edges, 100, True)
    assert again.tick == -1 and again.bridging and commands(node.sent) == {}
    put_states(node, run, n, sc.m, rng, 41)
    real_time_tick(node, again, 41, NOW, edges, 100, True)
    assert sorted(commands(node.sent)) == [1, 2, 3, 4] and not again.bridging
    sx_before_the_step = again.proto.zx - again.x - sc.protocol.h * (again.v + again.proto.dh_hat)
    np.testing.assert_allclose(sx_before_the_step, held_sx, rtol=0, atol=1e-12)
    assert again.bridged == ("anchor", 1)


def test_a_resumed_batch_catches_up_the_periods_since_its_snapshot_on_the_samples_between(tmp_path):
    """``controller.bridge = "catch_up"``: resumed from the snapshot of tick 19, the batch's
    first sample is tick 25's; it steps ticks 20-24 on the samples linearly between the
    snapshot's and tick 25's, then 25, exactly as the batch the snapshot was taken of does
    when it is given those samples (bit for bit), through the snapshot's bytes."""
    n, run = 4, "r"
    sc, node, pack, edges, rng = stepped_batch(n, 9, 20, run)
    state = pack.state()
    assert state["k"] == 19
    path = tmp_path / "snap.bin"
    path.write_bytes(controller_snapshot(run, [1, 2, 3, 4], "d", 19, state))
    packed = load_controller_snapshot(path, run, [1, 2, 3, 4], "d")
    again = Pack(sc, [Follower(sc, run, i) for i in range(n)], local=True)
    again.resume(packed["state"], catch_up=True)
    last = _samples(node)
    put_states(node, run, n, sc.m, rng, 25)
    newest = _samples(node)
    for k in range(20, 25):
        f = (k - 19) / 6
        between = _between(last, newest, f)
        _put(node, between, k)
        real_time_tick(node, pack, k, NOW, edges, 100, True)
    _put(node, newest, 25)
    want, got = _tick_commands(node, pack, 25, edges), _tick_commands(node, again, 25, edges)
    assert again.bridged == ("catch_up", 6) and sorted(got) == [1, 2, 3, 4]
    for agent in got:
        np.testing.assert_array_equal(got[agent], want[agent])
    np.testing.assert_array_equal(again.proto.zx, pack.proto.zx)
    np.testing.assert_array_equal(again.lve.w, pack.lve.w)


def test_a_long_resumed_gap_is_crossed_in_strides_of_several_periods():
    """80 periods from the snapshot (tick 19) to the first sample (99): 79 to cross before
    it, in ``BRIDGE_STEPS`` (50) steps: 29 of two periods (ticks 21, 23, ..., 77), then 21
    of one (78-98), each on the samples at its end's place between the snapshot's and the
    newest; the same as the batch stepped so, one call a place, bit for bit."""
    n, run = 4, "r"
    sc, node, pack, edges, rng = stepped_batch(n, 12, 20, run)
    state = pack.state()
    again = Pack(sc, [Follower(sc, run, i) for i in range(n)], local=True)
    again.resume(state, catch_up=True)
    last = _samples(node)
    put_states(node, run, n, sc.m, rng, 99)
    newest = _samples(node)
    assert crossing(79, BRIDGE_STEPS) == ((2, 29), (1, 21))
    for k, stride in [*((k, 2) for k in range(21, 78, 2)), *((k, 1) for k in range(78, 99))]:
        _put(node, _between(last, newest, (k - 19) / 80), k)
        pack.last_k = k - 1  # one step for the place
        with pack.proto.stride(stride), pack.lve.stride(stride):
            real_time_tick(node, pack, k, NOW, edges, 100, True)
    _put(node, newest, 99)
    pack.last_k = 98
    want, got = _tick_commands(node, pack, 99, edges), _tick_commands(node, again, 99, edges)
    assert again.bridged == ("catch_up", 80) and again.followers[0].stepped == 80
    for agent in got:
        np.testing.assert_array_equal(got[agent], want[agent])
    np.testing.assert_array_equal(again.proto.zx, pack.proto.zx)


@pytest.mark.parametrize("catch_up", ["interpolate", "newest"])
def test_a_resumed_batch_crosses_on_the_samples_between_whatever_its_stall_catch_up(catch_up):
    """The snapshot's samples are known: the crossing interpolates under ``controller.
    catch_up = "newest"`` too (on the newest alone, its first step would see the whole jump
    of the measurement across the gap as one period's)."""
    n, run = 4, "r"
    sc, node, pack, edges, rng = stepped_batch(n, 13, 20, run)
    state = pack.state()
    resumed = []
    for mode in ("interpolate", catch_up):
        sc_mode = scenario(n, (f'controller.catch_up="{mode}"',))
        again = Pack(sc_mode, [Follower(sc_mode, run, i) for i in range(n)], local=True)
        again.resume(state, catch_up=True)
        resumed.append(again)
    put_states(node, run, n, sc.m, rng, 30)
    first, second = (_tick_commands(node, p, 30, edges) for p in resumed)
    assert sorted(first) == [1, 2, 3, 4]
    for agent in first:
        np.testing.assert_array_equal(first[agent], second[agent])


def test_a_snapshot_whose_samples_do_not_fit_the_batch_is_refused_and_changes_nothing():
    sc, node, pack, edges, rng = stepped_batch(4, 14, 5)
    state = pack.state()
    state["samples"] = [a[:1] for a in state["samples"]]
    again = Pack(sc, [Follower(sc, "r", i) for i in range(4)], local=True)
    before = again.state()
    with pytest.raises(StateError, match="snapshot samples: shapes"):
        again.resume(state, catch_up=True)
    after = again.state()
    np.testing.assert_array_equal(after["proto"]["zx"], before["proto"]["zx"])
    assert not again.has_stepped and again.bridged is None


def test_a_resumed_gap_longer_than_the_catch_up_cap_is_anchored():
    """Past the cap (100 periods here) the periods since the snapshot are not stepped: the
    batch re-anchors on the new measurement, as ``bridge = "anchor"`` does, and steps one."""
    n, run = 4, "r"
    sc, node, pack, edges, rng = stepped_batch(n, 10, 20, run)
    state = pack.state()
    held_sx = state["proto"]["zx"] - state["x"]
    again = Pack(sc, [Follower(sc, run, i) for i in range(n)], local=True)
    again.resume(state, catch_up=True)
    put_states(node, run, n, sc.m, rng, 19 + 101)
    real_time_tick(node, again, 19 + 101, NOW, edges, 100, True)
    assert again.bridged == ("anchor", 1) and again.followers[0].stepped == 1
    sx_before_the_step = again.proto.zx - again.x - sc.protocol.h * (again.v + again.proto.dh_hat)
    np.testing.assert_allclose(sx_before_the_step, held_sx, rtol=0, atol=1e-12)


def test_the_clock_key_is_the_state_a_batch_needs_that_the_plant_publishes_last():
    """``controller.clock = "measurement"`` wakes on one key: the plant puts ``leader`` and
    then ``agent/1`` ... ``agent/n`` each tick, so the last of those a batch reads means the
    tick's other states have come too."""
    sc, run = scenario(12), "r"
    order = [keys.leader(run)] + [keys.state(run, i + 1) for i in range(sc.n)]
    for hosted in ([0], [5], [11], [3, 4], [0, 11]):
        fs = [Follower(sc, run, i) for i in hosted]
        needed = {key for f in fs for key in (f.own_key, *f.nbr_keys.values())}
        assert clock_key(Pack(sc, fs, local=True)) == max(needed, key=order.index)


def test_a_measured_tick_steps_the_plant_periods_since_the_last_step_and_none_on_the_same():
    """The steps follow the plant's ticks: a measurement already stepped on is no step, two
    ticks on are two steps, and a plant that went back (resumed from its snapshot) is one,
    as is a plant of a new lifetime at the very tick last stepped on."""
    n, run = 4, "r"
    rng = np.random.default_rng(3)
    sc = scenario(n)
    node = FakeNode()
    pack = Pack(sc, [Follower(sc, run, i) for i in range(n)], local=True)
    edges, key = EdgeTimes(pack.keys), clock_key(pack)
    assert measured_tick(node.inbox.latest(key), pack) is None  # nothing heard
    stepped, seen = [], None
    for k, origin in ((7, 1), (7, 1), (9, 1), (12, 1), (5, 1), (5, 2)):
        put_states(node, run, n, sc.m, rng, k)
        msg = node.items[key][0]
        node.items[key] = (Message("state", 0, msg.seq, k, 0.0, NOW, msg.arrays, {}, origin), NOW)
        tick = measured_tick(node.inbox.latest(key), pack, seen)
        seen = (0.0, origin, msg.seq)
        if tick is not None:
            real_time_tick(node, pack, tick, NOW, edges, 100, True)
        stepped.append(pack.followers[0].stepped)
    assert stepped == [1, 1, 3, 6, 7, 8]
    assert pack.tick == 5 and pack.last_k == 5


def _clock_msg(seq: int, origin: int = 1) -> Message:
    return Message("state", 0, seq, seq, 0.0, NOW, {"x": np.zeros(1), "v": np.zeros(1)}, {}, origin)


def test_a_plant_silent_past_the_stale_timeout_is_an_idle_spell_and_then_one_step():
    """The next sample the plant sent (seq + 1) after a silence past ``stale_timeout_s``: the
    spell's periods count as idle and the batch steps one period.  A gap as long that is the
    controller's own (the plant's seq went on by hundreds) is caught up; so is a short one."""
    n, run = 4, "r"
    sc, node, pack, edges, rng = stepped_batch(n, 5, 10, run)
    before = [f.idle for f in pack.followers]
    t = sc.stale.timeout_s
    seen = held_spell(pack, 1.0, None, _clock_msg(100), sc)
    seen = held_spell(pack, 1.0 + 0.5 * t, seen, _clock_msg(101), sc)  # short: nothing
    seen = held_spell(pack, 1.0 + 3.5 * t, seen, _clock_msg(400), sc)  # ours: seq went on
    assert pack.last_k == 9 and [f.idle for f in pack.followers] == before
    assert seen == (1.0 + 3.5 * t, 1, 400)
    spell = 0.5  # seconds without a sample (the plant gone)
    held_spell(pack, seen[0] + spell, seen, _clock_msg(401), sc)
    assert pack.last_k is None
    assert [f.idle - b for f, b in zip(pack.followers, before)] == [round(spell * sc.rate_hz) - 1] * n
    put_states(node, run, n, sc.m, rng, 200)
    stepped = pack.followers[0].stepped
    real_time_tick(node, pack, measured_tick(node.inbox.latest(clock_key(pack)), pack), NOW, edges, 100, True)
    assert pack.followers[0].stepped == stepped + 1


def _samples(node) -> dict:
    return {key: {name: a.copy() for name, a in item[0].arrays.items()} for key, item in node.items.items()}


def _put(node, samples: dict, k: int) -> None:
    for key, arrays in samples.items():
        kind = "leader" if "x0" in arrays else "state"
        node.items[key] = (Message(kind, 0, k, k, 0.0, NOW, arrays), NOW)


def _between(last: dict, newest: dict, f: float) -> dict:
    """The samples ``f`` of the way from ``last`` to ``newest``, as the catch-up computes them."""
    return {key: {a: (newest[key][a] - v) * f + v for a, v in arrays.items()} for key, arrays in last.items()}


def _tick_commands(node, pack, k: int, edges) -> dict[int, np.ndarray]:
    """The commands the batch publishes at tick k."""
    node.sent.clear()
    real_time_tick(node, pack, k, NOW, edges, 100, True)
    return commands(node.sent)


@pytest.mark.parametrize("catch_up", ["interpolate", "newest"])
def test_the_periods_caught_up_step_on_the_samples_between_the_last_and_the_newest(catch_up):
    """Samples of ticks 6 and 7 never came: at tick 8 the batch steps 6 and 7 on the samples
    linearly between tick 5's and tick 8's (``controller.catch_up = interpolate``), or on
    tick 8's (``newest``), exactly as a batch that was given those samples at 6 and 7."""
    n, run = 4, "r"
    rng = np.random.default_rng(11)
    sc = scenario(n, (f'controller.catch_up="{catch_up}"',))
    node = FakeNode()
    caught, given = (Pack(sc, [Follower(sc, run, i) for i in range(n)], local=True) for _ in range(2))
    edges = EdgeTimes(caught.keys)
    for k in range(6):
        put_states(node, run, n, sc.m, rng, k)
        for pack in (caught, given):
            real_time_tick(node, pack, k, NOW, edges, 100, True)
    last = _samples(node)
    put_states(node, run, n, sc.m, rng, 8)
    newest = _samples(node)
    for k in (6, 7):
        f = (k - 5) / 3
        between = _between(last, newest, f)
        _put(node, between if catch_up == "interpolate" else newest, k)
        real_time_tick(node, given, k, NOW, edges, 100, True)
    _put(node, newest, 8)
    got, want = _tick_commands(node, caught, 8, edges), _tick_commands(node, given, 8, edges)
    assert caught.followers[0].caught_up == 2 and sorted(got) == [1, 2, 3, 4]
    for agent in got:
        np.testing.assert_array_equal(got[agent], want[agent])
    np.testing.assert_array_equal(caught.proto.zx, given.proto.zx)
