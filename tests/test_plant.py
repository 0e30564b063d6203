"""The plant simulator: RK4 with a zero-order-held, saturated command (eqs. 19, 20) and the leader (eq. 3).

Expected values come from hand derivations (the double integrator under a held
command), from the scenario's own leader and disturbance objects evaluated at
``t = tick / rate``, and from the order of RK4 (error ~ h**4 per unit time).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant_sim.plant import Plant
from smdob.scenario import build_plant, load

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"
BARE_DOUBLE_INTEGRATOR = [
    'plant.dynamics={kind = "double_integrator"}',
    "plant.unmatched=false",
    "plant.matched=false",
    "plant.saturation=false",
    "plant.x0=[0.0, 0.0, 0.0, 0.0]",
    "plant.v0=[0.0, 0.0, 0.0, 0.0]",
]


def paper_plant(*overrides: str) -> Plant:
    return build_plant(load(PAPER, list(overrides)))


# ------------------------------------------------------------------ RK4 accuracy
def _run_open_loop(substeps: int, seconds: float = 2.0) -> np.ndarray:
    """The paper plant (Van der Pol, both disturbances, saturation on) under vr_i = 3 sin(7 t + 0.7 i)."""
    plant = paper_plant(f"plant.substeps={substeps}")
    phase = 0.7 * np.arange(4)[:, None]
    for k in range(int(round(seconds * plant.rate_hz))):
        plant.step(3.0 * np.sin(7.0 * k / plant.rate_hz + phase))
    assert plant.tick == 2000
    return plant.y.copy()


def test_rk4_converges_at_fourth_order():
    ref = _run_open_loop(64)  # error ~ 64**-4 of substeps=1: far below the others
    err1 = np.abs(_run_open_loop(1) - ref).max()
    err2 = np.abs(_run_open_loop(2) - ref).max()
    assert np.all(np.isfinite(ref)) and np.abs(ref).max() > 0.5  # the state did move
    assert err1 < 1e-8, err1  # one RK4 step per 1 ms period is accurate to ~4e-10
    assert err2 < err1
    assert err1 / err2 > 8.0, (err1, err2)  # 4th order: halving h divides the error by ~16
    assert err1 / err2 < 32.0, (err1, err2)  # ... and not by more (that would be a higher order)


# ------------------------------------------------------------------ zero-order hold
def test_constant_command_over_one_period_from_rest_is_exact():
    plant = paper_plant(*BARE_DOUBLE_INTEGRATOR)
    h = plant.h
    assert h == 1e-3
    u = np.array([[3.0], [-2.0], [0.5], [7.0]])
    plant.step(u)
    # x' = v, v' = u with u held: x(h) = u h^2 / 2, v(h) = u h (RK4 is exact on this polynomial)
    np.testing.assert_allclose(plant.x, u * h * h / 2, rtol=0, atol=1e-15)
    np.testing.assert_allclose(plant.v, u * h, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(plant.u, u)
    assert plant.tick == 1 and plant.t == h


@pytest.mark.parametrize("substeps", [1, 3])
def test_held_commands_over_many_periods_follow_the_hand_recursion(substeps):
    plant = paper_plant(*BARE_DOUBLE_INTEGRATOR, f"plant.substeps={substeps}")
    h = plant.h
    rng = np.random.default_rng(5)
    x = np.zeros((4, 1))
    v = np.zeros((4, 1))
    for _ in range(50):
        u = rng.uniform(-8, 8, size=(4, 1))
        plant.step(u)
        # the period's exact solution: x += v h + u h^2 / 2, v += u h
        x, v = x + v * h + u * h * h / 2, v + u * h
    np.testing.assert_allclose(plant.x, x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(plant.v, v, rtol=1e-12, atol=1e-15)


def test_unmatched_disturbance_enters_the_position_equation_only():
    # x' = v + dh(t), v' = u (eq. 19), dh = 0.5 constant (omega 0, phase pi/2): x = 0.5 t
    plant = paper_plant(
        *BARE_DOUBLE_INTEGRATOR[:1],
        *BARE_DOUBLE_INTEGRATOR[2:],
        "plant.unmatched=[{amp = 0.5, omega = 0.0, phase = 1.5707963267948966}]",
    )
    for _ in range(10):
        plant.step(np.zeros((4, 1)))
    np.testing.assert_allclose(plant.x, 0.5 * 10 * plant.h, rtol=1e-13)
    np.testing.assert_array_equal(plant.v, np.zeros((4, 1)))
    np.testing.assert_allclose(plant.unmatched_now(), 0.5, rtol=1e-15)


# ------------------------------------------------------------------ saturation (eq. 20)
def test_saturation_is_applied_with_the_paper_bounds():
    plant = paper_plant()
    plant.step(np.full((4, 1), 100.0))
    np.testing.assert_array_equal(plant.u, np.full((4, 1), 10.0))
    plant.step(np.full((4, 1), -100.0))
    np.testing.assert_array_equal(plant.u, np.full((4, 1), -5.0))
    plant.step(np.array([[100.0], [-100.0], [3.0], [-4.9]]))
    np.testing.assert_array_equal(plant.u, [[10.0], [-5.0], [3.0], [-4.9]])


def test_the_saturated_command_is_what_drives_the_dynamics():
    at_limit, beyond, inside = paper_plant(), paper_plant(), paper_plant()
    at_limit.step(np.full((4, 1), 10.0))
    beyond.step(np.full((4, 1), 100.0))
    inside.step(np.full((4, 1), 9.9))
    np.testing.assert_array_equal(beyond.y, at_limit.y)
    assert not np.array_equal(inside.y, at_limit.y)
    low, very_low = paper_plant(), paper_plant()
    low.step(np.full((4, 1), -5.0))
    very_low.step(np.full((4, 1), -1e6))
    np.testing.assert_array_equal(very_low.y, low.y)


def test_without_saturation_the_command_passes_through():
    plant = paper_plant("plant.saturation=false")
    plant.step(np.full((4, 1), 100.0))
    np.testing.assert_array_equal(plant.u, np.full((4, 1), 100.0))


# ------------------------------------------------------------------ the leader and the tables
TICKS = [0, 1, 2, 1000, 2046, 2047, 2048, 2049, 4095, 4096, 4097, 5000]


@pytest.mark.parametrize(
    "overrides",
    [[], ["plant.substeps=3"], ["leader.omega=2", "leader.amplitude=0.5", "leader.phase=0.3", "leader.offset=-1"]],
)
def test_leader_state_is_the_leader_at_tick_over_rate_across_table_chunks(overrides):
    sc = load(PAPER, overrides)
    plant = build_plant(sc)
    zero = np.zeros((4, 1))
    for tick in range(TICKS[-1] + 1):
        assert plant.tick == tick
        if tick in TICKS:
            t = tick / sc.rate_hz
            x0, v0 = plant.leader_state()
            assert x0.shape == (1,) and v0.shape == (1,)
            np.testing.assert_allclose(x0, sc.leader.position(t), rtol=0, atol=1e-15)
            np.testing.assert_allclose(v0, sc.leader.velocity(t), rtol=0, atol=1e-15)
            # the tables rotate phasors between exact anchors: within 1e-12 of the amplitude
            np.testing.assert_allclose(plant.unmatched_now(), sc.plant.unmatched.value(t), rtol=0, atol=1e-12)
            dh = sc.plant.unmatched.at_ticks(tick + 1, 1, sc.rate_hz, sc.plant.substeps)[tick]
            np.testing.assert_array_equal(plant.unmatched_now(), dh)  # and the records have the same
            assert plant.t == t
        plant.step(zero)


def test_leader_state_reads_the_same_after_jumping_back_across_a_chunk():
    plant = paper_plant()
    sc = load(PAPER)
    for _ in range(2050):
        plant.step(np.zeros((4, 1)))
    snap = plant.snapshot()
    snap["tick"] = 10  # back into the first table
    plant.restore(snap)
    x0, v0 = plant.leader_state()
    np.testing.assert_allclose(x0, sc.leader.position(0.01), rtol=0, atol=1e-15)
    np.testing.assert_allclose(v0, sc.leader.velocity(0.01), rtol=0, atol=1e-15)


@pytest.mark.parametrize("overrides", [[], ["plant.substeps=3", "leader.omega=2", "leader.phase=0.3"]])
def test_reading_the_leader_outside_the_tables_fills_none_and_reads_what_they_will_hold(overrides):
    """At a run's first tick and its last (a tick past the last chunk), the leader is read
    without the disturbances' tables being filled, and its tables are kept for the step
    that fills those (a networked plant reads the leader twice before it steps); the value is
    the one the tables hold once a step fills them, bit for bit."""
    sc = load(PAPER, overrides)
    p = sc.plant
    plant = Plant(p.dynamics, p.unmatched, p.matched, p.saturation, sc.leader, sc.x0, sc.v0, sc.rate_hz, p.substeps,
                  chunk_ticks=7)  # fmt: skip
    for tick in (0, 7, 14):  # each the start of a chunk not filled yet
        x0, v0 = plant.leader_state()
        assert plant._table_tick == (None if tick == 0 else tick - 7)  # nothing was filled
        lead = plant._lead
        plant.leader_state()
        assert plant._lead is lead  # read again from the leader's tables, not filled again
        plant.step(np.zeros((4, 1)))  # fills the chunk that holds the tick
        assert plant._table_tick == tick and plant._x0 is lead[1]  # with the leader's tables read ahead
        plant.restore({**plant.snapshot(), "tick": tick})
        held = plant.leader_state()
        np.testing.assert_array_equal(x0, held[0])
        np.testing.assert_array_equal(v0, held[1])
        for _ in range(7):
            plant.step(np.zeros((4, 1)))


@settings(max_examples=15, deadline=None)
@given(ticks=st.integers(1, 40), chunk=st.integers(1, 9), seed=st.integers(0, 2**32 - 1))
def test_chunk_size_does_not_change_the_trajectory(ticks, chunk, seed):
    sc = load(PAPER)
    p = sc.plant
    small = Plant(
        p.dynamics,
        p.unmatched,
        p.matched,
        p.saturation,
        sc.leader,
        sc.x0,
        sc.v0,
        sc.rate_hz,
        p.substeps,
        chunk_ticks=chunk,
    )
    big = build_plant(sc)
    rng = np.random.default_rng(seed)
    for _ in range(ticks):
        vr = rng.uniform(-12, 12, size=(4, 1))
        small.step(vr)
        big.step(vr)
        np.testing.assert_allclose(small.y, big.y, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(small.leader_state(), big.leader_state(), rtol=0, atol=1e-15)


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    "vr", [np.zeros(4), np.zeros((4, 2)), np.zeros((1, 1)), np.zeros((3, 1)), 0.0, np.zeros((4, 1, 1))]
)
def test_bad_command_shape_raises_value_error_and_leaves_the_plant_alone(vr):
    plant = paper_plant()
    plant.step(np.ones((4, 1)))
    before = plant.snapshot()
    with pytest.raises(ValueError, match=r"command shape"):
        plant.step(vr)
    assert plant.tick == before["tick"]
    np.testing.assert_array_equal(plant.y, before["y"])


def test_bad_construction_raises_value_error():
    sc = load(PAPER)
    p = sc.plant
    args = (p.dynamics, p.unmatched, p.matched, p.saturation, sc.leader)
    with pytest.raises(ValueError, match="x0"):
        Plant(*args, sc.x0, sc.v0[:3], sc.rate_hz)
    with pytest.raises(ValueError, match="plant.unmatched"):
        Plant(*args, sc.x0[:3], sc.v0[:3], sc.rate_hz)
    with pytest.raises(ValueError, match="plant.substeps"):
        Plant(*args, sc.x0, sc.v0, sc.rate_hz, substeps=0)
    with pytest.raises(ValueError, match="plant.substeps"):
        Plant(*args, sc.x0, sc.v0, sc.rate_hz, substeps=2.0)
