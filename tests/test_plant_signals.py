"""Tests of the plant's signal models: drift (eq. 38), disturbances, saturation
(eq. 20) and leader trajectories (eq. 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from plant_sim.disturbance import PAPER_MATCHED, PAPER_UNMATCHED, SumOfSinusoids, make_disturbance
from plant_sim.dynamics import DoubleIntegrator, VanDerPol, make_dynamics
from plant_sim.leader import ConstantLeader, SinusoidLeader, SmoothPiecewiseLeader, make_leader
from plant_sim.saturation import NoSaturation, Saturation, make_saturation, saturate
from plant_sim.tables import ANCHOR

FAST = settings(max_examples=60, deadline=None)
finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
bound = st.floats(min_value=0.0, max_value=1e3, allow_nan=False, allow_infinity=False)


# ---------------------------------------------------------------- dynamics (eq. 38)
def test_van_der_pol_paper_values_match_hand_formula():
    x = np.array([[-0.5649], [-0.4979], [0.7858], [0.4064]])  # Section 4 x(0)
    v = np.array([[0.5557], [0.1844], [0.2120], [0.0773]])  # Section 4 v(0)
    got = make_dynamics({"kind": "van_der_pol"}, 4, 1).f(x, v)
    for i in range(4):
        xi, vi = float(x[i, 0]), float(v[i, 0])
        assert got[i, 0] == pytest.approx(-2 * xi + 3 * (1 - xi**2) * vi, rel=1e-14)
    assert VanDerPol().f(np.array([[0.5]]), np.array([[1.0]]))[0, 0] == pytest.approx(1.25)


def test_van_der_pol_per_agent_and_per_component_coefficients():
    n, m = 3, 2
    spec = {"kind": "van_der_pol", "a": 1.0, "b": [1, 2, 3], "c": [[0.5, 1], [1, 1], [2, 0]]}
    model = make_dynamics(spec, n, m)
    rng = np.random.default_rng(1)
    x, v = rng.normal(size=(n, m)), rng.normal(size=(n, m))
    b = np.array([[1.0], [2.0], [3.0]])
    c = np.array([[0.5, 1], [1, 1], [2, 0]])
    np.testing.assert_allclose(model.f(x, v), -x + b * (1 - c * x**2) * v, rtol=1e-13)
    sub = model.subset([2, 0])
    np.testing.assert_allclose(sub.f(x[[2, 0]], v[[2, 0]]), model.f(x, v)[[2, 0]], rtol=1e-13)
    assert sub.describe()["b"] == [[3.0], [1.0]]
    assert model.describe()["a"] == 1.0


def test_double_integrator_is_zero():
    model = make_dynamics({"kind": "double_integrator"}, 2, 3)
    assert isinstance(model, DoubleIntegrator)
    x = np.ones((2, 3))
    np.testing.assert_array_equal(model.f(x, x), np.zeros((2, 3)))
    assert model.subset([1]).describe() == {"kind": "double_integrator"}


@pytest.mark.parametrize(
    "spec, match",
    [
        ({"kind": "rigid_body"}, r"plant\.dynamics\.kind"),
        ({}, r"plant\.dynamics\.kind"),
        ({"kind": "van_der_pol", "d": 1.0}, r"plant\.dynamics\.d"),
        ({"kind": "double_integrator", "a": 1.0}, r"plant\.dynamics\.a"),
        ({"kind": "van_der_pol", "b": [1, 2]}, r"plant\.dynamics\.b: expected a number, a list of 4"),
        ({"kind": "van_der_pol", "c": [[1, 2]] * 4}, r"plant\.dynamics\.c"),
        ({"kind": "van_der_pol", "a": float("nan")}, r"plant\.dynamics\.a.*finite"),
        ({"kind": "van_der_pol", "a": "2"}, r"plant\.dynamics\.a"),
        ({"kind": "van_der_pol", "b": True}, r"plant\.dynamics\.b"),
    ],
)
def test_make_dynamics_rejects_bad_specs(spec, match):
    with pytest.raises(ValueError, match=match):
        make_dynamics(spec, 4, 1)


def test_van_der_pol_rejects_non_finite_coefficients():
    with pytest.raises(ValueError, match="^b"):
        VanDerPol(b=np.array([[1.0], [np.inf]]))


# ---------------------------------------------------------------- saturation (eq. 20)
@FAST
@given(vr=hnp.arrays(float, (4, 2), elements=finite), u_min=bound, u_max=bound)
def test_saturation_stays_in_bounds_and_is_identity_inside(vr, u_min, u_max):
    sat = Saturation(u_min, u_max)
    u = sat.apply(vr)
    assert np.all(u >= -u_min) and np.all(u <= u_max)
    inside = (vr > -u_min) & (vr < u_max)
    np.testing.assert_array_equal(u[inside], vr[inside])
    np.testing.assert_array_equal(sat.clipped(vr), u != vr)
    np.testing.assert_array_equal(saturate(vr, u_min, u_max), np.clip(vr, -u_min, u_max))


def test_saturation_paper_bounds_out_and_per_agent():
    sat = make_saturation([5, 10])
    vr = np.array([[-7.0], [-5.0], [0.0], [10.0], [12.0]])
    out = np.empty_like(vr)
    assert sat.apply(vr, out=out) is out
    np.testing.assert_array_equal(out.ravel(), [-5, -5, 0, 10, 10])
    np.testing.assert_array_equal(sat.clipped(vr).ravel(), [True, False, False, False, True])
    per_agent = Saturation(np.array([[1.0], [2.0]]), np.array([[3.0], [4.0]]))
    np.testing.assert_array_equal(per_agent.apply(np.array([[-9.0], [9.0]])), [[-1.0], [4.0]])
    assert per_agent.subset([1]).describe() == {"kind": "saturation", "u_min": [[2.0]], "u_max": [[4.0]]}


def test_saturation_propagates_nan():
    u = Saturation(5.0, 10.0).apply(np.array([np.nan, 20.0]))
    assert math.isnan(u[0]) and u[1] == 10.0


@FAST
@given(vr=hnp.arrays(float, (3, 1), elements=finite))
def test_no_saturation_is_identity(vr):
    sat = make_saturation(False)
    assert isinstance(sat, NoSaturation)
    np.testing.assert_array_equal(sat.apply(vr), vr)
    out = np.empty_like(vr)
    assert sat.apply(vr, out=out) is out and np.array_equal(out, vr)
    assert not sat.clipped(vr).any()


@pytest.mark.parametrize("spec", [True, [5], [5, 10, 1], [-5, 10], [5, -1], [5, float("nan")], "5,10", [True, 1], None])
def test_make_saturation_rejects_bad_specs(spec):
    with pytest.raises(ValueError, match=r"plant\.saturation"):
        make_saturation(spec)


@pytest.mark.parametrize(
    "u_min, u_max, name", [(-1.0, 1.0, "u_min"), (1.0, float("nan"), "u_max"), (1.0, np.array([1.0, -2.0]), "u_max")]
)
def test_saturation_validates_bounds(u_min, u_max, name):
    with pytest.raises(ValueError, match=name):
        Saturation(u_min, u_max)


# ---------------------------------------------------------------- disturbances
@st.composite
def sinusoid_terms(draw):
    k, n, m = draw(st.integers(0, 3)), draw(st.integers(1, 3)), draw(st.integers(1, 2))
    el = lambda lo, hi: st.floats(lo, hi, allow_nan=False)  # noqa: E731
    amp = draw(hnp.arrays(float, (k, n, m), elements=el(-3, 3)))
    omega = draw(hnp.arrays(float, (k, n, m), elements=el(0, 5)))
    phase = draw(hnp.arrays(float, (k, n, m), elements=el(-math.pi, math.pi)))
    return SumOfSinusoids(amp, omega, phase)


@FAST
@given(d=sinusoid_terms())
def test_disturbance_vectorised_equals_loop(d):
    ts = np.linspace(-3.0, 7.0, 23)
    np.testing.assert_allclose(d.values(ts), np.stack([d.value(t) for t in ts]), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(d.derivatives(ts), np.stack([d.derivative(t) for t in ts]), rtol=1e-13, atol=1e-13)
    assert d.values(ts).shape == (len(ts), d.n, d.m)


@FAST
@given(d=sinusoid_terms(), q0=st.integers(0, 3 * ANCHOR), rate=st.sampled_from([100.0, 1000.0, 4000.0]))
def test_the_plants_rotated_grid_holds_to_the_sine_and_does_not_depend_on_its_start(d, q0, rate):
    """The plant's tables rotate phasors between exact anchors: within 1e-12 of the
    amplitude of ``values``, and a table started anywhere is the same numbers as the
    rows of one started earlier (the anchors are absolute)."""
    count = 2 * ANCHOR + 7
    grid = np.empty((count, d.n, d.m))
    d.grid_into(q0, rate, grid)
    exact = d.values(np.arange(q0, q0 + count) / rate)
    np.testing.assert_allclose(grid, exact, rtol=0, atol=1e-12 * max(1.0, float(np.abs(d.amp).sum())))
    later = np.empty((count - 5, d.n, d.m))
    d.grid_into(q0 + 5, rate, later)
    np.testing.assert_array_equal(later, grid[5:])


def test_a_grid_into_the_wrong_shape_is_refused():
    d = SumOfSinusoids(np.ones((1, 2, 1)), np.ones((1, 2, 1)), np.zeros((1, 2, 1)))
    with pytest.raises(ValueError, match="grid_into: out has shape"):
        d.grid_into(0, 100.0, np.empty((4, 3, 1)))


@FAST
@given(d=sinusoid_terms())
def test_disturbance_derivative_matches_central_difference(d):
    ts, h = np.linspace(0.0, 10.0, 17), 1e-5
    fd = (d.values(ts + h) - d.values(ts - h)) / (2 * h)
    np.testing.assert_allclose(d.derivatives(ts), fd, atol=1e-6)


@FAST
@given(d=sinusoid_terms())
def test_rate_bound_and_bound_hold_on_fine_grid(d):
    ts = np.linspace(0.0, 40.0, 8001)
    assert np.all(np.abs(d.derivatives(ts)) <= d.rate_bound() + 1e-12)
    assert np.all(np.abs(d.values(ts)) <= d.bound() + 1e-12)


def test_paper_disturbances_match_section_4():
    dh = make_disturbance(PAPER_UNMATCHED, 4, 1, "plant.unmatched")
    dd = make_disturbance(PAPER_MATCHED, 4, 1, "plant.matched")
    for t in (0.0, 0.7, 3.1, 25.0):
        s, c = math.sin, math.cos
        np.testing.assert_allclose(
            dh.value(t).ravel(), [s(0.2 * t), c(0.3 * t), 2 * s(0.1 * t), 2 * c(0.1 * t)], atol=1e-14
        )
        np.testing.assert_allclose(
            dd.value(t).ravel(), [0.9 * s(t), 1.5 * c(2 * t), 1.8 * s(3 * t), 2.1 * c(2 * t)], atol=1e-14
        )
    np.testing.assert_allclose(dd.rate_bound().ravel(), [0.9, 3.0, 5.4, 4.2])
    ts = np.linspace(0.0, 200.0, 200001)  # single terms: the rate bound is attained
    np.testing.assert_allclose(np.abs(dd.derivatives(ts)).max(axis=0), dd.rate_bound(), rtol=1e-4)


def test_make_disturbance_forms():
    zero = make_disturbance(False, 3, 2, "plant.matched")
    assert zero.terms == 0 and np.array_equal(zero.values(np.arange(4.0)), np.zeros((4, 3, 2)))
    assert np.array_equal(zero.rate_bound(), np.zeros((3, 2)))
    d = make_disturbance(
        [{"amp": 2.0, "omega": [1, 2, 3]}, {"amp": [[1, 0], [0, 1], [1, 1]], "omega": 0.5, "phase": 1.0}],
        3,
        2,
        "plant.matched",
    )
    t = 0.9
    expect = 2.0 * np.sin(np.array([[1.0], [2.0], [3.0]]) * t) * np.ones((3, 2))
    expect += np.array([[1, 0], [0, 1], [1, 1]]) * np.sin(0.5 * t + 1.0)
    np.testing.assert_allclose(d.value(t), expect, rtol=1e-13)
    sub = d.subset([2])
    np.testing.assert_allclose(sub.value(t), d.value(t)[[2]])
    assert d.describe()["omega"][1] == [[0.5, 0.5]] * 3


@pytest.mark.parametrize(
    "spec, match",
    [
        (True, r"plant\.unmatched: expected false"),
        ({"amp": 1.0, "omega": 1.0}, r"plant\.unmatched: expected false"),
        ([{"amp": 1, "omega": 1}, {"amp": 1, "omega": -1}], r"plant\.unmatched\[1\]\.omega"),
        ([{"amp": 1, "omega": 1}, {"amp": 1, "omega": [1, 2]}], r"plant\.unmatched\[1\]\.omega: expected"),
        ([{"amp": 1, "omega": 1, "freq": 2}], r"plant\.unmatched\[0\]\.freq"),
        ([{"omega": 1}], r"plant\.unmatched\[0\]\.amp"),
        ([{"amp": float("inf"), "omega": 1}], r"plant\.unmatched\[0\]\.amp"),
        ([{"amp": 1, "omega": 1, "phase": "0"}], r"plant\.unmatched\[0\]\.phase"),
        ([3.0], r"plant\.unmatched\[0\]"),
    ],
)
def test_make_disturbance_rejects_bad_specs(spec, match):
    with pytest.raises(ValueError, match=match):
        make_disturbance(spec, 4, 1, "plant.unmatched")


def test_sum_of_sinusoids_validates():
    one = np.ones((1, 2, 1))
    with pytest.raises(ValueError, match="shapes differ"):
        SumOfSinusoids(one, np.ones((1, 3, 1)), one)
    with pytest.raises(ValueError, match="omega"):
        SumOfSinusoids(one, -one, one)
    with pytest.raises(ValueError, match="phase"):
        SumOfSinusoids(one, one, np.full((1, 2, 1), np.nan))
    with pytest.raises(ValueError, match="amp"):
        SumOfSinusoids(np.ones((2, 1)), one, one)


# ---------------------------------------------------------------- leaders (eq. 3)
LEADERS = [
    SinusoidLeader(),
    SinusoidLeader([1.0, 0.5], [1.0, 3.0], phase=0.3, offset=[0.0, -1.0]),
    ConstantLeader([1.5, -2.0]),
    SmoothPiecewiseLeader([0.0, 1.0, 2.5, 4.0], [0.0, 2.0, -1.0, -1.0]),
    SmoothPiecewiseLeader([1.0, 3.0], [[0.0, 1.0], [1.0, -1.0]]),
]


@pytest.mark.parametrize("leader", LEADERS, ids=lambda ld: ld.describe()["kind"])
def test_leader_derivatives_are_consistent(leader):
    ts, h = np.linspace(-1.0, 6.0, 141), 1e-5
    x, v, a = leader.positions(ts), leader.velocities(ts), leader.accelerations(ts)
    assert x.shape == v.shape == a.shape == (ts.size, leader.m)
    np.testing.assert_allclose(v, (leader.positions(ts + h) - leader.positions(ts - h)) / (2 * h), atol=1e-6)
    # the piecewise leader's jerk jumps at the knots: there the central difference
    # is off by |jerk jump| h / 4, hence the smaller step for this one
    h2 = 1e-7
    np.testing.assert_allclose(a, (leader.velocities(ts + h2) - leader.velocities(ts - h2)) / (2 * h2), atol=1e-5)
    for i in (0, 40, 77, 140):
        np.testing.assert_allclose(leader.position(ts[i]), x[i], rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(leader.velocity(ts[i]), v[i], rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(leader.acceleration(ts[i]), a[i], rtol=1e-13, atol=1e-15)
    assert np.all(np.abs(a) <= leader.accel_bound() + 1e-12)


def test_default_leader_is_sin_t():
    leader = make_leader({"kind": "sinusoid"}, 1)
    for t in (0.0, 0.4, 2.0):
        assert leader.position(t)[0] == pytest.approx(math.sin(t))
        assert leader.velocity(t)[0] == pytest.approx(math.cos(t))
    assert leader.accel_bound() == 1.0


@st.composite
def waypoints(draw):
    k = draw(st.integers(1, 5))
    m = draw(st.integers(1, 2))
    steps = draw(st.lists(st.floats(0.2, 5.0), min_size=k, max_size=k))
    times = np.concatenate([[draw(st.floats(-5.0, 5.0))], steps]).cumsum()
    # no subnormals: at 5e-324 an acceleration is a few units of the last place, and the
    # bound's tightness (a ratio) means nothing; the bound itself holds there (accel_bound)
    points = draw(hnp.arrays(float, (k + 1, m), elements=st.floats(-10.0, 10.0, allow_subnormal=False)))
    return times, points


@FAST
@given(wp=waypoints())
def test_piecewise_leader_is_continuous_and_acceleration_bounded(wp):
    times, points = wp
    leader = SmoothPiecewiseLeader(times.tolist(), points.tolist())
    np.testing.assert_allclose(leader.positions(times), points, atol=1e-12)
    eps = 1e-9
    for fn in (leader.positions, leader.velocities, leader.accelerations):
        np.testing.assert_allclose(fn(times - eps), fn(times + eps), atol=1e-6 * (1 + leader.accel_bound()))
    np.testing.assert_array_equal(leader.velocities(times), 0.0)  # rest at every knot
    np.testing.assert_array_equal(leader.positions([times[0] - 9.0, times[-1] + 9.0]), points[[0, -1]])
    ts = np.linspace(times[0] - 1.0, times[-1] + 1.0, 20001)
    acc = np.abs(leader.accelerations(ts)).max()
    assert acc <= leader.accel_bound() * (1 + 1e-12)
    if leader.accel_bound() > 0:  # the analytic bound is tight
        assert acc >= 0.99 * leader.accel_bound()


def test_make_leader_forms():
    leader = make_leader({"kind": "piecewise", "times": [0, 1], "positions": [0, [2, 3]]}, 2)
    np.testing.assert_allclose(leader.position(5.0), [2.0, 3.0])
    assert leader.accel_bound() == pytest.approx(10 / math.sqrt(3) * 3)
    assert make_leader({"kind": "constant", "position": 1.0}, 3).positions([0.0, 1.0]).shape == (2, 3)
    single = make_leader({"kind": "piecewise", "times": [2.0], "positions": [4.0]}, 1)
    assert single.position(0.0)[0] == 4.0 and single.accel_bound() == 0.0
    assert make_leader({"kind": "sinusoid", "omega": 2.0, "amplitude": [1, 3]}, 2).accel_bound() == 12.0


@pytest.mark.parametrize(
    "spec, match",
    [
        ({"kind": "spline"}, r"leader\.kind"),
        ([1, 2], r"leader"),
        ({"kind": "sinusoid", "freq": 1.0}, r"leader\.freq"),
        ({"kind": "sinusoid", "omega": "fast"}, r"leader\.omega"),
        ({"kind": "sinusoid", "amplitude": [1, 2, 3]}, r"leader\.amplitude"),
        ({"kind": "sinusoid", "offset": float("nan")}, r"leader\.offset"),
        ({"kind": "constant"}, r"leader\.position"),
        ({"kind": "piecewise", "times": [0, 1, 1], "positions": [0, 1, 2]}, r"leader\.times.*increasing"),
        ({"kind": "piecewise", "times": [0, 1], "positions": [0, 1, 2]}, r"leader\.positions"),
        ({"kind": "piecewise", "times": [0, 1], "positions": [0, [1, 2]]}, r"leader\.positions\[1\]"),
        ({"kind": "piecewise", "positions": [0]}, r"leader\.times"),
        ({"kind": "piecewise", "times": [0, float("inf")], "positions": [0, 1]}, r"leader\.times"),
    ],
)
def test_make_leader_rejects_bad_specs(spec, match):
    with pytest.raises(ValueError, match=match):
        make_leader(spec, 1)


def test_leader_classes_validate():
    with pytest.raises(ValueError, match="times"):
        SmoothPiecewiseLeader([1.0, 0.0], [0.0, 1.0])
    with pytest.raises(ValueError, match="omega"):
        SinusoidLeader(omega=[1.0, 2.0], m=3)
    with pytest.raises(ValueError, match="position"):
        ConstantLeader([1.0, float("nan")])
