"""The paper's observer laws as small pure scalar functions: the readable reference.

The step objects run the C core (``controller/core/smdob.c``), which writes each law
operation for operation as it is written here; the tests hold the two equal bit for bit
(``tests/test_core.py``).  Notation of eq. (1) (docs/paper.md section 2):
``sig(e, p) = |e|**p * sign(e)``.
"""
from __future__ import annotations

import math


def exp(e: float) -> float:
    """``math.exp``, with IEEE's overflow to ``inf`` (the C core's ``exp``) instead of an error."""
    try:
        return math.exp(e)
    except OverflowError:
        return math.inf


def sgn(e: float) -> float:
    """``sign(e)`` with ``sgn(0) = 0``; NaN stays NaN (notation of eq. 1)."""
    if e > 0.0:
        return 1.0
    if e < 0.0:
        return -1.0
    return e                                   # 0.0 or NaN


def sig(e: float, p: float) -> float:
    """``|e|**p * sign(e)``, with ``sig(0, p) = 0`` (notation of eq. 1); NaN propagates."""
    if e > 0.0:
        return e ** p
    if e < 0.0:
        return -((-e) ** p)
    return e


def sig_half(e: float) -> float:
    """``sig(e, 1/2)`` with a correctly rounded square root."""
    if e > 0.0:
        return math.sqrt(e)
    if e < 0.0:
        return -math.sqrt(-e)
    return e


def eso_rates(xi, a_hat, rho, lam1, th1):
    """Right-hand side of the finite-time ESO, eq. (12)/(24): ``(s_hat', a_hat')``.

    ``s_hat' = a_hat + rho (sig(xi, lam1) + sig(xi, th1))``
    ``a_hat' = rho**2 (sig(xi, lam2) + sig(xi, th2))``

    with Remark 5's ``lam2 = 2 lam1 - 1`` and ``th2 = th1 + lam1 - 1``, so that
    ``|xi|**lam2 = |xi|**lam1 r`` and ``|xi|**th2 = |xi|**th1 r`` with ``r = |xi|**(lam1 - 1)``:
    two exponentials of one shared logarithm and a division, in place of four ``x ** p``
    (about 54 ns each here, an exponential 24).  The terms agree with :func:`sig`'s within
    a few ulps; ``tests/test_observers.py`` holds them together.
    """
    if xi == 0.0:                                              # 0 (either sign); NaN goes below
        return a_hat + rho * (xi + xi), rho * rho * (xi + xi)  # sig(0, p) = 0, as sig gives it
    ax = abs(xi)
    sg = 1.0 if xi > 0.0 else -1.0                             # NaN: lg is NaN, so is every term
    if ax == math.inf:                                         # sig(+-inf, p) = +-inf (r would be NaN)
        return a_hat + rho * (xi + xi), rho * rho * (xi + xi)
    lg = math.log(ax)
    g1, gt = sg * exp(lam1 * lg), sg * exp(th1 * lg)  # sig(xi, lam1), sig(xi, th1)
    r = g1 / xi                                                # |xi|**(lam1 - 1), Remark 5
    ds = a_hat + rho * (g1 + gt)                               # (12), first line
    da = rho * rho * (g1 * r + gt * r)                         # (12), second line
    return ds, da


def smdob_output(sbar, a_hat, integral, c1, c2):
    """SMDOB output of eqs. (13), (26), (32): ``-a_hat - c1 sig(sbar, 1/2) - c2 integral(sign(sbar))``."""
    return -a_hat - c1 * sig_half(sbar) - c2 * integral
