"""The C core (``controller/core/``) back to back: against the numba kernels it replaced, on
every recorded array of the paper scenario, and against its readable Python reference
(``controller/laws.py``, ``schemes.py``, ``reference.py``) under drawn gains, rates and
states, bit for bit; the float build; and the controller's imports."""

from __future__ import annotations

import hashlib
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import core32, core64, laws, reference, schemes
from controller.binding import IMPLICIT, PROTOCOLS, SCHEME_CODES, ObserverParams, ProtocolScalars, protocol_record
from smdob.scenario import load
from smdob.sim.runner import simulate

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
# sha256 (first 16 hex digits) of every array smdob sim recorded on the paper scenario, each
# protocol x scheme x leader-velocity mode, computed with the numba kernels the core replaced
# (NaN counted as one value: a diverged run's NaNs differ in their sign bit between the two)
HASHES = json.loads((ROOT / "tests" / "data" / "paper_hashes.json").read_text())


def digest(a: np.ndarray) -> str:
    if a.dtype.kind == "f":
        a = np.where(np.isnan(a), np.nan, a)
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]


@pytest.mark.parametrize("key", sorted(HASHES))
def test_every_recorded_array_of_the_paper_scenario_is_what_the_numba_kernels_recorded(key):
    protocol, scheme, mode = key.split("/")
    over = [
        f'controller.protocol="{protocol}"',
        f'controller.scheme="{scheme}"',
        f'controller.leader_velocity="{mode}"',
    ]
    tr = simulate(load(PAPER, over))
    assert {k: digest(a) for k, a in tr.arrays().items()} == HASHES[key]


def same(a: float, b: float) -> bool:
    """Equal as IEEE values, the sign of zero included; NaN equals NaN."""
    return float(a).hex() == float(b).hex() or (a != a and b != b)


values = st.one_of(
    st.floats(-50.0, 50.0, allow_nan=False),
    st.floats(-1e-6, 1e-6, allow_nan=False),  # near the exponents' singularity at 0
    st.sampled_from([0.0, -0.0]),
)


@st.composite
def observers(draw, scheme=None):
    lam1 = draw(st.floats(0.51, 0.99))
    th1 = draw(st.floats(1.0, 2.0))
    h = 1.0 / draw(st.floats(50.0, 5000.0))
    scheme = draw(st.sampled_from(sorted(SCHEME_CODES))) if scheme is None else scheme
    return ObserverParams(
        draw(st.floats(0.1, 20.0)), lam1, th1, 2 * lam1 - 1, th1 + lam1 - 1,
        draw(st.floats(0.1, 20.0)), draw(st.floats(0.1, 20.0)), h, 1.0, SCHEME_CODES[scheme],
        draw(st.integers(1, 12)),
    )  # fmt: skip


@settings(max_examples=400, deadline=None)
@given(observers(), values, values, values, values)
def test_one_observer_period_is_the_references_bit_for_bit(p, y, s, a, i):
    state = [s, a, i]
    want = reference.smeso_element(y, state, p)
    got = core64.smeso(p.packed(), y, s, a, i)
    assert all(same(g, w) for g, w in zip(got, (want, *state))), (got, want, state)


@settings(max_examples=300, deadline=None)
@given(observers(scheme="implicit"), st.sampled_from([1, 2]), values, values, st.booleans())
def test_the_implicit_solve_takes_the_references_iterations_to_the_same_root(p, mode, k_b, k_s, take):
    # the bracket's far end as the two callers put it (ESO + SMDOB; the ESO alone)
    xi_start = schemes.super_twisting(k_b, p.h, p.c1, p.c2)[0] - k_s if mode == 1 else -k_s
    k_b = k_b if mode == 1 else 0.0
    want = schemes._root(xi_start, mode, k_b, k_s, p, take)
    got = core64.root(p.packed(), xi_start, mode, k_b, k_s, take)
    assert len(got) == len(want), got
    assert got[1] == want[1] and all(same(g, w) for g, w in zip(got[:1] + got[2:], want[:1] + want[2:])), (got, want)


@settings(max_examples=200, deadline=None)
@given(values, values, st.floats(0.1, 20.0), st.floats(0.51, 0.99), st.floats(1.0, 2.0))
def test_the_eso_rates_are_the_laws(xi, a, rho, lam1, th1):
    assert all(
        same(g, w) for g, w in zip(core64.eso_rates(xi, a, rho, lam1, th1), laws.eso_rates(xi, a, rho, lam1, th1))
    )


@settings(max_examples=200, deadline=None)
@given(values, st.floats(1e-4, 0.02), st.floats(0.1, 20.0), st.floats(0.1, 20.0))
def test_the_super_twisting_closed_form_is_the_references(b, h, c1, c2):
    assert all(same(g, w) for g, w in zip(core64.super_twisting(b, h, c1, c2), schemes.super_twisting(b, h, c1, c2)))


def one(value) -> np.ndarray:
    return np.full((1, 1), value)


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from(sorted(PROTOCOLS)), observers(), observers(), st.lists(values, min_size=14, max_size=14),
    st.booleans(), st.floats(0.1, 5.0), st.floats(0.1, 5.0),
)  # fmt: skip
def test_a_protocol_step_is_the_references_bit_for_bit(name, p1, p2, draws, start, eta, k):
    p2 = p2._replace(h=p1.h)
    kind, n_state = PROTOCOLS[name]
    x, v, ex, evc, v_ff, fx = draws[:6]
    state = list(draws[6 : 6 + n_state])
    arrays = tuple(one(s) for s in state)
    out = [one(np.nan) for _ in range(3)]
    obs = {"none": (), "theorem7": (p1,), "theorem11": (p1, p2)}[name]
    record = protocol_record(ProtocolScalars(eta, k, p1.h), obs)
    args = (one(x), one(v), one(ex), one(evc), one(v_ff), one(fx))
    core64.protocol_rows(kind, record, arrays, *args, int(start), out[0], out[1], out[2], 0, 1, 1)
    if name == "none":
        want = reference.none_element(eta, k, x, v, ex, evc, v_ff, fx)
    elif name == "theorem7":
        want = reference.theorem7_element(eta, k, p1.h, p1, state, start, x, v, ex, evc, v_ff, fx)
    else:
        want = reference.theorem11_element(eta, k, p1.h, p1, p2, state, start, x, v, ex, evc, v_ff, fx)
    got = [float(o[0, 0]) for o in out[: len(want)]] + [float(a[0, 0]) for a in arrays]
    assert all(same(g, w) for g, w in zip(got, [*want, *state])), (got, want, state)


@settings(max_examples=200, deadline=None)
@given(values, values, st.floats(1e-5, 0.1), st.floats(0.1, 3.0), st.booleans())
def test_the_leader_velocity_estimator_is_the_references(w, d, step, degree, implicit):
    arr = one(w)
    core64.cao_ren_rows(arr, one(d), step, np.array([degree]), implicit)
    assert same(arr[0, 0], reference.cao_ren_element(w, d, step, degree, implicit))


def test_bad_arguments_are_named_and_change_nothing():
    p = ObserverParams(2.0, 0.6, 1.5, 0.2, 1.1, 5.0, 5.0, 1e-3, 1.0).packed()
    s, a, i, out = (np.zeros((2, 1)) for _ in range(4))
    with pytest.raises(ValueError, match="s_hat"):
        core64.smeso_rows(p, np.zeros((2, 1)), np.zeros((3, 1)), a, i, out)
    with pytest.raises(TypeError, match="y: expected a C-contiguous array of double"):
        core64.smeso_rows(p, [[1.0], [2.0]], s, a, i, out)
    with pytest.raises(TypeError, match="params"):
        core64.smeso_rows(b"short", np.zeros((2, 1)), s, a, i, out)
    with pytest.raises(TypeError, match="y: expected an array of float"):
        p32 = core32.observer_params(2.0, 0.6, 1.5, 0.2, 1.1, 5.0, 5.0, 1e-3, 1.0, 0, 1)
        core32.smeso_rows(p32, np.zeros((2, 1)), s, a, i, out)  # a double array into the float build
    assert not (s.any() or a.any() or i.any())


def observe(core, dtype, p: ObserverParams, d: float, periods: int) -> np.ndarray:
    """The observer pair alone on ``y+ = y + h (d_hat - d)`` (its within-period model), a
    constant disturbance ``d``: the estimates, period by period."""
    y, s, a, i, out = (np.zeros((1, 1), dtype=dtype) for _ in range(5))
    record, est = core.observer_params(*p), np.empty(periods)
    for k in range(periods):
        core.smeso_rows(record, y, s, a, i, out)
        est[k] = out[0, 0]
        y += dtype(p.h) * (out - dtype(d))
    return est


@pytest.mark.parametrize("scheme", sorted(SCHEME_CODES))
def test_the_float_build_estimates_a_constant_disturbance_as_the_double_build_does(scheme):
    p = ObserverParams(2.0, 0.6, 1.5, 0.2, 1.1, 5.0, 5.0, 1e-3, 1.0, SCHEME_CODES[scheme], 10)
    double, single = observe(core64, np.float64, p, 0.7, 20_000), observe(core32, np.float32, p, 0.7, 20_000)
    assert core32.real == "float" and core64.real == "double"
    tail = slice(15_000, None)  # both converged (Lemma 2's time is well under 15 s here)
    assert np.abs(double[tail] - 0.7).max() < (1e-6 if SCHEME_CODES[scheme] == IMPLICIT else 0.5)
    assert np.abs(single[tail] - double[tail]).max() < 1e-3 + 0.1 * np.abs(double[tail] - 0.7).max()


def test_a_controller_process_imports_no_numba():
    code = (
        "import sys\n"
        "import smdob.cli.entry, smdob.nodes.controller\n"
        "from smdob.follower import Follower\n"
        "from smdob.scenario import load\n"
        f"sc = load({str(PAPER)!r})\n"
        "f = Follower(sc, 'run', 1)\n"
        "sys.exit(sorted(m for m in sys.modules if m.split('.')[0] in ('numba', 'llvmlite')) or 0)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


def float_ulps(got: np.ndarray, exact: np.ndarray) -> np.ndarray:
    """|got - exact| in units of the float spacing at the exact value."""
    spacing = np.spacing(np.abs(exact).astype(np.float32)).astype(np.float64)
    return np.abs(got.astype(np.float64) - exact) / spacing


@pytest.mark.parametrize("which, name", [(0, "exp"), (1, "log")])
def test_the_float_builds_own_exp_and_log_are_within_one_ulp_over_a_sweep_of_every_float(which, name):
    bits = np.arange(0, 2**32, 997, dtype=np.uint64).astype(np.uint32)  # every exponent, spread mantissas
    x = bits.view(np.float32)
    x = x[np.isfinite(x) & ((x > 0) if name == "log" else ((x > -87.0) & (x < 88.7)))]
    out = np.empty_like(x)
    core32.elementary(which, x, out)
    exact = getattr(np, name)(x.astype(np.float64))
    normal = np.abs(exact) >= np.finfo(np.float32).tiny  # a subnormal result has absolute spacing
    assert float_ulps(out[normal], exact[normal]).max() < 1.0
    assert np.abs(out[~normal].astype(np.float64) - exact[~normal]).max(initial=0.0) <= 2.0**-149


def test_the_float_builds_own_exp_and_log_take_the_ieee_edge_cases_as_libm_does():
    x = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, -1e30, 89.0, -104.0], dtype=np.float32)
    with np.errstate(all="ignore"):
        for which, name in ((0, "exp"), (1, "log")):
            out = np.empty_like(x)
            core32.elementary(which, x, out)
            np.testing.assert_array_equal(out, getattr(np, name)(x))
