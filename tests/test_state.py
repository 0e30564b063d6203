"""Explicit state (STYLE.md point 4): determinism, snapshot/restore round trips, batch = single.

Every step object is fed seeded random input sequences.  A round trip alone would also
pass for ``restore = lambda s: None`` on a stateless object or for a snapshot that
aliases the live state, so each is paired with a second property: the snapshot is a
copy (stepping on does not change it) and restoring it into a *fresh* object of the
same construction reproduces the same continuation.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from hypothesis.stateful import Bundle, RuleBasedStateMachine, invariant, rule

from controller import (
    FiniteTimeESO,
    LeaderVelocityEstimator,
    LeaderVelocityParams,
    NoObserverProtocol,
    ProtocolParams,
    SlidingModeDO,
    Smeso,
    StateError,
    Theorem7Protocol,
    Theorem11Protocol,
)
from plant_sim.dynamics import VanDerPol
from plant_sim.plant import Plant
from smdob.scenario import build_plant, load

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"
RATE = 1000.0
P11 = ProtocolParams()  # Table 1
MODEL = VanDerPol().f  # eq. (38)
FAST = settings(max_examples=25, deadline=None)


# ------------------------------------------------------------------ the objects under test
def make(kind: str, shape, scheme: str = "euler"):
    """A fresh step object; the same call twice gives two objects of the same construction."""
    p11 = ProtocolParams(scheme=scheme)
    if kind == "eso":
        return FiniteTimeESO(P11.eso_x, RATE, shape, scheme)
    if kind == "smdob":
        return SlidingModeDO(P11.smdob_x, RATE, shape, scheme)
    if kind == "smeso":
        return Smeso(P11.eso_x, P11.smdob_x, RATE, shape, scheme)
    if kind == "theorem7":
        return Theorem7Protocol(ProtocolParams(protocol="theorem7", scheme=scheme), MODEL, shape)
    if kind == "theorem11":
        return Theorem11Protocol(p11, MODEL, shape)
    if kind == "theorem11_zeros":
        return Theorem11Protocol(ProtocolParams(init="zeros", scheme=scheme), MODEL, shape)
    if kind == "none":
        return NoObserverProtocol(ProtocolParams(protocol="none", scheme=scheme), MODEL, shape)
    if kind == "lve":
        degree = np.linspace(0.3, 0.8, shape[0])  # any positive row totals
        return LeaderVelocityEstimator(LeaderVelocityParams(), RATE, shape, scheme, degree)
    raise AssertionError(kind)


KINDS = ("eso", "smdob", "smeso", "theorem7", "theorem11", "theorem11_zeros", "none", "lve")
SCHEMES = ("euler", "substeps", "implicit")
INPUT_NAMES = ("x", "v", "ex", "evc", "v_ff", "y", "a_hat", "w0", "d")


def inputs(seed: int, steps: int, shape) -> list[dict]:
    """``steps`` random input sets, |values| < 3 so nothing blows up."""
    rng = np.random.default_rng(seed)
    return [{k: rng.uniform(-3, 3, size=shape) for k in INPUT_NAMES} for _ in range(steps)]


def feed(kind: str, obj, u: dict) -> tuple:
    """One step of ``obj``; returns copies of everything it outputs."""
    if kind == "eso":
        s, a = obj.step(u["y"])
        return s.copy(), a.copy()  # step returns the live state
    if kind == "smdob":
        return (obj.step(u["y"], u["a_hat"]).copy(),)
    if kind == "smeso":
        return (obj.step(u["y"]).copy(),)
    if kind == "lve":
        obj.start(u["w0"])  # takes effect only before the first step
        return (obj.step(u["d"]).copy(),)
    cmd = obj.step(u["x"], u["v"], u["ex"], u["evc"], u["v_ff"]).copy()
    out = (cmd, obj.sliding.copy())
    return out + ((obj.dh_hat.copy(),) if obj.dh_hat is not None else ())


def assert_outputs_equal(got: list[tuple], want: list[tuple]):
    assert len(got) == len(want)
    for step, (g, w) in enumerate(zip(got, want)):
        assert len(g) == len(w)
        for a, b in zip(g, w):
            assert np.all(np.isfinite(b)), f"step {step}: inputs too large, outputs not finite"
            assert np.array_equal(a, b), f"step {step}: {a} != {b}"


def assert_snap_equal(a, b, where="snap"):
    """Bit-for-bit equality of two snapshots (nested dicts of arrays and scalars)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), (where, sorted(a), sorted(b))
        for k in a:
            assert_snap_equal(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.shape == b.shape and np.array_equal(a, b), where
    else:
        assert type(a) is type(b) and a == b, (where, a, b)


def snap_arrays(snap) -> list[np.ndarray]:
    if isinstance(snap, dict):
        return [x for v in snap.values() for x in snap_arrays(v)]
    return [snap] if isinstance(snap, np.ndarray) else []


shapes = st.tuples(st.integers(1, 4), st.integers(1, 3))
seeds = st.integers(0, 2**32 - 1)


# ------------------------------------------------------------------ determinism
@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("kind", KINDS)
@FAST
@given(shape=shapes, steps=st.integers(1, 40), seed=seeds)
def test_two_fresh_objects_fed_the_same_sequence_agree_bit_for_bit(kind, scheme, shape, steps, seed):
    a, b = make(kind, shape, scheme), make(kind, shape, scheme)
    for u in inputs(seed, steps, shape):
        # interleaved, so state shared between instances would show
        out_a, out_b = feed(kind, a, u), feed(kind, b, u)
        assert_outputs_equal([out_a], [out_b])


# ------------------------------------------------------------------ round trips
@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("kind", KINDS)
@FAST
@given(shape=shapes, k=st.integers(0, 30), j=st.integers(1, 30), seed=seeds)
def test_snapshot_restore_round_trip(kind, scheme, shape, k, j, seed):
    seq = inputs(seed, k + j, shape)
    obj = make(kind, shape, scheme)
    for u in seq[:k]:
        feed(kind, obj, u)
    snap = obj.snapshot()
    frozen = copy.deepcopy(snap)
    recorded = [feed(kind, obj, u) for u in seq[k:]]

    # the snapshot is a copy: stepping on did not change it, nor does it share memory
    assert_snap_equal(snap, frozen)
    live = obj.snapshot()
    for x in snap_arrays(snap):
        for y in snap_arrays(live):
            assert not np.shares_memory(x, y)

    obj.restore(snap)
    assert_outputs_equal([feed(kind, obj, u) for u in seq[k:]], recorded)
    assert_snap_equal(snap, frozen)  # restore copied in, did not alias

    fresh = make(kind, shape, scheme)  # same construction, never stepped
    fresh.restore(snap)
    assert_outputs_equal([feed(kind, fresh, u) for u in seq[k:]], recorded)


@pytest.mark.parametrize("kind", ["eso", "smeso", "theorem7", "theorem11", "lve"])
def test_restore_really_changes_the_state(kind):
    """Against a restore that does nothing: a fresh object differs until it is restored."""
    shape = (2, 2)
    seq = inputs(7, 30, shape)
    obj = make(kind, shape)
    for u in seq[:20]:
        feed(kind, obj, u)
    snap = obj.snapshot()
    recorded = [feed(kind, obj, u) for u in seq[20:]]
    fresh = make(kind, shape)
    unrestored = [feed(kind, fresh, u) for u in seq[20:]]
    assert not all(np.array_equal(a, b) for r, q in zip(recorded, unrestored) for a, b in zip(r, q))
    fresh = make(kind, shape)
    fresh.restore(snap)
    assert_outputs_equal([feed(kind, fresh, u) for u in seq[20:]], recorded)


# ------------------------------------------------------------------ bad snapshots
@pytest.mark.parametrize("kind", KINDS)
def test_restore_rejects_a_snapshot_of_another_type(kind):
    obj = make(kind, (2, 1))
    other = "smdob" if kind == "eso" else "eso"
    with pytest.raises(StateError, match=type(obj).__name__):
        obj.restore(make(other, (2, 1)).snapshot())
    for junk in (None, [], "snapshot", {"zx": np.zeros((2, 1))}):
        with pytest.raises(StateError):
            obj.restore(junk)


@pytest.mark.parametrize("kind", [k for k in KINDS if k != "none"])  # "none" has no arrays
@pytest.mark.parametrize("other_shape", [(3, 1), (1, 1), (2, 2)])
def test_restore_rejects_a_snapshot_of_another_shape(kind, other_shape):
    obj = make(kind, (2, 1))
    before = obj.snapshot()
    with pytest.raises(StateError, match="shape"):
        obj.restore(make(kind, other_shape).snapshot())
    # (1, 1) would broadcast into (2, 1): the check must not rely on numpy refusing it
    assert_snap_equal(obj.snapshot(), before)


def test_restore_rejects_missing_and_extra_keys():
    obj = make("theorem11", (2, 1))
    snap = obj.snapshot()
    del snap["zx"]
    with pytest.raises(StateError, match="zx"):
        obj.restore(snap)
    snap = obj.snapshot()
    snap["extra"] = 1
    with pytest.raises(StateError, match="extra"):
        obj.restore(snap)
    snap = obj.snapshot()
    snap["observer_x"]["eso"] = make("smdob", (2, 1)).snapshot()  # nested wrong type
    with pytest.raises(StateError):
        obj.restore(snap)


def test_failed_restore_leaves_the_object_unchanged():
    obj = make("theorem11", (2, 1))
    for u in inputs(3, 10, (2, 1)):
        feed("theorem11", obj, u)
    before = obj.snapshot()
    other = make("theorem11", (2, 1))
    for u in inputs(4, 10, (2, 1)):
        feed("theorem11", other, u)
    bad = other.snapshot()  # fits everywhere ...
    bad["observer_alpha"]["smdob"]["integral"] = np.zeros((3, 1))  # ... except here
    with pytest.raises(StateError):
        obj.restore(bad)
    assert_snap_equal(obj.snapshot(), before)


@pytest.mark.parametrize("junk", ["abc", {"a": 1}, [[1.0], ["x"]]])
def test_restore_rejects_non_numeric_array_content_with_state_error(junk):
    obj = make("eso", (2, 1))
    snap = obj.snapshot()
    snap["s_hat"] = junk
    with pytest.raises(StateError, match="s_hat"):
        obj.restore(snap)


# ------------------------------------------------------------------ batch = single agent
@settings(max_examples=30, deadline=None)
@given(
    n=st.integers(1, 4),
    m=st.integers(1, 3),
    steps=st.integers(1, 40),
    seed=seeds,
    init=st.sampled_from(["measured", "zeros"]),
    scheme=st.sampled_from(SCHEMES),
)
def test_theorem11_batch_equals_each_agent_alone(n, m, steps, seed, init, scheme):
    params = ProtocolParams(init=init, scheme=scheme)
    batch = Theorem11Protocol(params, MODEL, (n, m))
    alone = [Theorem11Protocol(params, MODEL, (1, m)) for _ in range(n)]
    names = ("x", "v", "ex", "evc", "v_ff")
    for u in inputs(seed, steps, (n, m)):
        cmd = batch.step(*(u[k] for k in names)).copy()
        for i, p in enumerate(alone):
            c = p.step(*(u[k][i : i + 1] for k in names))
            assert np.all(np.isfinite(cmd[i]))
            assert np.array_equal(c[0], cmd[i])
            assert np.array_equal(p.sliding[0], batch.sliding[i])
            assert np.array_equal(p.dh_hat[0], batch.dh_hat[i])


# ------------------------------------------------------------------ stateful machine
SHAPE = (2, 2)
step_inputs = hnp.arrays(np.float64, (5, *SHAPE), elements=st.floats(-3, 3, allow_nan=False, allow_infinity=False))


class Theorem11Machine(RuleBasedStateMachine):
    """A Theorem11Protocol beside a tiny model: the list of inputs it has integrated.

    The model of ``restore(s)`` is "the history becomes the one at the time of s"; the
    invariant replays the history on a twin and asks for the same state, bit for bit.
    """

    saved = Bundle("saved")

    def __init__(self):
        super().__init__()
        self.obj = Theorem11Protocol(P11, MODEL, SHAPE)
        self.history: list[np.ndarray] = []
        self.all_saved: list[tuple] = []
        self.last_command = None

    @rule(u=step_inputs)
    def step(self, u):
        self.last_command = self.obj.step(*u).copy()
        self.history.append(u)

    @rule(target=saved)
    def snapshot(self):
        entry = (self.obj.snapshot(), list(self.history))
        self.all_saved.append((entry[0], copy.deepcopy(entry[0])))
        return entry

    @rule(entry=saved)
    def restore(self, entry):
        snap, history = entry
        self.obj.restore(snap)
        self.history = list(history)
        self.last_command = None  # telemetry of the last step is not state

    @invariant()
    def matches_twin_replayed_from_history(self):
        twin = Theorem11Protocol(P11, MODEL, SHAPE)
        cmd = None
        for u in self.history:
            cmd = twin.step(*u)
        assert_snap_equal(self.obj.snapshot(), twin.snapshot())
        if self.last_command is not None:
            assert np.array_equal(self.last_command, cmd)

    @invariant()
    def saved_snapshots_are_unchanged(self):
        for snap, frozen in self.all_saved:
            assert_snap_equal(snap, frozen)


TestTheorem11Machine = Theorem11Machine.TestCase
TestTheorem11Machine.settings = settings(max_examples=25, stateful_step_count=25, deadline=None)


# ------------------------------------------------------------------ the plant
SC = load(PAPER)


def make_plant(chunk_ticks: int | None = None) -> Plant:
    if chunk_ticks is None:
        return build_plant(SC)
    p = SC.plant
    return Plant(
        p.dynamics,
        p.unmatched,
        p.matched,
        p.saturation,
        SC.leader,
        SC.x0,
        SC.v0,
        SC.rate_hz,
        p.substeps,
        chunk_ticks=chunk_ticks,
    )


def commands(seed: int, steps: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(-12, 12, size=(SC.n, SC.m)) for _ in range(steps)]  # saturates both ways


def plant_step(plant: Plant, vr) -> tuple:
    plant.step(vr)
    x0, v0 = plant.leader_state()
    return (plant.y.copy(), plant.u.copy(), x0.copy(), v0.copy(), plant.unmatched_now().copy(), np.array([plant.tick]))


@settings(max_examples=20, deadline=None)
@given(steps=st.integers(1, 60), seed=seeds, chunk=st.sampled_from([None, 1, 7]))
def test_plant_is_deterministic(steps, seed, chunk):
    a, b = make_plant(chunk), make_plant(chunk)
    for vr in commands(seed, steps):
        assert_outputs_equal([plant_step(a, vr)], [plant_step(b, vr)])


@settings(max_examples=20, deadline=None)
@given(k=st.integers(0, 40), j=st.integers(1, 40), seed=seeds, chunk=st.sampled_from([None, 1, 7]))
def test_plant_snapshot_restore_round_trip(k, j, seed, chunk):
    seq = commands(seed, k + j)
    plant = make_plant(chunk)
    for vr in seq[:k]:
        plant.step(vr)
    snap = plant.snapshot()
    frozen = copy.deepcopy(snap)
    recorded = [plant_step(plant, vr) for vr in seq[k:]]
    assert_snap_equal(snap, frozen)
    assert snap["tick"] == k
    plant.restore(snap)
    assert plant.tick == k
    assert_outputs_equal([plant_step(plant, vr) for vr in seq[k:]], recorded)
    fresh = make_plant(chunk)
    fresh.restore(snap)
    assert_outputs_equal([plant_step(fresh, vr) for vr in seq[k:]], recorded)


def test_plant_round_trip_across_the_table_chunk_boundary():
    """Snapshot in one 2048-tick table, continue into the next, restore back: same continuation."""
    seq = commands(11, 2060)
    plant = make_plant()
    for vr in seq[:2040]:
        plant.step(vr)
    snap = plant.snapshot()
    recorded = [plant_step(plant, vr) for vr in seq[2040:]]
    assert plant.tick == 2060
    plant.restore(snap)  # the table now starts at 2048, after the snapshot
    assert_outputs_equal([plant_step(plant, vr) for vr in seq[2040:]], recorded)
    fresh = make_plant(chunk_ticks=5)  # a different tabulation gives the same numbers
    fresh.restore(snap)
    assert_outputs_equal([plant_step(fresh, vr) for vr in seq[2040:]], recorded)


def test_plant_restore_rejects_bad_snapshots():
    plant = make_plant()
    with pytest.raises(StateError):
        plant.restore(make("theorem11", (4, 1)).snapshot())
    snap = plant.snapshot()
    snap["y"] = np.zeros((2, 3, 1))
    with pytest.raises(StateError, match="shape"):
        plant.restore(snap)
    snap = plant.snapshot()
    del snap["tick"]
    with pytest.raises(StateError, match="tick"):
        plant.restore(snap)


@pytest.mark.parametrize("tick", [2.5, "3", None])
def test_plant_restore_rejects_a_non_integer_tick(tick):
    plant = make_plant()
    snap = plant.snapshot()
    snap["tick"] = tick
    with pytest.raises(StateError, match="tick"):
        plant.restore(snap)
