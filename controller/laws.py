"""The paper's observer laws as small pure functions on ``(agents, m)`` arrays.

The stateful objects in :mod:`controller.observers` only hold state and call these,
so one law can be tested alone.  Notation follows SPEC section 2:
``sig(e, p) = |e|**p * sign(e)``.
"""
from __future__ import annotations

import numpy as np


def sig(e: np.ndarray, p: float) -> np.ndarray:
    """``|e|**p * sign(e)`` elementwise, with ``sig(0, p) = 0`` (notation of eq. 1)."""
    return np.sign(e) * np.abs(e) ** p


def eso_rates(xi: np.ndarray, a_hat: np.ndarray, rho: float, exponents) -> tuple[np.ndarray, np.ndarray]:
    """Right-hand side of the finite-time ESO, eq. (12)/(24).

    ``s_hat' = a_hat + rho (sig(xi, lam1) + sig(xi, th1))``
    ``a_hat' = rho**2 (sig(xi, lam2) + sig(xi, th2))``
    with ``xi`` the output error and the exponents of Remark 5.
    """
    lam1, th1, lam2, th2 = exponents
    mag = np.abs(xi)
    sgn = np.sign(xi)
    ds = a_hat + rho * sgn * (mag**lam1 + mag**th1)      # (12), first line
    da = (rho * rho) * sgn * (mag**lam2 + mag**th2)      # (12), second line
    return ds, da


def smdob_output(sbar: np.ndarray, a_hat: np.ndarray, integral: np.ndarray, c1: float, c2: float) -> np.ndarray:
    """SMDOB/SMESO output, eqs. (13), (26), (32).

    ``d_hat = -a_hat - c1 sig(sbar, 1/2) - c2 * integral(sign(sbar))``
    """
    return -a_hat - c1 * np.sign(sbar) * np.sqrt(np.abs(sbar)) - c2 * integral
