"""The observers' discretisations besides explicit Euler: ``substeps`` and ``implicit``.

Both solve, over one control period, the same within-period model of an observer pair
(docs/paper.md section 7): the measured signal ``y`` (``sx`` of eq. 23, ``zeta`` of
eq. 32, ``sv`` of eq. 11) moves as ``y' = d_hat - d`` (its auxiliary state integrates
``d_hat``, the plant subtracts ``d``), and the disturbance ``d`` is unknown within the
period, so the observer predicts ``y+ = y + h d_hat`` and meets ``-h d`` as the next
sample's innovation.  ``substeps`` integrates that model with ``n`` explicit Euler steps
of ``h / n`` and returns the mean ``d_hat`` (the value held over the period);
``implicit`` takes every term of eqs. (12)/(24) and (13)/(26)/(32) at the new step
(backward Euler) and solves the set-valued ``sign`` exactly, so that a constant
disturbance is reached exactly, with no limit cycle, at any step size.

The solve: with ``xi`` the ESO error at the new step, every new value is an increasing
function of ``xi``; the sliding variable ``sbar+`` is zero at one ``xi0``; if the
residual there fits the ``sign`` set ``[-1, 1]`` the new step is on the sliding surface,
else the root lies on one side of ``xi0`` with ``sign = -1`` or ``+1``.  Each scalar root
is found by Newton's method guarded by a bracket, in the variable ``u = sig(xi, lam2)``,
in which every ESO term is continuously differentiable (``lam2`` is Remark 5's smallest
exponent).  The iteration stops when the bracket or the Newton step no longer moves,
or after ``MAX_ITER``: deterministic, and the same per element in a batch.
"""
from __future__ import annotations

import math

from numba import njit

from .laws import sgn, sig, sig_half

MAX_ITER = 64


@njit(cache=True, inline="always")
def _dsig(u, e, value):
    """d/du sig(u, e) = e |u|^(e - 1), given ``value = sig(u, e)``; for e >= 1 only."""
    if u == 0.0:
        return 1.0 if e == 1.0 else 0.0
    return e * value / u


@njit(cache=True)
def eso_terms(u, p):
    """``xi`` and the ESO rates' correction terms at ``u = sig(xi, lam2)``, eq. (12):
    ``(xi, f1, f2, dxi, df1, df2)`` with ``f1 = rho (sig(xi, lam1) + sig(xi, th1))`` and
    ``f2 = rho**2 (sig(xi, lam2) + sig(xi, th2))``, derivatives with respect to ``u``."""
    q = 1.0 / p.lam2
    e1, e2, e3 = p.lam1 * q, p.th1 * q, p.th2 * q                 # every exponent >= 1 in u
    xi = sig(u, q)
    g1, g2, g3 = sig(u, e1), sig(u, e2), sig(u, e3)
    f1 = p.rho * (g1 + g2)                                         # (12), first line
    f2 = p.rho * p.rho * (u + g3)                                  # (12), second line
    df1 = p.rho * (_dsig(u, e1, g1) + _dsig(u, e2, g2))
    df2 = p.rho * p.rho * (1.0 + _dsig(u, e3, g3))
    return xi, f1, f2, _dsig(u, q, xi), df1, df2


@njit(cache=True)
def _smeso_residual(u, mode, y, s, a, integral, nu, p):
    """``mode 0``: the sliding variable ``sbar+`` at ``u``; ``mode 1``: the residual of
    ``y+ = y + h d_hat+`` for the sign value ``nu``; ``mode 2``: the ESO alone on a new
    sample ``y`` (``xi + h f1 + h^2 f2 - (y - s - h a)``).  Returns ``(value, derivative)``."""
    h = p.h
    xi, f1, f2, dxi, df1, df2 = eso_terms(u, p)
    if mode == 2:
        return xi + h * f1 + h * h * f2 - (y - s - h * a), dxi + h * df1 + h * h * df2
    # a+ = a + h f2, s+ = s + h (a+ + f1), y+ = xi + s+, sbar+ = y+ + a+       (12), (13)
    sbar = xi + h * f1 + (h * h + h) * f2 + s + (1.0 + h) * a
    dsbar = dxi + h * df1 + (h * h + h) * df2
    if mode == 0:
        return sbar, dsbar
    # y+ - y - h d_hat+, d_hat+ = -a+ - c1 sig(sbar+, 1/2) - c2 (integral + h nu)   (13)
    r = xi + h * f1 + 2.0 * h * h * f2 + (s - y + 2.0 * h * a + h * p.c2 * integral) + h * h * p.c2 * nu
    r += h * p.c1 * sig_half(sbar)
    dr = dxi + h * df1 + 2.0 * h * h * df2
    if sbar != 0.0:
        dr += h * p.c1 * 0.5 * dsbar / math.sqrt(abs(sbar))
    else:
        dr = math.inf
    return r, dr


@njit(cache=True)
def _root(lo, hi, mode, y, s, a, integral, nu, p):
    """The root in ``u`` of the increasing residual ``mode`` inside ``[lo, hi]``: Newton,
    falling back to bisection when a step leaves the bracket or does not halve."""
    if lo == hi:
        return lo
    x = 0.5 * (lo + hi)
    step_old = hi - lo
    for _ in range(MAX_ITER):
        f, df = _smeso_residual(x, mode, y, s, a, integral, nu, p)
        if f == 0.0:
            return x
        if f < 0.0:
            lo = x
        else:
            hi = x
        xn = x - f / df if df > 0.0 and math.isfinite(df) else lo - 1.0
        if not (lo < xn < hi) or abs(xn - x) > 0.5 * step_old:
            xn = 0.5 * (lo + hi)
        step_old = abs(xn - x)
        if xn == x or xn == lo or xn == hi:
            return x
        x = xn
    return x


@njit(cache=True)
def _bracket(c, lam2):
    """The ``u`` interval ``[lo, hi]`` that holds the root of ``xi + g(xi) + c``."""
    u = sig(-c, lam2)
    return (u, 0.0) if u < 0.0 else (0.0, u)


@njit(cache=True)
def smeso_implicit(y, s, a, integral, p):
    """One period of ESO + SMDOB, backward Euler, on the sample ``y``; returns
    ``(d_hat, s_hat, a_hat, integral)`` at the new step (eqs. 12/24, 13/26/32)."""
    h, c2 = p.h, p.c2
    # 1. u0 where sbar+ = 0: sbar+ = xi + g(xi) + s + (1 + h) a
    lo, hi = _bracket(s + (1.0 + h) * a, p.lam2)
    u0 = _root(lo, hi, 0, y, s, a, integral, 0.0, p)
    r0, _ = _smeso_residual(u0, 1, y, s, a, integral, 0.0, p)
    if abs(r0) <= h * h * c2:
        u, nu = u0, -r0 / (h * h * c2)          # on the sliding surface: sign(sbar+) = nu
    else:
        nu = -1.0 if r0 > 0.0 else 1.0          # sbar+ < 0 (nu = -1) or > 0 (nu = +1)
        c = s - y + 2.0 * h * a + h * c2 * integral + h * h * c2 * nu
        blo, bhi = _bracket(c, p.lam2)
        lo, hi = (min(blo, u0), u0) if nu < 0.0 else (u0, max(bhi, u0))
        u = _root(lo, hi, 1, y, s, a, integral, nu, p)
    xi, f1, f2, _, _, _ = eso_terms(u, p)
    a_new = a + h * f2                                             # (12), backward Euler
    s_new = s + h * (a_new + f1)                                   # (12), backward Euler
    sbar = xi + s_new + a_new                                      # (13): sbar+ = y+ + a+
    if abs(r0) <= h * h * c2:
        sbar = 0.0
    i_new = integral + h * nu                                      # integral of sign(sbar+), (13)
    d_hat = -a_new - p.c1 * sig_half(sbar) - c2 * i_new            # (13) / (26) / (32)
    return d_hat, s_new, a_new, i_new


@njit(cache=True)
def eso_implicit(y, s, a, p):
    """The ESO alone on a new sample ``y``, backward Euler: ``xi + h f1 + h^2 f2 = y - s - h a``
    (eq. 12); returns ``(s_hat, a_hat)`` at the new step."""
    lo, hi = _bracket(s + p.h * a - y, p.lam2)
    u = _root(lo, hi, 2, y, s, a, 0.0, 0.0, p)
    xi, f1, f2, _, _, _ = eso_terms(u, p)
    return y - xi, a + p.h * f2                                    # (12), backward Euler


@njit(cache=True)
def smdob_implicit(y, a_hat, integral, p):
    """The SMDOB alone, backward Euler, given ``a_hat``: with ``y+ = y + h d_hat+`` and
    ``sbar+ = y+ + a_hat``, ``sbar+ + h c1 sig(sbar+, 1/2) + h^2 c2 nu = b`` in closed
    form; returns ``(d_hat, integral)`` at the new step (eqs. 13/26/32)."""
    h, c1, c2 = p.h, p.c1, p.c2
    b = y + a_hat - h * a_hat - h * c2 * integral
    if abs(b) <= h * h * c2:
        nu, sbar = b / (h * h * c2), 0.0
    else:
        nu = sgn(b)
        r = 0.5 * (-h * c1 + math.sqrt(h * h * c1 * c1 + 4.0 * (abs(b) - h * h * c2)))
        sbar = nu * r * r
    i_new = integral + h * nu
    return -a_hat - c1 * sig_half(sbar) - c2 * i_new, i_new       # (13)


@njit(cache=True)
def smeso_substeps(y, s, a, integral, p, n):
    """``n`` explicit Euler steps of ``h / n`` of the same within-period model (``y``
    moving by ``d_hat``); returns the mean ``d_hat`` and the state after the period."""
    hs = p.h / n
    acc = 0.0
    for _ in range(n):
        sbar = y + a                                               # (13)
        d_hat = -a - p.c1 * sig_half(sbar) - p.c2 * integral       # (13) / (26) / (32)
        xi = p.flip * (y - s)                                      # (12) / (24)
        ds = a + p.rho * (sig(xi, p.lam1) + sig(xi, p.th1))        # (12), first line
        da = p.rho * p.rho * (sig(xi, p.lam2) + sig(xi, p.th2))    # (12), second line
        s, a, integral = s + hs * ds, a + hs * da, integral + hs * sgn(sbar)
        y += hs * d_hat
        acc += d_hat
    return acc / n, s, a, integral


@njit(cache=True)
def cao_ren_implicit(w, d, step, degree):
    """Cao-Ren's ``w+ = w - h beta sign(d+)`` with ``d+ = d - degree h beta sign`` (the
    neighbours held): on the surface when ``|d| <= degree h beta``, else explicit."""
    if abs(d) <= degree * step:
        return w - d / degree
    return w - step * sgn(d)
