"""Classical RK4 for the follower dynamics with a zero-order-held command, compiled with numba.

The followers obey eq. (19): ``x' = v + dh(t)``, ``v' = f(x, v) + u + dd(t)`` with
``u`` held constant over the control period (zero-order hold) and ``f`` of the Van
der Pol family ``f = -a x + b (1 - c x**2) v`` (eq. 38 with a = 2, b = 3, c = 1; the
double integrator is a = b = c = 0).  The state is stacked as ``y = (x, v)``, shape
``(2, agents, m)``, and so are the disturbances, ``e = (dh, dd)``.  They depend on
time alone, so the caller passes a table of them on the half-substep grid (the RK4
stage times) instead of evaluating sinusoids in the inner loop.  Each element of the
state is independent of the others, so the loop runs element by element with the
whole period's substeps in registers.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, inline="always")
def van_der_pol(x, v, a, b, bc):
    """``f = -a x + b (1 - c x**2) v`` as ``(b - bc x x) v - a x`` with ``bc = b c`` (eq. 38)."""
    return (b - bc * x * x) * v - a * x


@njit(cache=True)
def rk4_period(y, e, base, substeps, hs, u, a, b, bc):
    """Advance ``y`` in place by ``substeps`` RK4 steps of length ``hs`` of eq. (19).

    ``e[base + 2 s + r]`` holds ``(dh, dd)`` at the start (r = 0), middle (1) and end
    (2) of substep ``s``.
    """
    half = 0.5 * hs
    sixth = hs / 6.0
    n, m = u.shape
    for i in range(n):
        for j in range(m):
            x, v, uu = y[0, i, j], y[1, i, j], u[i, j]
            ai, bi, bci = a[i, j], b[i, j], bc[i, j]
            for s in range(substeps):
                q = base + 2 * s
                dh0, dh1, dh2 = e[q, 0, i, j], e[q + 1, 0, i, j], e[q + 2, 0, i, j]
                dd0, dd1, dd2 = e[q, 1, i, j], e[q + 1, 1, i, j], e[q + 2, 1, i, j]
                k1x = v + dh0  # (19), stage 1
                k1v = van_der_pol(x, v, ai, bi, bci) + uu + dd0
                x2, v2 = x + half * k1x, v + half * k1v
                k2x = v2 + dh1  # stage 2
                k2v = van_der_pol(x2, v2, ai, bi, bci) + uu + dd1
                x3, v3 = x + half * k2x, v + half * k2v
                k3x = v3 + dh1  # stage 3
                k3v = van_der_pol(x3, v3, ai, bi, bci) + uu + dd1
                x4, v4 = x + hs * k3x, v + hs * k3v
                k4x = v4 + dh2  # stage 4
                k4v = van_der_pol(x4, v4, ai, bi, bci) + uu + dd2
                x = x + sixth * (k1x + 2.0 * (k2x + k3x) + k4x)
                v = v + sixth * (k1v + 2.0 * (k2v + k3v) + k4v)
            y[0, i, j] = x
            y[1, i, j] = v
