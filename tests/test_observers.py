"""Observer bounds: the SMDOB alone against Lemma 2, the ESO's accuracy order, the laws themselves.

Both bounds come from the homogeneity of the continuous laws (Levant 2005, "Homogeneity
approach to high-order sliding mode design", Automatica 41): sampled with step h, a
homogeneous finite-time observer of negative degree keeps each state within
``mu * h**(weight / -degree)`` of the ideal one after its convergence time.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import EsoParams, FiniteTimeESO, SlidingModeDO, SmdobParams, Smeso, laws

finite = st.floats(min_value=-50, max_value=50, allow_nan=False, allow_infinity=False)


# ---------------------------------------------------------------- the laws, element by element
@settings(deadline=None)
@given(finite, st.floats(min_value=0.05, max_value=2.0))
def test_sig_is_signed_power(e, p):
    expected = np.sign(e) * np.abs(e) ** p
    assert laws.sig(e, p) == pytest.approx(expected, rel=1e-15, abs=0)
    assert laws.sig(e, p) == pytest.approx(expected, rel=1e-15, abs=0)


def test_sig_of_zero_is_zero_and_nan_propagates():
    assert laws.sig(0.0, 0.2) == 0.0
    assert laws.sig_half(0.0) == 0.0
    assert laws.sgn(0.0) == 0.0
    assert math.isnan(laws.sig(float("nan"), 0.6))
    assert math.isnan(laws.sgn(float("nan")))


@settings(deadline=None)
@given(
    st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False).filter(lambda e: abs(e) > 1e-200),
    st.floats(min_value=0.51, max_value=0.99),
)
def test_eso_rates_share_a_logarithm_and_keep_sigs_value(xi, lam):
    """eq. (12)'s rates through one logarithm and Remark 5's exponent relations, against the
    four powers written with :func:`laws.sig`: within a few ulps of each term, at every scale."""
    rho, a_hat = 2.0, 0.3
    lam1, th1, lam2, th2 = EsoParams(rho, lam).exponents
    ds, da = laws.eso_rates(xi, a_hat, rho, lam1, th1)
    terms_s = (laws.sig(xi, lam1), laws.sig(xi, th1))
    terms_a = (laws.sig(xi, lam2), laws.sig(xi, th2))
    # exp(p lg) carries lg's rounding times p: relative error ~ p |log xi| eps per power, and
    # the division adds lam1's share again: (2 lam1 + th1) < 4 of them, plus a few roundings
    tol = (8.0 + 4.0 * abs(math.log(abs(xi)))) * 2.0**-52
    assert abs(ds - (a_hat + rho * sum(terms_s))) <= tol * (abs(a_hat) + rho * sum(map(abs, terms_s)))
    assert abs(da - rho * rho * sum(terms_a)) <= tol * rho * rho * sum(map(abs, terms_a))


def test_eso_rates_at_zero_infinity_and_nan():
    assert laws.eso_rates(0.0, 0.3, 2.0, 0.6, 1 / 0.6) == (0.3, 0.0)
    assert laws.eso_rates(math.inf, 0.3, 2.0, 0.6, 1 / 0.6) == (math.inf, math.inf)  # as sig's powers give
    assert laws.eso_rates(-math.inf, 0.3, 2.0, 0.6, 1 / 0.6) == (-math.inf, -math.inf)
    assert all(math.isnan(r) for r in laws.eso_rates(float("nan"), 0.3, 2.0, 0.6, 1 / 0.6))


def _eso12_numpy(y, s_hat, a_hat, rho, lam):
    """eq. (12) with Remark 5's exponents, written out with numpy, explicit Euler, h = 1e-3."""
    h = 1e-3
    xi = y - s_hat
    sg = lambda e, p: np.sign(e) * np.abs(e) ** p  # noqa: E731
    ds = a_hat + rho * (sg(xi, lam) + sg(xi, 1 / lam))
    da = rho**2 * (sg(xi, 2 * lam - 1) + sg(xi, 1 / lam + lam - 1))
    return s_hat + h * ds, a_hat + h * da


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 2**32 - 1), st.floats(1.1, 5.0), st.floats(0.51, 0.99), st.floats(0.1, 10.0), st.floats(0.1, 10.0)
)
def test_smeso_kernel_matches_eqs_12_13_written_in_numpy(seed, rho, lam, c1, c2):
    rng = np.random.default_rng(seed)
    obs = Smeso(EsoParams(rho, lam), SmdobParams(c1, c2), 1000.0, (5, 2))
    s_hat, a_hat, integral = np.zeros((5, 2)), np.zeros((5, 2)), np.zeros((5, 2))
    for _ in range(20):
        y = rng.normal(size=(5, 2))
        sbar = y + a_hat
        expected = -a_hat - c1 * np.sign(sbar) * np.sqrt(np.abs(sbar)) - c2 * integral  # (13)
        got = obs.step(y)
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
        integral = integral + 1e-3 * np.sign(sbar)
        s_hat, a_hat = _eso12_numpy(y, s_hat, a_hat, rho, lam)
        np.testing.assert_allclose(obs.eso.s_hat, s_hat, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(obs.eso.a_hat, a_hat, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------- the SMDOB alone, Lemma 2
def _sta_tail_error(h, c1, c2, amp, omega, phase, t_conv, t_tail):
    """Max |d_hat - d| over [t_conv, t_conv + t_tail] for the SMDOB alone (a_hat = 0).

    The observer closes its loop through the auxiliary state of eq. (22):
    ``sx' = d_hat - d``, integrated exactly over each period (d_hat held, d analytic).
    """
    obs = SlidingModeDO(SmdobParams(c1, c2), 1.0 / h, (1, 1))
    n_conv, n_tail = int(round(t_conv / h)), int(round(t_tail / h))
    # d and its antiderivative at every tick, evaluated at once (per tick they cost 3x the step)
    ts = np.arange(n_conv + n_tail + 1) * h
    wt = omega[:, None] * ts + phase[:, None]
    d = (amp[:, None] * np.sin(wt)).sum(axis=0)
    big_d = (-amp[:, None] / omega[:, None] * np.cos(wt)).sum(axis=0)  # antiderivative
    sx, worst = np.zeros((1, 1)), 0.0
    for k in range(n_conv + n_tail):
        d_hat = obs.step(sx)[0, 0]
        if k >= n_conv:
            worst = max(worst, abs(d_hat - d[k]))
        sx[0, 0] += h * d_hat - (big_d[k + 1] - big_d[k])
    return worst


@settings(max_examples=12, deadline=None)
@given(
    st.lists(st.tuples(st.floats(0.3, 2.0), st.floats(0.2, 3.0), st.floats(0.0, 6.28)), min_size=1, max_size=3),
    st.floats(1.0, 3.0),
    st.floats(1.2, 3.0),
)
def test_smdob_alone_error_within_lemma2_discrete_bound(terms, g1, g2):
    """After Lemma 2's convergence time, ``|d_hat - d| <= (c2 + C + c1 sqrt(c2 + C)) h``.

    C bounds |d'|.  The gains meet Lemma 2 (c1 >= 1.5 sqrt(C), c2 >= 1.1 C).  The bound:
    once converged, the sliding variable stays O(h**2), within one period's worth of
    the integrator and the disturbance, ``(c2 + C) h**2``; the error is then at most
    one period's change of the integral term and of d, ``(c2 + C) h``, plus the
    square-root term at that sliding variable, ``c1 sqrt(c2 + C) h``.  It is linear in h.
    """
    amp, omega, phase = (np.array(v) for v in zip(*terms))
    c_rate = float(np.sum(amp * omega))
    c1, c2 = 1.5 * math.sqrt(c_rate) * g1, 1.1 * c_rate * g2
    d0 = abs(float(np.sum(amp * np.sin(phase))))
    t_conv = 7.6 * (d0 + 1.0) / (c2 - c_rate)  # (6) with the initial error |d(0)| + 1
    bound_unit = c2 + c_rate + c1 * math.sqrt(c2 + c_rate)
    errors = {}
    for h in (4e-3, 1e-3):
        errors[h] = _sta_tail_error(h, c1, c2, amp, omega, phase, t_conv, 4.0)
        assert errors[h] <= bound_unit * h, (h, errors[h], bound_unit * h)
    assert errors[1e-3] < errors[4e-3] / 2.5  # shrinks with h, about linearly


# ---------------------------------------------------------------- the ESO's accuracy order
def _eso_tail_error(h, rho, lam, y0, slope, t_end=12.0, t_tail=4.0):
    eso = FiniteTimeESO(EsoParams(rho, lam), 1.0 / h, (1, 1))
    n, n_tail = int(round(t_end / h)), int(round(t_tail / h))
    worst = 0.0
    for k in range(n):
        eso.step(np.array([[y0 + slope * k * h]]))
        if k >= n - n_tail:
            worst = max(worst, abs(eso.a_hat[0, 0] - slope))
    return worst


@settings(max_examples=10, deadline=None)
@given(st.floats(1.5, 4.0), st.floats(0.55, 0.70), st.floats(-2.0, 2.0), st.floats(-2.0, 2.0))
def test_eso_derivative_error_shrinks_with_h_at_the_homogeneity_order(rho, lam, y0, slope):
    """On a ramp the ESO's derivative error after convergence is ``mu h**(lam1 / (1 - lam1))``.

    eq. (12)'s low-order terms are homogeneous of degree ``lam1 - 1`` with weights 1
    (xi) and ``lam1`` (a_hat error); sampled with step h the a_hat error is of order
    ``h**(lam1 / (1 - lam1))`` (Levant 2005).  For Table 1's lam1 = 0.6 that is h**1.5.
    The result is a bound ``mu h**p`` with one constant mu for all h, not an
    equality: the sampled system has a family of limit cycles (each one scaled from
    another by the homogeneity) and which one a run settles on depends on where it
    started; with a constant input (slope 0) the fine and the coarse run can settle
    on cycles 1.4 times apart in mu.  The test takes mu from the coarse run and asks
    the fine run to stay within twice that mu at its h.  On a ramp the order comes
    out within 1 % (next test).
    """
    p = lam / (1 - lam)
    e_coarse = _eso_tail_error(4e-3, rho, lam, y0, slope)
    e_fine = _eso_tail_error(1e-3, rho, lam, y0, slope)
    assert e_fine < 1e-2
    assert e_fine <= 2.0 * e_coarse * 4.0 ** (-p)


def test_eso_order_is_sharp_on_a_ramp():
    """For Table 1's lam1 = 0.6 the measured order is 1.5 to within 2 %."""
    order = math.log(_eso_tail_error(4e-3, 2.0, 0.6, 0.3, 1.0) / _eso_tail_error(1e-3, 2.0, 0.6, 0.3, 1.0))
    assert order / math.log(4.0) == pytest.approx(1.5, rel=0.02)


def test_eso_paper_sign_of_eq24_diverges_and_the_corrected_sign_converges():
    """eq. (24) as printed (``xi = s_hat - s``) is positive feedback (docs/paper.md section 3)."""
    good = FiniteTimeESO(EsoParams(2.0, 0.6), 1000.0, (1, 1), sign="corrected")
    bad = FiniteTimeESO(EsoParams(2.0, 0.6), 1000.0, (1, 1), sign="paper")
    y = np.array([[0.5]])
    for _ in range(5000):
        good.step(y)
        bad.step(y)
    assert abs(good.s_hat[0, 0] - 0.5) < 1e-3 and abs(good.a_hat[0, 0]) < 1e-2
    assert not abs(bad.s_hat[0, 0] - 0.5) < 1.0  # far away, or NaN


# ---------------------------------------------------------------- parameter rules
@pytest.mark.parametrize(
    "rho, lam, needle",
    [
        (1.0, 0.6, "rho1"),
        (0.5, 0.6, "rho1"),
        (float("nan"), 0.6, "rho1"),
        (2.0, 0.5, "lam1"),
        (2.0, 1.0, "lam1"),
        (2.0, float("nan"), "lam1"),
        (2.0, float("inf"), "lam1"),
    ],
)
def test_remark5_rules_are_enforced(rho, lam, needle):
    with pytest.raises(ValueError, match=needle):
        EsoParams(rho, lam)


def test_remark5_exponents():
    lam1, th1, lam2, th2 = EsoParams(2.0, 0.6).exponents
    assert (lam1, lam2) == pytest.approx((0.6, 0.2))
    assert (th1, th2) == pytest.approx((1 / 0.6, 1 / 0.6 - 0.4))  # Table 1 prints 1.67, 1.27


def test_lemma2_warning_gives_the_numbers():
    from controller import Lemma2Warning

    with pytest.warns(Lemma2Warning, match=r"rho2 = 5 < 1.5 sqrt\(C\) = 15 for C = 100"):
        SmdobParams(5.0, 500.0, ("rho2", "rho3"), rate_bound=100.0)
    with pytest.warns(Lemma2Warning, match=r"rho3 = 5 < 1.1 C = 110"):
        SmdobParams(50.0, 5.0, ("rho2", "rho3"), rate_bound=100.0)


def test_shape_mismatch_is_refused():
    obs = Smeso(EsoParams(2.0, 0.6), SmdobParams(5.0, 5.0), 1000.0, (4, 1))
    with pytest.raises(ValueError, match="expected shape"):
        obs.step(np.zeros((3, 1)))
