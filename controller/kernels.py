"""Array loops around the scalar laws: one compiled kernel per step object.

Each kernel walks the ``(agents, m)`` elements and applies the laws of
:mod:`controller.laws` to each, updating the state arrays in place.  Elements are
independent, so a batch computes exactly, bit for bit, what one agent alone would.
The callers check shapes before calling: compiled loops do not bounds-check.

Observer parameters travel as one tuple
``p = (rho, lam1, th1, lam2, th2, c1, c2, h, flip)`` with ``flip = 1`` for
eq. (12)'s ``xi = y - s_hat`` and ``flip = -1`` for eq. (24) as printed.
"""
from __future__ import annotations

from numba import njit

from .laws import eso_rates, sgn, smdob_output


@njit(cache=True, inline="always")
def smeso_element(y, s_hat, a_hat, integral, p):
    """One period of ESO + SMDOB on one element; returns ``(d_hat, s_hat, a_hat, integral)`` next."""
    rho, lam1, th1, lam2, th2, c1, c2, h, flip = p
    sbar = y + a_hat                                       # sbar = s + a_hat (13), (26)
    d_hat = smdob_output(sbar, a_hat, integral, c1, c2)    # (13) / (26) / (32)
    xi = flip * (y - s_hat)                                # (12); (24) as printed when flip = -1
    ds, da = eso_rates(xi, a_hat, rho, lam1, th1, lam2, th2)
    # explicit Euler of (12) and of integral(sign(sbar))
    return d_hat, s_hat + h * ds, a_hat + h * da, integral + h * sgn(sbar)


@njit(cache=True)
def eso_step(y, s_hat, a_hat, p):
    """FiniteTimeESO: advance ``s_hat``, ``a_hat`` on ``y`` (eq. 12/24, explicit Euler)."""
    rho, lam1, th1, lam2, th2, _, _, h, flip = p
    n, m = y.shape
    for i in range(n):
        for j in range(m):
            xi = flip * (y[i, j] - s_hat[i, j])
            ds, da = eso_rates(xi, a_hat[i, j], rho, lam1, th1, lam2, th2)
            s_hat[i, j] += h * ds
            a_hat[i, j] += h * da


@njit(cache=True)
def smdob_step(y, a_hat, integral, p, out):
    """SlidingModeDO: ``out = d_hat`` (eqs. 13/26/32) and advance the integral of sign(sbar)."""
    c1, c2, h = p[5], p[6], p[7]
    n, m = y.shape
    for i in range(n):
        for j in range(m):
            sbar = y[i, j] + a_hat[i, j]
            out[i, j] = smdob_output(sbar, a_hat[i, j], integral[i, j], c1, c2)
            integral[i, j] += h * sgn(sbar)


@njit(cache=True)
def smeso_step(y, s_hat, a_hat, integral, p, out):
    """Smeso: ``out = d_hat`` from the held state, then advance ESO and integral."""
    n, m = y.shape
    for i in range(n):
        for j in range(m):
            out[i, j], s_hat[i, j], a_hat[i, j], integral[i, j] = smeso_element(
                y[i, j], s_hat[i, j], a_hat[i, j], integral[i, j], p)


@njit(cache=True)
def none_step(v, ex, evc, v_ff, fx, eta, k, out_vr, out_ev):
    """Consensus tracking with no observer: ``vr = -H - k ev``."""
    n, m = v.shape
    for i in range(n):
        for j in range(m):
            ev = v[i, j] - (-eta * ex[i, j] + v_ff[i, j])         # (7), (8)
            big_h = fx[i, j] + eta * evc[i, j]                     # (31)
            out_vr[i, j] = -big_h - k * ev
            out_ev[i, j] = ev


@njit(cache=True)
def theorem7_step(v, ex, evc, v_ff, fx, zv, s_hat, a_hat, integral, p, eta, k, h, start,
                  out_u, out_ev):
    """Theorem 7, eqs. (7)-(16); ``start`` applies the measured initialisation."""
    n, m = v.shape
    for i in range(n):
        for j in range(m):
            ev = v[i, j] - (-eta * ex[i, j] + v_ff[i, j])         # (7), (8)
            big_f = fx[i, j] + eta * evc[i, j]                     # (9)
            if start:
                zv[i, j] = ev                                      # sv(0) = 0 (SPEC section 5)
            sv = zv[i, j] - ev                                     # (11)
            df_hat, s_hat[i, j], a_hat[i, j], integral[i, j] = smeso_element(
                sv, s_hat[i, j], a_hat[i, j], integral[i, j], p)   # (12), (13)
            u = -big_f - df_hat - k * zv[i, j]                     # (16)
            zv[i, j] += h * (big_f + u + df_hat)                   # (10), explicit Euler
            out_u[i, j] = u
            out_ev[i, j] = ev


@njit(cache=True)
def theorem11_step(x, v, ex, evc, v_ff, fx, zx, alpha_hat, s1, a1, i1, px, s2, a2, i2, pa,
                   eta, k, h, start, out_vr, out_alpha, out_dh):
    """Theorem 11, eqs. (22)-(33); ``start`` applies the measured initialisation."""
    n, m = x.shape
    for i in range(n):
        for j in range(m):
            if start:
                zx[i, j] = x[i, j]                                 # sx(0) = 0 (SPEC section 5)
            sx = zx[i, j] - x[i, j]                                # (23)
            dh_hat, s1[i, j], a1[i, j], i1[i, j] = smeso_element(
                sx, s1[i, j], a1[i, j], i1[i, j], px)              # (24), (26)
            ev = v[i, j] - (-eta * ex[i, j] + v_ff[i, j])         # (29), ev of (30)
            alpha = ev + dh_hat                                    # (30)
            big_h = fx[i, j] + eta * evc[i, j]                     # (31)
            if start:
                alpha_hat[i, j] = alpha                            # zeta(0) = 0 (SPEC section 5)
            zeta = alpha_hat[i, j] - alpha                         # (32)
            dbig_h, s2[i, j], a2[i, j], i2[i, j] = smeso_element(
                zeta, s2[i, j], a2[i, j], i2[i, j], pa)            # second ESO, (32)
            vr = -big_h - dbig_h - k * alpha_hat[i, j]             # (33)
            zx[i, j] += h * (v[i, j] + dh_hat)                     # (22), explicit Euler
            alpha_hat[i, j] += h * (big_h + vr + dbig_h)           # (32), explicit Euler
            out_vr[i, j] = vr
            out_alpha[i, j] = alpha
            out_dh[i, j] = dh_hat


@njit(cache=True)
def cao_ren_step(w, d, step):
    """Leader-velocity estimator: ``w -= h beta sign(d)`` (Cao and Ren 2012, explicit Euler)."""
    n, m = w.shape
    for i in range(n):
        for j in range(m):
            w[i, j] -= step * sgn(d[i, j])


@njit(cache=True)
def disagreement_step(z, z0, pin, slot_idx, slot_w, out):
    """``out_i = b_i (z_i - z0) + sum_s w_is (z_i - z_{idx_is})`` in slot order (see Graph)."""
    n, m = z.shape
    slots = slot_idx.shape[0]
    for i in range(n):
        for j in range(m):
            zi = z[i, j]
            acc = pin[i] * (zi - z0[j])
            for s in range(slots):
                acc += slot_w[s, i] * (zi - z[slot_idx[s, i], j])
            out[i, j] = acc
