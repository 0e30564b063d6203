"""The observers' discretisations besides explicit Euler: ``substeps`` and ``implicit``.

Both solve, over one control period, the same within-period model of an observer pair
(docs/paper.md section 7.1): the measured signal ``y`` (``sx`` of eq. 23, ``zeta`` of
eq. 32, ``sv`` of eq. 11) moves as ``y' = d_hat - d`` (its auxiliary state integrates
``d_hat``, the plant subtracts ``d``), and the disturbance ``d`` is unknown within the
period, so the observer predicts ``y+ = y + h d_hat`` and meets ``-h d`` as the next
sample's innovation.  ``substeps`` integrates that model with ``n`` explicit Euler steps
of ``h / n`` and returns the mean ``d_hat`` (the value held over the period);
``implicit`` takes every term of eqs. (12)/(24) and (13)/(26)/(32) at the new step
(backward Euler) and solves the set-valued ``sign`` exactly, so that a constant
disturbance is reached exactly, with no limit cycle, at any step size.

The solve (docs/paper.md section 7.1): substituting ``y+ = y + h d_hat+`` turns the SMDOB
part into the implicit super-twisting step in closed form, ``sbar+ = Psi(b)``
(:func:`super_twisting`), and leaves one scalar equation ``G(xi) = 0`` in the ESO error at
the new step, strictly increasing with ``G' >= 1``: one root for every state and ``h``.
It is found by Newton's method in ``u = sig(xi, lam2)``, where every ESO term is
continuously differentiable (``lam2`` is Remark 5's smallest exponent), guarded by a
bracket, with false position and bisection as fallbacks; it starts at the nearer of the
bracket's far end and where the ``sig(xi, lam2)`` term alone puts the root, and stops when a
step is within rounding of the iterate, when ``G`` is zero to the rounding of its terms, when
a step is small enough that the next one would be (it is then taken, the terms at it from
their first-order Taylor step), or after ``MAX_ITER`` evaluations: deterministic, and the
same per element in a batch.

This is the readable reference: the C core (``controller/core/smdob.c``) computes the same
operations in the same order, held bit-equal to these functions by ``tests/test_core.py``.
"""

from __future__ import annotations

import math

from .laws import eso_rates, exp, sgn, sig_half, smdob_output

MAX_ITER = 64
EPS = 2.0**-52
TOLERANCE = 4.0 * EPS  # relative size of a Newton step that counts as converged
ACCEPT = 2.0**-26  # a Newton step this small (relative, over the largest exponent) is taken unevaluated


def eso_terms(u, p):
    """``xi`` and the ESO rates' correction terms at ``u = sig(xi, lam2)``, eq. (12):
    ``(xi, f1, f2, dxi, df1, df2)`` with ``f1 = rho (sig(xi, lam1) + sig(xi, th1))`` and
    ``f2 = rho**2 (sig(xi, lam2) + sig(xi, th2))``, derivatives with respect to ``u``.
    In ``u`` the exponents are ``e1 = lam1 / lam2``, ``e2 = th1 / lam2``, ``e3 = th2 / lam2``
    and ``1 / lam2``; Remark 5 (``lam2 = 2 lam1 - 1``, ``th2 = th1 + lam1 - 1``) makes
    ``1 / lam2 = 2 e1 - 1`` and ``e3 = e2 - e1 + 1``, so with ``r = |u|**(e1 - 1)``,
    ``xi = sig(u, e1) r`` and ``sig(u, e3) = sig(u, e2) / r``: two exponentials of one
    shared logarithm and two divisions, within a few ulps of four ``pow``
    (``tests/test_schemes.py`` holds them to the powers)."""
    r2 = p.rho * p.rho
    if u == 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, r2  # every exponent in u is > 1 but lam2's, = 1
    q = 1.0 / p.lam2
    e1, e2, e3 = p.lam1 * q, p.th1 * q, p.th2 * q  # every exponent >= 1 in u
    lg = math.log(abs(u))
    sg = 1.0 if u > 0.0 else -1.0
    g1, g2 = sg * exp(e1 * lg), sg * exp(e2 * lg)  # sig(u, e1), sig(u, e2)
    r = g1 / u  # |u|**(e1 - 1), Remark 5 (a division: 1 / u overflows for a subnormal u)
    if 1e-300 < r < 1e300:
        xi, g3 = g1 * r, g2 / r  # sig(u, 1 / lam2), sig(u, e3)
    else:  # r under- or overflows (lam1 near 1/2 puts e1 - 1 near 25): the powers themselves
        xi, g3 = sg * exp(q * lg), sg * exp(e3 * lg)
    f1 = p.rho * (g1 + g2)  # (12), first line
    f2 = r2 * (u + g3)  # (12), second line
    df1 = p.rho * (e1 * g1 + e2 * g2) / u
    df2 = r2 * (1.0 + e3 * g3 / u)
    return xi, f1, f2, q * xi / u, df1, df2


def sig_exp(e, q):
    """``sig(e, q)`` as ``sign(e) exp(q log|e|)``, for the solve's iterates: half the cost of
    ``pow`` here, within a few ulps of it (the root is found to rounding either way)."""
    if e == 0.0:
        return e
    return exp(q * math.log(e)) if e > 0.0 else -exp(q * math.log(-e))


def super_twisting(b, h, c1, c2):
    """The closed form of ``sigma + h c1 sig(sigma, 1/2) + h^2 c2 nu = b``, ``nu`` in
    ``Sign(sigma)``: returns ``(sigma, nu, dsigma/db)``.  Within ``|b| <= h^2 c2`` the step
    lands on the sliding surface (``sigma = 0``, ``nu = b / (h^2 c2)``); outside,
    ``r = sqrt|sigma|`` solves ``r^2 + h c1 r = |b| - h^2 c2``.  ``sigma`` is continuous
    and continuously differentiable in ``b``, with slope in ``[0, 1)``."""
    edge = h * h * c2
    if abs(b) <= edge:
        return 0.0, b / edge, 0.0
    excess = abs(b) - edge
    r = 2.0 * excess / (h * c1 + math.sqrt(h * h * c1 * c1 + 4.0 * excess))  # no cancellation
    nu = 1.0 if b > 0.0 else -1.0
    return nu * r * r, nu, 2.0 * r / (2.0 * r + h * c1)


def _residual(u, mode, k_b, k_s, p):
    """``(G, dG/du, xi, dxi/du, f1, f2, size, df1/du, df2/du)`` at ``u = sig(xi, lam2)``; ``G``
    is strictly increasing, and ``size`` is the sum of its terms' magnitudes (its rounding is
    a few ulps of that: ``Psi``'s term counts ``|sigma|`` and, through its slope, ``|b|``).

    ``mode 1``, ESO + SMDOB: ``G = sbar+(xi) - Psi(b(xi))`` with
    ``sbar+ = xi + h f1 + (h + h^2) f2 + k_s`` (``a+ = a + h f2``, ``s+ = s + h (a+ + f1)``,
    ``sbar+ = y+ + a+ = xi + s+ + a+``), ``b = (h - h^2) f2 + k_b`` and ``Psi`` the closed
    form of :func:`super_twisting`, which ``y+ = y + h d_hat+`` reduces to.
    ``mode 2``, the ESO alone on a new sample: ``G = xi + h f1 + h^2 f2 + k_s``."""
    h = p.h
    xi, f1, f2, dxi, df1, df2 = eso_terms(u, p)
    if mode == 2:
        size = abs(xi) + h * abs(f1) + h * h * abs(f2) + abs(k_s)
        return xi + h * f1 + h * h * f2 + k_s, dxi + h * df1 + h * h * df2, xi, dxi, f1, f2, size, df1, df2
    b = (h - h * h) * f2 + k_b
    sigma, _, slope = super_twisting(b, h, p.c1, p.c2)
    g = xi + h * f1 + (h + h * h) * f2 + k_s - sigma
    dg = dxi + h * df1 + (h + h * h - slope * (h - h * h)) * df2
    size = abs(xi) + h * abs(f1) + (h + h * h) * abs(f2) + abs(k_s) + abs(sigma) + slope * abs(b)
    return g, dg, xi, dxi, f1, f2, size, df1, df2


def _newton(x, du, df, xi, dxi, p):
    """The Newton step from ``u = x``, given its step in ``u``, ``du = -G / G'``: in ``xi``
    where the linear ``xi`` term dominates the slope (far from 0, where ``xi ~ u**(1/lam2)``
    would make steps in ``u`` crawl), in ``u`` where the ``sig(xi, lam2)`` term does (near 0,
    where ``xi`` is flat in ``u``)."""
    if dxi > df - dxi:
        return sig_exp(xi + dxi * du, p.lam2)
    return x + du


def _root(xi_start, mode, k_b, k_s, p, take=True):
    """The root in ``u`` of the residual ``mode``, which lies between ``xi = 0`` and
    ``xi_start`` (where the residual has the sign of ``xi_start``): Newton from the nearer
    of ``xi_start`` and where the ``sig(xi, lam2)`` term alone would put the root; where a
    Newton step leaves the bracket or does not halve, a step of false position (Illinois:
    an end kept twice has its value halved), and bisection if that fails too.  Stops when
    a step is within rounding of the iterate, or the residual within the rounding of its
    terms (where those are much larger than ``xi``, Newton's steps would wander in that noise),
    or, with ``take``, when a Newton step is below ``ACCEPT`` over the largest exponent in
    ``u``: that step is taken unevaluated (the next error is of its square), the terms at it
    from their first-order Taylor step.  Returns ``(u, evaluations, xi, f1, f2)``: how often
    the residual was evaluated (the first bracket's ends included), and the first three of
    :func:`eso_terms` at the last point evaluated, or, where a step was taken, their Taylor
    step to ``u`` (both within rounding of the root)."""
    end = sig_exp(xi_start, p.lam2)
    if end == 0.0:
        return 0.0, 0, 0.0, 0.0, 0.0
    # the root is nearer 0 than xi_start (the linear term alone); where the sig(xi, lam2) term
    # dominates, it is near where that term alone puts it: start at the nearer of the two
    # (docs/paper.md 7.1; a sixth fewer evaluations on the paper scenario's solves)
    h = p.h
    c = (h + h * h if mode == 1 else h * h) * p.rho * p.rho
    x = xi_start / c if abs(xi_start) < c * abs(end) else end
    # the bracket's ends are evaluated only if false position needs their values (NaN until then)
    lo, hi = (end, 0.0) if end < 0.0 else (0.0, end)
    flo = fhi = math.nan
    step_old = hi - lo
    # the Taylor step's error is about (e step / x)**2 / 2 for the largest exponent e in u
    accept = ACCEPT / (max(1.0, p.th1) / p.lam2) if take else -1.0
    kept = 0  # which end stayed last time: -1 lo, +1 hi
    extra = 0  # evaluations of the first bracket's ends
    for it in range(MAX_ITER):
        f, df, xi, dxi, f1, f2, size, df1, df2 = _residual(x, mode, k_b, k_s, p)
        if abs(f) <= 4.0 * EPS * size:  # G is 0 to the rounding of its terms (G' >= 1 in xi)
            return x, it + 1 + extra, xi, f1, f2
        if f < 0.0:
            lo, flo = x, f
            fhi, kept = (0.5 * fhi if kept == 1 else fhi), 1
        else:
            hi, fhi = x, f
            flo, kept = (0.5 * flo if kept == -1 else flo), -1
        # Newton's step in u (xn, in xi where that is the variable, agrees with it to first order)
        du = -f / df if df > 0.0 and math.isfinite(df) else math.inf
        xn = _newton(x, du, df, xi, dxi, p) if du != math.inf else lo - 1.0
        if lo <= xn <= hi and abs(xn - x) <= TOLERANCE * abs(x):
            return x, it + 1 + extra, xi, f1, f2  # converged to rounding
        if lo <= xn <= hi and abs(du) <= accept * abs(x):
            # Newton's next error is of the step squared, within rounding: the root is xn, and
            # its terms are the first-order Taylor step from x (their error is of the same order),
            # taken along du, so that they solve the linearised G = 0 to rounding
            return xn, it + 1 + extra, xi + dxi * du, f1 + df1 * du, f2 + df2 * du
        if not (lo < xn < hi) or abs(xn - x) > 0.5 * step_old:
            if math.isnan(flo):  # an end of the first bracket, not evaluated yet
                flo, extra = _residual(lo, mode, k_b, k_s, p)[0], extra + 1
            if math.isnan(fhi):
                fhi, extra = _residual(hi, mode, k_b, k_s, p)[0], extra + 1
            xn = lo - flo * (hi - lo) / (fhi - flo)  # false position
            if not (lo < xn < hi):
                xn = 0.5 * (lo + hi)  # bisect
        step_old = abs(xn - x)
        if xn == x or xn == lo or xn == hi:
            return x, it + 1 + extra, xi, f1, f2
        x = xn
    f, df, xi, dxi, f1, f2 = _residual(x, mode, k_b, k_s, p)[:6]
    return x, MAX_ITER + 1 + extra, xi, f1, f2


def smeso_implicit(y, s, a, integral, p):
    """One period of ESO + SMDOB, backward Euler, on the sample ``y``; returns
    ``(d_hat, s_hat, a_hat, integral)`` at the new step (eqs. 12/24, 13/26/32)."""
    h = p.h
    k_b = y + (1.0 - h) * a - h * p.c2 * integral
    k_s = s + (1.0 + h) * a
    # the root lies between xi = 0 and where the linear part alone puts it (docs/paper.md 7)
    _, _, xi, f1, f2 = _root(super_twisting(k_b, h, p.c1, p.c2)[0] - k_s, 1, k_b, k_s, p)
    a_new = a + h * f2  # (12), backward Euler
    s_new = s + h * (a_new + f1)  # (12), backward Euler
    sbar, nu, _ = super_twisting((h - h * h) * f2 + k_b, h, p.c1, p.c2)  # (13) at the new step
    i_new = integral + h * nu  # integral of sign(sbar+), (13)
    d_hat = -a_new - p.c1 * sig_half(sbar) - p.c2 * i_new  # (13) / (26) / (32)
    return d_hat, s_new, a_new, i_new


def eso_implicit(y, s, a, p):
    """The ESO alone on a new sample ``y``, backward Euler: ``xi + h f1 + h^2 f2 = y - s - h a``
    (eq. 12); returns ``(s_hat, a_hat)`` at the new step."""
    k_s = s + p.h * a - y
    _, _, xi, f1, f2 = _root(-k_s, 2, 0.0, k_s, p)
    return y - xi, a + p.h * f2  # (12), backward Euler


def smdob_implicit(y, a_hat, integral, p):
    """The SMDOB alone, backward Euler, given ``a_hat``: with ``y+ = y + h d_hat+`` and
    ``sbar+ = y+ + a_hat``, ``sbar+ + h c1 sig(sbar+, 1/2) + h^2 c2 nu = b`` in closed
    form; returns ``(d_hat, integral)`` at the new step (eqs. 13/26/32)."""
    h = p.h
    sbar, nu, _ = super_twisting(y + (1.0 - h) * a_hat - h * p.c2 * integral, h, p.c1, p.c2)
    i_new = integral + h * nu  # integral of sign(sbar+), (13)
    return -a_hat - p.c1 * sig_half(sbar) - p.c2 * i_new, i_new  # (13)


def eso_explicit(y, s, a, p, h):
    """One explicit Euler step of ``h`` of the ESO on ``y``: ``(s_hat, a_hat)`` next."""
    xi = p.flip * (y - s)  # (12); (24) as printed when flip = -1
    ds, da = eso_rates(xi, a, p.rho, p.lam1, p.th1)  # (12) / (24), Remark 5's exponents
    return s + h * ds, a + h * da  # (12), explicit Euler


def smdob_explicit(y, a, integral, p, h):
    """``d_hat`` from the held state, and the integral of ``sign(sbar)`` one explicit Euler
    step of ``h`` on: ``(d_hat, integral)``."""
    sbar = y + a  # sbar = s + a_hat, (13), (26)
    return smdob_output(sbar, a, integral, p.c1, p.c2), integral + h * sgn(sbar)  # (13) / (26) / (32)


def smeso_explicit(y, s, a, integral, p, h):
    """The pair, one explicit Euler step of ``h``: the paper's equations as written, every
    term from the state held; returns ``(d_hat, s_hat, a_hat, integral)`` next."""
    d_hat, i_new = smdob_explicit(y, a, integral, p, h)  # (13)
    s_new, a_new = eso_explicit(y, s, a, p, h)  # (12)
    return d_hat, s_new, a_new, i_new


def smeso_substeps(y, s, a, integral, p, n):
    """``n`` explicit Euler steps of ``h / n`` of the same within-period model (``y``
    moving by ``d_hat``); returns the mean ``d_hat`` and the state after the period."""
    hs = p.h / n
    acc = 0.0
    for _ in range(n):
        d_hat, s, a, integral = smeso_explicit(y, s, a, integral, p, hs)  # (12), (13), h / n
        y += hs * d_hat
        acc += d_hat
    return acc / n, s, a, integral


def smdob_substeps(y, a, integral, p, n):
    """The SMDOB alone (``a_hat`` given), ``n`` explicit steps of ``h / n`` on the same
    model; returns the mean ``d_hat`` and the integral after the period."""
    hs = p.h / n
    acc = 0.0
    for _ in range(n):
        d_hat, integral = smdob_explicit(y, a, integral, p, hs)  # (13), h / n
        y += hs * d_hat
        acc += d_hat
    return acc / n, integral


def cao_ren_implicit(w, d, step, degree):
    """Cao-Ren's ``w+ = w - h beta sign(d+)`` with ``d+ = d - degree h beta sign`` (the
    neighbours held): on the surface when ``|d| <= degree h beta``, else explicit."""
    if abs(d) <= degree * step:
        return w - d / degree
    return w - step * sgn(d)
