"""The protocols and the leader-velocity estimator on one element, in Python: the readable
reference of the C core (``controller/core/smdob.c``), which computes the same operations
in the same order.  ``tests/test_core.py`` holds the two equal bit for bit; the step
objects run the core.  The observers' steps are :mod:`controller.schemes`'.
"""

from __future__ import annotations

from .binding import IMPLICIT, SUBSTEPS, ObserverParams
from .laws import sgn
from .schemes import cao_ren_implicit, smeso_explicit, smeso_implicit, smeso_substeps


def smeso_element(y: float, state: list[float], p: ObserverParams) -> float:
    """One period of ESO + SMDOB on one element by its scheme; ``state = [s_hat, a_hat,
    integral]`` is advanced in place; returns ``d_hat``."""
    s, a, i = state
    if p.scheme == IMPLICIT:
        d_hat, s, a, i = smeso_implicit(y, s, a, i, p)  # (12), (13), backward Euler
    elif p.scheme == SUBSTEPS:
        d_hat, s, a, i = smeso_substeps(y, s, a, i, p, p.substeps)  # (12), (13), h / n
    else:
        d_hat, s, a, i = smeso_explicit(y, s, a, i, p, p.h)  # (12), (13), explicit Euler
    state[:] = [s, a, i]
    return d_hat


def none_element(eta, k, x, v, ex, evc, v_ff, fx) -> tuple[float, float]:
    """Consensus tracking with no observer: ``(command, sliding)``."""
    ev = v - (-eta * ex + v_ff)  # (7), (8)
    big_h = fx + eta * evc  # (31)
    return -big_h - k * ev, ev  # baseline: (33), no estimates


def theorem7_element(eta, k, h, p: ObserverParams, st: list, start: bool, x, v, ex, evc, v_ff, fx):
    """Theorem 7, eqs. (7)-(16); ``st = [zv, s_hat, a_hat, integral]`` advanced in place;
    returns ``(command, sliding)``."""
    ev = v - (-eta * ex + v_ff)  # (7), (8)
    big_f = fx + eta * evc  # (9)
    if start:  # sv(0) = 0, or the bridged sv
        st[0] += ev
    sv = st[0] - ev  # (11)
    obs = st[1:4]
    df_hat = smeso_element(sv, obs, p)  # (12), (13)
    st[1:4] = obs
    u = -big_f - df_hat - k * st[0]  # (16)
    st[0] += h * (big_f + u + df_hat)  # (10), explicit Euler
    return u, ev


def theorem11_element(
    eta, k, h, p1: ObserverParams, p2: ObserverParams, st: list, start: bool, x, v, ex, evc, v_ff, fx
):
    """Theorem 11, eqs. (22)-(33); ``st = [zx, alpha_hat, (s, a, i) on sx, (s, a, i) on zeta]``
    advanced in place; returns ``(command, sliding, dh_hat)``."""
    if start:  # sx(0) = 0, or the bridged sx
        st[0] += x
    sx = st[0] - x  # (23)
    o1 = st[2:5]
    dh_hat = smeso_element(sx, o1, p1)  # (24), (26)
    st[2:5] = o1
    ev = v - (-eta * ex + v_ff)  # (29), ev of (30)
    alpha = ev + dh_hat  # (30)
    big_h = fx + eta * evc  # (31)
    if start:  # zeta(0) = 0, or the bridged zeta
        st[1] += alpha
    zeta = st[1] - alpha  # (32)
    o2 = st[5:8]
    dbig_h = smeso_element(zeta, o2, p2)  # second ESO + SMDOB, (32)
    st[5:8] = o2
    vr = -big_h - dbig_h - k * st[1]  # (33)
    st[0] += h * (v + dh_hat)  # (22), explicit Euler
    st[1] += h * (big_h + vr + dbig_h)  # (32), explicit Euler
    return vr, alpha, dh_hat


def cao_ren_element(w: float, d: float, step: float, degree: float, implicit: bool) -> float:
    """Cao and Ren's ``w' = -beta sign(d)``, one step (``step = h beta``)."""
    if implicit:
        return cao_ren_implicit(w, d, step, degree)  # sign at the new step, neighbours held
    return w - step * sgn(d)  # explicit Euler
