"""The observers' implicit scheme (docs/paper.md section 7): the equations it solves, and
the bounds those give, as properties over gains, step sizes and disturbances.

The loop the observer pair closes is the one of eqs. (22)-(26) or (32): the measured
``y`` moves as ``y' = d_hat - d`` (the auxiliary state integrates the held ``d_hat``, the
plant subtracts ``d``), so one period takes ``y+ = y + h (d_hat - mean of d over the
period)``.  The gains are drawn within Lemma 2's rule ``c1 >= 1.5 sqrt(C)``, ``c2 >= 1.1 C``
(here ``c1 >= 1.5 sqrt(c2 / 1.1)``, the rule for the largest ``C`` that ``c2`` covers):
outside it the continuous observer itself need not converge (with ``c1 = 0.5, c2 = 10``
neither the implicit step nor 40 explicit substeps a period do).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from controller import (
    EsoParams,
    FiniteTimeESO,
    LeaderVelocityEstimator,
    LeaderVelocityParams,
    SmdobParams,
    Smeso,
    binding,
    laws,
    schemes,
)
from controller.observers import observer_params

rhos = st.floats(1.05, 5.0)
lams = st.floats(0.51, 0.99)
c2s = st.floats(0.5, 10.0)
margins = st.floats(1.0, 3.0)  # c1 = margin * 1.5 sqrt(c2 / 1.1)


def gains(rho, lam, c2, margin):
    return EsoParams(rho, lam), SmdobParams(margin * 1.5 * math.sqrt(c2 / 1.1), c2)


def observer_loop(scheme, eso, smdob, h, seconds, mean_over, at):
    """The pair's loop for ``seconds``: returns ``d_hat`` at each tick, ``d`` at each tick
    and the mean of ``d`` over the period before each tick (0 before the first)."""
    obs = Smeso(eso, smdob, 1.0 / h, (1, 1), scheme)
    n = round(seconds / h)
    y = np.zeros((1, 1))
    d_hat, d_now, d_before = np.empty(n), np.empty(n), np.zeros(n)
    for k in range(n):
        t = k * h
        d_hat[k] = obs.step(y)[0, 0]
        d_now[k] = at(t)
        mean = mean_over(t, h)
        if k + 1 < n:
            d_before[k + 1] = mean
        y[0, 0] += h * (d_hat[k] - mean)
    return d_hat, d_now, d_before


def constant_error(scheme, eso, smdob, h, value, seconds=150.0):
    """Largest ``|d_hat - d|`` over the second half of a run on the constant ``value``,
    and the largest change of ``d_hat`` from one tick to the next there."""
    d_hat, d, _ = observer_loop(scheme, eso, smdob, h, seconds, lambda t, h: value, lambda t: value)
    tail = d_hat[len(d_hat) // 2 :]
    return float(np.max(np.abs(tail - value))), float(np.max(np.abs(np.diff(tail))))


# ------------------------------------------------------------------ the equations solved
def invert(phi, target: float) -> float:
    """The ``xi`` with ``phi(xi) = target`` for an increasing odd ``phi``, by bisection:
    the checks below compare ``xi``, where the fractional powers' slopes do not amplify
    the rounding of a reconstructed argument (``sig(xi, 0.06)`` has slope 1e8 at 1e-10)."""
    lo, hi = -1.0, 1.0
    while phi(lo) > target:
        lo *= 2.0
    while phi(hi) < target:
        hi *= 2.0
    for _ in range(2000):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        lo, hi = (mid, hi) if phi(mid) < target else (lo, mid)
    return 0.5 * (lo + hi)


@settings(max_examples=200, deadline=None)
@given(
    rhos,
    lams,
    c2s,
    margins,
    st.floats(-3.0, 0.0).map(lambda e: 10.0**e),
    st.tuples(*[st.floats(-3.0, 3.0)] * 4),
)
def test_the_implicit_pair_solves_backward_euler_with_the_sign_set_valued(rho, lam, c2, margin, h, state):
    """The returned new step satisfies eqs. (12) and (13) with every term at the new step,
    ``y+ = y + h d_hat+``, and ``(I+ - I) / h`` in ``Sign(sbar+)``."""
    eso, smdob = gains(rho, lam, c2, margin)
    p = observer_params(eso, smdob, h, "corrected", "implicit")
    y, s, a, integral = state
    d_new, s_new, a_new, i_new = schemes.smeso_implicit(y, s, a, integral, p)
    sig = laws.sig
    y_new = y + h * d_new
    xi = y_new - s_new
    scale = 1.0 + max(abs(v) for v in (y, s, a, integral, d_new, s_new, a_new, i_new))
    tol = 1e-11 * scale / min(h, 1.0)

    def phi1(e):
        return p.rho * (sig(e, p.lam1) + sig(e, p.th1))

    def phi2(e):
        return p.rho**2 * (sig(e, p.lam2) + sig(e, p.th2))

    assert abs(invert(phi2, (a_new - a) / h) - xi) <= tol  # (12), second line, at the new step
    assert abs(invert(phi1, (s_new - s) / h - a_new) - xi) <= tol  # (12), first line, at the new step
    sbar = y_new + a_new  # (13)
    nu = (i_new - integral) / h
    assert abs(nu) <= 1.0 + 1e-9
    if abs(sbar) > 1e-9 * scale:
        assert nu == pytest.approx(math.copysign(1.0, sbar), abs=1e-9)
    # sig(sbar, 1/2) has an unbounded slope at 0: a rounding of sbar costs sqrt of it
    d_tol = tol + p.c1 * math.sqrt(8.0 * 2.0**-52 * scale)
    assert abs(d_new - (-a_new - p.c1 * schemes.sig_half(sbar) - p.c2 * i_new)) <= d_tol  # (13)


@settings(max_examples=300, deadline=None)
@given(rhos, st.floats(0.5001, 0.99), st.floats(-120.0, 3.0), st.booleans())
def test_eso_terms_keep_the_powers_value(rho, lam, log10_u, negative):
    """The ESO terms in ``u`` through one logarithm and Remark 5's relations, against the
    powers themselves, from ``u`` near 0 to ``u`` of 1000, wherever every power is a normal
    double (the next test takes the ones that are not)."""
    p = observer_params(EsoParams(rho, lam), None, 1e-3, "corrected", "implicit")
    q = 1.0 / p.lam2
    e1, e2, e3 = p.lam1 * q, p.th1 * q, p.th2 * q
    assume(max(e1, e2, e3, q) * abs(log10_u) < 300.0)  # every power a normal double
    u = (-1.0 if negative else 1.0) * 10.0**log10_u
    xi, f1, f2, _, _, _ = schemes.eso_terms(u, p)
    sig = laws.sig
    want = (sig(u, q), p.rho * (sig(u, e1) + sig(u, e2)), p.rho**2 * (u + sig(u, e3)))  # (12) in u
    # exp(e lg) carries lg's rounding times e (the exponents in u reach ~1 / lam2 of 50)
    tol = (8.0 + 4.0 * q * abs(math.log(abs(u)))) * 2.0**-52
    for got, w in zip((xi, f1, f2, schemes.sig_exp(u, q)), (*want, want[0])):
        assert abs(got - w) <= tol * abs(w) + 1e-300


@pytest.mark.parametrize("u", [1e-13, -1e-13, 1e13])
def test_eso_terms_where_the_shared_ratio_leaves_the_doubles(u):
    """lam = 0.51 puts ``|u|**(e1 - 1)`` at ``|u|**24.5``: 0 or inf here.  The terms then come
    from the powers themselves, as the four ``pow`` would give them (not 0 / 0)."""
    p = observer_params(EsoParams(2.0, 0.51), None, 1e-3, "corrected", "implicit")
    xi, f1, f2, _, _, _ = schemes.eso_terms(u, p)
    if abs(u) < 1.0:  # every power of |u| beyond the first underflows to 0
        assert (xi, f1, f2) == (0.0, 0.0, 4.0 * u)
    else:
        assert xi == f1 == f2 == math.inf


@settings(max_examples=100, deadline=None)
@given(rhos, lams, st.floats(-3.0, 0.0).map(lambda e: 10.0**e), st.tuples(*[st.floats(-3.0, 3.0)] * 3))
def test_the_implicit_eso_alone_solves_backward_euler_on_its_new_sample(rho, lam, h, state):
    p = observer_params(EsoParams(rho, lam), None, h, "corrected", "implicit")
    y, s, a = state
    s_new, a_new = schemes.eso_implicit(y, s, a, p)
    sig, xi = laws.sig, y - s_new
    tol = 1e-11 * (1.0 + max(abs(v) for v in (y, s, a, s_new, a_new))) / min(h, 1.0)
    xi2 = invert(lambda e: p.rho**2 * (sig(e, p.lam2) + sig(e, p.th2)), (a_new - a) / h)
    xi1 = invert(lambda e: p.rho * (sig(e, p.lam1) + sig(e, p.th1)), (s_new - s) / h - a_new)
    assert abs(xi2 - xi) <= tol and abs(xi1 - xi) <= tol  # (12), both lines at the new step


# ------------------------------------------------------------------ the bounds they give
@settings(max_examples=25, deadline=None)
@given(rhos, lams, c2s, margins, st.floats(-2.0, 0.0).map(lambda e: 10.0**e), st.floats(-5.0, 5.0))
def test_a_constant_disturbance_is_reached_to_1e_9_and_held_with_no_limit_cycle_at_any_step(
    rho, lam, c2, margin, h, value
):
    eso, smdob = gains(rho, lam, c2, margin)
    error, wobble = constant_error("implicit", eso, smdob, h, value)
    assert error <= 1e-9, f"|d_hat - d| = {error:.3g} over the second half"
    assert wobble <= 1e-9, f"d_hat still moves by {wobble:.3g} a tick: a limit cycle"


def test_the_constant_disturbance_property_fails_with_the_explicit_update():
    """The property above, with the explicit update in place of the implicit solve, at the
    paper's gains and 100 Hz: the limit cycle stays, six orders above the bound."""
    eso, smdob = EsoParams(2.0, 0.6), SmdobParams(5.0, 5.0)
    error, wobble = constant_error("euler", eso, smdob, 0.01, 1.3)
    assert error > 1e-3 and wobble > 1e-3


@settings(max_examples=12, deadline=None)
@given(
    rhos,
    lams,
    c2s,
    margins,
    st.floats(0.1, 3.0),  # omega
    st.floats(0.1, 0.9),  # share of Lemma 2's largest C taken by the disturbance's rate
    st.floats(0.0, 2 * math.pi),
    st.floats(-2.0, -1.3).map(lambda e: 10.0**e),
)
def test_a_smooth_disturbance_is_estimated_to_first_order_in_h(rho, lam, c2, margin, omega, share, phase, h):
    """``d = A sin(omega t + phase)`` with ``C = A omega`` within Lemma 2: once converged the
    estimate is the mean of ``d`` over the period before the tick, to 1e-9, so that
    ``|d_hat - d| <= C h / 2 + L h^2 / 6`` (Taylor, ``L = A omega^2``): order 1 in ``h``,
    measured at ``h`` and ``h / 4``."""
    eso, smdob = gains(rho, lam, c2, margin)
    rate_bound = share * min(smdob.c2 / 1.1, (smdob.c1 / 1.5) ** 2)  # Lemma 2's C
    amp = rate_bound / omega

    def at(t):
        return amp * math.sin(omega * t + phase)

    def mean_over(t, h):
        return amp * (math.cos(omega * t + phase) - math.cos(omega * (t + h) + phase)) / (omega * h)

    worst = []
    for step in (h, h / 4):
        d_hat, d, d_before = observer_loop("implicit", eso, smdob, step, 60.0, mean_over, at)
        tail = slice(round(40.0 / step), None)
        lag = np.max(np.abs(d_hat[tail] - d_before[tail]))
        assert lag <= 1e-9 * (1.0 + amp), f"h = {step:.4g}: d_hat is {lag:.3g} from the last period's mean"
        err = float(np.max(np.abs(d_hat[tail] - d[tail])))
        assert err <= rate_bound * step / 2 + amp * omega**2 * step**2 / 6 + 1e-9
        worst.append(err)
    assert math.log(worst[0] / worst[1]) / math.log(4.0) >= 0.95  # order in h


@settings(max_examples=15, deadline=None)
@given(st.floats(2.0, 5.0), lams, c2s, margins, st.floats(0.5, 1.0), st.floats(0.5, 5.0), st.sampled_from([-1, 1]))
def test_the_implicit_step_converges_where_explicit_euler_diverges(rho, lam, c2, margin, h, size, sign):
    """At ``h >= 0.5`` and ``rho >= 2`` explicit Euler's ESO gain ``h rho**2`` is at or past
    its stability limit: it does not reach the disturbance (it diverges, or, near ``rho = 2``
    and ``lam`` near 0.8, its error settles into an oscillation 63-950 wide: hypothesis
    found ``rho = 2, lam = 0.875, h = 0.5`` at 751, under the 1e3 "diverged" this asked
    for before); the implicit step reaches it as it does at any step."""
    value = sign * size  # zero would be the trivial fixed point, which nothing leaves
    eso, smdob = gains(rho, lam, c2, margin)
    with np.errstate(all="ignore"):
        explicit, _ = constant_error("euler", eso, smdob, h, value, seconds=60.0)
    assert not explicit < 10.0, f"explicit Euler came within 10 of it at h = {h:.3g} ({explicit:.3g})"
    implicit, _ = constant_error("implicit", eso, smdob, h, value)
    assert implicit <= 1e-9


# ------------------------------------------------------------------ the rest of the scheme
@settings(max_examples=20, deadline=None)
@given(rhos, lams, st.floats(-2.0, 0.0).map(lambda e: 10.0**e), st.floats(-5.0, 5.0))
def test_the_implicit_eso_alone_lands_on_a_constant_signal(rho, lam, h, value):
    eso = FiniteTimeESO(EsoParams(rho, lam), 1.0 / h, (1, 1), "implicit")
    y = np.full((1, 1), value)
    for _ in range(round(60.0 / h)):
        s_hat, a_hat = eso.step(y)
    assert abs(s_hat[0, 0] - value) <= 1e-9 and abs(a_hat[0, 0]) <= 1e-9


@settings(max_examples=30, deadline=None)
@given(st.floats(0.1, 2.0), st.floats(0.5, 5.0), st.floats(-3.0, 0.0).map(lambda e: 10.0**e), st.floats(-3, 3))
def test_the_implicit_leader_velocity_step_lands_on_v0_and_stays(degree, beta, h, gap):
    """A pinned follower alone (``d = degree (w - v0)``): within ``degree h beta`` of v0 the
    implicit step lands on it exactly; explicit Euler steps across it every period."""
    lve = LeaderVelocityEstimator(LeaderVelocityParams(beta=beta), 1.0 / h, (1, 1), "implicit", [degree])
    v0 = 0.7
    lve.start(np.full((1, 1), v0 + gap))
    steps = math.ceil(abs(gap) / (h * beta)) + 2
    for _ in range(steps):
        w = lve.step(degree * (lve.w - v0)).copy()
    assert abs(w[0, 0] - v0) <= 1e-12 * (1 + abs(gap))
    assert abs(lve.step(degree * (lve.w - v0))[0, 0] - v0) <= 1e-12 * (1 + abs(gap))


def test_the_schemes_are_named_by_their_codes_in_the_core():
    assert binding.SCHEME_CODES == {"euler": binding.EULER, "substeps": binding.SUBSTEPS, "implicit": binding.IMPLICIT}
    with pytest.raises(ValueError, match="eso_sign 'corrected'"):
        Smeso(EsoParams(2.0, 0.6), SmdobParams(5.0, 5.0), 100.0, (1, 1), "implicit", "paper")
    with pytest.raises(ValueError, match="observer_substeps"):
        Smeso(EsoParams(2.0, 0.6), SmdobParams(5.0, 5.0), 100.0, (1, 1), "substeps", "corrected", 0)
    with pytest.raises(ValueError, match="degree"):
        LeaderVelocityEstimator(LeaderVelocityParams(), 100.0, (2, 1), "implicit")


def test_observer_params_refuse_exponents_other_than_remark_5s():
    """The core takes ``lam2`` and ``th2`` from ``lam1`` and ``th1`` through Remark 5's
    relations, so a record whose exponents break them is refused where it is built."""

    class Bent:
        rho, exponents = 2.0, (0.6, 1 / 0.6, 0.3, 1 / 0.6 + 0.6 - 1)  # lam2 should be 0.2

    with pytest.raises(ValueError, match="not Remark 5's"):
        observer_params(Bent(), None, 1e-3, "corrected", "euler")
    observer_params(EsoParams(2.0, 0.6), None, 1e-3, "corrected", "euler")  # the real ones pass


def test_a_root_whose_terms_dwarf_xi_is_found_in_a_few_evaluations():
    """A solve recorded from the paper scenario (the unmatched pair's gains, 1 kHz) whose
    constant terms are as large as its start, where Newton's steps can wander in the
    residual's rounding (52 evaluations with a stop on the step alone).  It stops once ``G``
    is zero to that rounding,
    which, with ``G' >= 1`` in ``xi``, puts ``xi`` within that bound of the root."""
    p = observer_params(EsoParams(2.0, 0.8), SmdobParams(9.0, 10.0), 1e-3, "corrected", "implicit")
    xi_start, k_b, k_s = -0.00010273478625500918, 3.856525672884506e-06, 0.00010273478625500918
    u, evaluations, xi, f1, f2 = schemes._root(xi_start, 1, k_b, k_s, p)
    assert evaluations <= 8
    assert xi_start < xi < 0.0  # within the bracket
    residual, size = schemes._residual(u, 1, k_b, k_s, p)[::6]
    assert abs(residual) <= 4 * 2.0**-52 * size
    assert size <= 2.0 * (abs(k_s) + abs(k_b) + abs(xi_start))  # the bound is of the inputs' size


def _terms_residual(xi, f1, f2, mode, k_b, k_s, p):
    """``|G|`` of :func:`controller.schemes._residual` at the returned terms, over its size."""
    h = p.h
    if mode == 2:
        g, size = xi + h * f1 + h * h * f2 + k_s, abs(xi) + h * abs(f1) + h * h * abs(f2) + abs(k_s)
        return abs(g) / size if size else 0.0
    b = (h - h * h) * f2 + k_b
    sigma, _, slope = schemes.super_twisting(b, h, p.c1, p.c2)
    g = xi + h * f1 + (h + h * h) * f2 + k_s - sigma
    size = abs(xi) + h * abs(f1) + (h + h * h) * abs(f2) + abs(k_s) + abs(sigma) + slope * abs(b)
    return abs(g) / size if size else 0.0


@settings(max_examples=400, deadline=None)
@given(rhos, lams, c2s, margins, st.floats(-4.0, -1.0).map(lambda e: 10.0**e), st.tuples(*[st.floats(-2.0, 2.0)] * 4))
def test_a_newton_step_taken_without_evaluating_after_it_solves_as_well(rho, lam, c2, margin, h, state):
    """The solve takes a Newton step smaller than 2**-26 of its iterate as the root, with its
    terms from their first-order Taylor step: the same iterates as evaluating after it, so
    never more evaluations, and the terms solve ``G = 0`` to the same rounding (docs/paper.md
    section 7.1).  The inputs are those :func:`~controller.schemes.smeso_implicit` and
    :func:`~controller.schemes.eso_implicit` build from a state."""
    eso, smdob = gains(rho, lam, c2, margin)
    p = observer_params(eso, smdob, h, "corrected", "implicit")
    y, s, a, integral = state
    k_b = y + (1.0 - h) * a - h * p.c2 * integral
    k_s = s + (1.0 + h) * a
    cases = [
        (schemes.super_twisting(k_b, h, p.c1, p.c2)[0] - k_s, 1, k_b, k_s),  # the pair, smeso_implicit
        (y - s - h * a, 2, 0.0, s + h * a - y),  # the ESO alone, eso_implicit
    ]
    for xi_start, mode, kb, ks in cases:
        u_taken, n_taken, *taken = schemes._root(xi_start, mode, kb, ks, p, True)
        u_full, n_full, *full = schemes._root(xi_start, mode, kb, ks, p, False)
        assert n_taken <= n_full
        bound = max(16 * 2.0**-52, 2.0 * _terms_residual(*full, mode, kb, ks, p))
        assert _terms_residual(*taken, mode, kb, ks, p) <= bound
        # each term is the full solve's, moved by its slope over the two roots' distance, and
        # within the rounding of its powers (exp of a logarithm: about |log u| ulps)
        r = schemes._residual(u_full, mode, kb, ks, p)
        slopes = (r[3], r[7], r[8])  # dxi/du, df1/du, df2/du
        gap = abs(u_taken - u_full)
        for got, want, slope in zip(taken, full, slopes):
            rounding = 64 * 2.0**-52 * (1.0 + abs(math.log(abs(u_full)))) * abs(want) if u_full else 0.0
            assert abs(got - want) <= 2.0 * abs(slope) * gap + rounding + 1e-300


def test_solves_of_the_paper_scenarios_gains_take_fewer_evaluations_with_the_step_taken():
    """With the paper scenario's gains at 1 kHz, taking the last small Newton step saves the
    evaluation after it in most solves (the recorded solve above, and states of its size)."""
    p = observer_params(EsoParams(2.0, 0.8), SmdobParams(9.0, 10.0), 1e-3, "corrected", "implicit")
    rng = np.random.default_rng(5)
    starts = [(-0.00010273478625500918, 3.856525672884506e-06, 0.00010273478625500918)]
    for y, s, a, integral in rng.normal(scale=[0.05, 0.05, 0.5, 0.2], size=(200, 4)):
        k_b, k_s = y + (1.0 - p.h) * a - p.h * p.c2 * integral, s + (1.0 + p.h) * a  # as smeso_implicit
        starts.append((schemes.super_twisting(k_b, p.h, p.c1, p.c2)[0] - k_s, k_b, k_s))
    full = np.array([schemes._root(x, 1, kb, ks, p, False)[1] for x, kb, ks in starts])
    taken = np.array([schemes._root(x, 1, kb, ks, p, True)[1] for x, kb, ks in starts])
    assert (taken <= full).all()
    assert (taken < full).mean() > 0.5
