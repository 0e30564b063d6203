"""The paper's closed loop written the straightforward way: the benchmark's baseline.

numpy arrays over all agents, one expression per equation, explicit Euler for the
controller, one RK4 step per tick for the plant, signals evaluated where they are
used.  It shares no code with the controller, plant or runner, so it doubles as an
independent check of them (``tests/test_closed_loop.py`` compares the two).
Theorem 11 with the broadcast leader velocity and the ``measured`` start only.
"""

from __future__ import annotations

import time

import numpy as np

from ..scenario import Scenario


def sig(e, p):
    return np.abs(e) ** p * np.sign(e)


def run_baseline(sc: Scenario) -> dict:
    """Simulate ``sc`` (Theorem 11 only) and return ``x`` (T+1, n, m) and ``wall_s``."""
    t_start = time.perf_counter()
    if sc.protocol.protocol != "theorem11":
        raise ValueError("the baseline implements Theorem 11 only")
    if sc.protocol.scheme != "euler":
        raise ValueError("the baseline implements explicit Euler only (controller.scheme = euler)")
    p = sc.protocol
    h = 1.0 / p.rate_hz
    lap = sc.graph.laplacian
    b = sc.graph.pinning[:, None]
    eta, k = p.eta, p.k
    rho1, lam1 = p.eso_x.rho, p.eso_x.lam
    rho4, lam3 = p.eso_alpha.rho, p.eso_alpha.lam
    rho2, rho3, rho5, rho6 = p.smdob_x.c1, p.smdob_x.c2, p.smdob_alpha.c1, p.smdob_alpha.c2
    dyn, dh_of, dd_of = sc.plant.dynamics, sc.plant.unmatched, sc.plant.matched
    sat, leader = sc.plant.saturation, sc.leader

    x, v = sc.x0.copy(), sc.v0.copy()
    zx = x.copy()  # measured start
    s1, a1, i1 = np.zeros_like(x), np.zeros_like(x), np.zeros_like(x)
    s2, a2, i2 = np.zeros_like(x), np.zeros_like(x), np.zeros_like(x)
    alpha_hat = None
    xs = [x.copy()]
    for step in range(sc.ticks):
        t = step * h
        x0, v0 = leader.position(t), leader.velocity(t)
        sx = zx - x  # (23)
        xi1 = sx - s1  # (24), sign of (12)
        sbar1 = sx + a1
        dh_hat = -a1 - rho2 * sig(sbar1, 0.5) - rho3 * i1  # (26)
        vd = -eta * (lap @ x + b * (x - x0)) + v0  # (29)
        ev = v - vd
        alpha = ev + dh_hat  # (30)
        big_h = dyn.f(x, v) + eta * (lap @ v + b * (v - v0))  # (31)
        if alpha_hat is None:
            alpha_hat = alpha.copy()  # measured start
        zeta = alpha_hat - alpha
        xi2 = zeta - s2
        zbar = zeta + a2
        d_big_h = -a2 - rho5 * sig(zbar, 0.5) - rho6 * i2  # (32)
        vr = -big_h - d_big_h - k * alpha_hat  # (33)
        # explicit Euler of (22), (24), (26), (32)
        zx = zx + h * (v + dh_hat)
        s1, a1 = (
            s1 + h * (a1 + rho1 * (sig(xi1, lam1) + sig(xi1, 1 / lam1))),
            a1 + h * rho1**2 * (sig(xi1, 2 * lam1 - 1) + sig(xi1, 1 / lam1 + lam1 - 1)),
        )
        i1 = i1 + h * np.sign(sbar1)
        s2, a2 = (
            s2 + h * (a2 + rho4 * (sig(xi2, lam3) + sig(xi2, 1 / lam3))),
            a2 + h * rho4**2 * (sig(xi2, 2 * lam3 - 1) + sig(xi2, 1 / lam3 + lam3 - 1)),
        )
        i2 = i2 + h * np.sign(zbar)
        alpha_hat = alpha_hat + h * (big_h + vr + d_big_h)
        # plant (19) with u = sat(vr) (20), one RK4 step
        u = sat.apply(vr)

        def rhs(tt, xx, vv, u=u):
            return vv + dh_of.value(tt), dyn.f(xx, vv) + u + dd_of.value(tt)

        k1 = rhs(t, x, v)
        k2 = rhs(t + h / 2, x + h / 2 * k1[0], v + h / 2 * k1[1])
        k3 = rhs(t + h / 2, x + h / 2 * k2[0], v + h / 2 * k2[1])
        k4 = rhs(t + h, x + h * k3[0], v + h * k3[1])
        x = x + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        v = v + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        xs.append(x.copy())
    return {"x": np.array(xs), "wall_s": time.perf_counter() - t_start}
