"""The observers under bounded measurement noise (issue 33): the project's empirical bound.

With the measurement corrupted by noise bounded by ``eps`` (uniform on [-eps, eps], the
sensor model's draws, :func:`plant_sim.hardware.unit_noise`), after the noise-free
convergence time each observer's estimation error exceeds its noise-free value by at
most ``c * eps**q``:

- the ESO of eq. (12) alone, its derivative estimate ``a_hat`` on a ramp: ``q = 0.4``,
  ``c = 2``;
- the SMDOB of eq. (13) alone (Lemma 2's super-twisting observer), its ``d_hat`` with the
  noise on its input: ``q = 0.5``, ``c = 10``.

Not a theorem of the paper (whose observers read exact states): measured here over drawn
gains (Table 1's neighbourhood), rates 200 Hz - 2 kHz, both schemes and eps in
[1e-5, 1e-1]; the fitted exponents are 0.43 and 0.51, and the largest ratios
``(error - error0) / eps**q`` found in 270 draws are 1.43 and 8.2 (docs/paper.md,
"Measurement noise").
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import EsoParams, FiniteTimeESO, SlidingModeDO, SmdobParams
from plant_sim.hardware import unit_noise

ESO_BOUND = (2.0, 0.4)  # (c, q)
SMDOB_BOUND = (10.0, 0.5)
T_END, T_TAIL = 10.0, 4.0  # the tail [6 s, 10 s] lies past both observers' noise-free convergence


def _noise(eps: float, n: int, seed: int, signal: str) -> np.ndarray:
    return eps * unit_noise("uniform", seed, signal, np.arange(n, dtype=np.int64), 1, 1)[:, 0, 0]


def eso_error(eps, rho, lam, rate, scheme, seed=1, noise_scale=1.0):
    """Max over the tail of |a_hat - y'| for the ESO reading ``y = 0.3 + 0.7 t + noise``."""
    h = 1.0 / rate
    n, n_tail = int(round(T_END / h)), int(round(T_TAIL / h))
    y = 0.3 + 0.7 * np.arange(n) * h + _noise(eps * noise_scale, n, seed, "x")
    eso = FiniteTimeESO(EsoParams(rho, lam), rate, (1, 1), scheme)
    worst, buf = 0.0, np.zeros((1, 1))
    for k in range(n):
        buf[0, 0] = y[k]
        eso.step(buf)  # (12)
        if k >= n - n_tail:
            worst = max(worst, abs(eso.a_hat[0, 0] - 0.7))
    return worst


def smdob_error(eps, c1, c2, rate, scheme, seed=1, noise_scale=1.0):
    """Max over the tail of |d_hat - d| for the SMDOB alone closing ``sx' = d_hat - d`` (eq. 22's
    auxiliary state, integrated exactly over each period) on a noisy reading of sx."""
    h = 1.0 / rate
    n, n_tail = int(round(T_END / h)), int(round(T_TAIL / h))
    ts = np.arange(n + 1) * h
    d = np.sin(ts) + 0.5 * np.sin(2 * ts + 1)  # |d'| <= 2: Lemma 2 needs c1 >= 2.13, c2 >= 2.2
    big_d = -np.cos(ts) - 0.25 * np.cos(2 * ts + 1)
    noise = _noise(eps * noise_scale, n, seed, "v")
    obs = SlidingModeDO(SmdobParams(c1, c2), rate, (1, 1), scheme)
    sx, worst, buf = 0.0, 0.0, np.zeros((1, 1))
    for k in range(n):
        buf[0, 0] = sx + noise[k]
        d_hat = obs.step(buf)[0, 0]  # (13)
        if k >= n - n_tail:
            worst = max(worst, abs(d_hat - d[k]))
        sx += h * d_hat - (big_d[k + 1] - big_d[k])
    return worst


def assert_within(error, error0, eps, bound):
    c, q = bound
    assert error - error0 <= c * eps**q, (error, error0, eps, c * eps**q)


rates = st.sampled_from([200.0, 500.0, 1000.0, 2000.0])
schemes = st.sampled_from(["euler", "implicit"])
eps_values = st.floats(-5.0, -1.0).map(lambda e: 10.0**e)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(eps_values, st.floats(1.5, 4.0), st.floats(0.55, 0.70), rates, schemes, st.integers(0, 1000))
def test_the_eso_error_under_bounded_noise_stays_within_the_empirical_bound(eps, rho, lam, rate, scheme, seed):
    e0 = eso_error(0.0, rho, lam, rate, scheme)
    assert_within(eso_error(eps, rho, lam, rate, scheme, seed), e0, eps, ESO_BOUND)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(eps_values, st.floats(2.2, 6.0), st.floats(2.5, 8.0), rates, schemes, st.integers(0, 1000))
def test_the_smdob_error_under_bounded_noise_stays_within_the_empirical_bound(eps, c1, c2, rate, scheme, seed):
    e0 = smdob_error(0.0, c1, c2, rate, scheme)
    assert_within(smdob_error(eps, c1, c2, rate, scheme, seed), e0, eps, SMDOB_BOUND)


@pytest.mark.parametrize("observer", ["eso", "smdob"])
def test_noise_beyond_eps_breaks_the_bound(observer):
    """The check can fail: noise 10**4 times the eps the bound is given (the error grows as
    eps**q, so a factor of 100 stays within the margin the drawn gains need), or a linear
    bound (q = 1, the error no observer of this kind keeps), goes red."""
    eps, rate, scheme = 1e-3, 1000.0, "implicit"
    if observer == "eso":
        run, gains, bound = eso_error, (2.0, 0.6), ESO_BOUND  # Table 1's rho1, lam1
    else:
        run, gains, bound = smdob_error, (5.0, 5.0), SMDOB_BOUND  # Table 1's rho2, rho3
    e0 = run(0.0, *gains, rate, scheme)
    assert_within(run(eps, *gains, rate, scheme), e0, eps, bound)  # green at the noise it claims
    with pytest.raises(AssertionError):
        assert_within(run(1e-5, *gains, rate, scheme, noise_scale=1e4), e0, 1e-5, bound)
    with pytest.raises(AssertionError):
        assert_within(run(1e-4, *gains, rate, scheme), e0, 1e-4, (bound[0], 1.0))


def test_the_fitted_exponents_are_the_stated_ones():
    """Table 1's gains at 1 kHz: the slope of log(error - error0) against log(eps) over
    eps in [1e-4, 1e-1] is 0.3-0.5 for the ESO and 0.45-0.55 for the SMDOB."""
    eps = np.array([1e-4, 1e-3, 1e-2, 1e-1])
    for run, gains, lo, hi in ((eso_error, (2.0, 0.6), 0.3, 0.5), (smdob_error, (5.0, 5.0), 0.45, 0.55)):
        e0 = run(0.0, *gains, 1000.0, "implicit")
        err = np.array([run(e, *gains, 1000.0, "implicit") for e in eps]) - e0
        q = np.polyfit(np.log(eps), np.log(err), 1)[0]
        assert lo <= q <= hi, (run.__name__, q)
