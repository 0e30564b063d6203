"""Fixed-rate observers: the finite-time ESO (eqs. 12, 24) and the SMDOB (eqs. 13, 26, 32).

Discretisation: explicit Euler at the control rate, the paper's equations as written
(``scheme="euler"``).  Every step uses the states held from the previous step, so
there is no algebraic loop (SPEC section 3).
"""
from __future__ import annotations

import numpy as np

from .laws import eso_rates, smdob_output
from .params import ESO_SIGNS, SCHEMES, EsoParams, SmdobParams, check_choice, check_number
from .state import Stateful


def _shape(shape) -> tuple[int, int]:
    shape = tuple(int(s) for s in shape)
    if len(shape) != 2 or shape[0] < 1 or shape[1] < 1:
        raise ValueError(f"shape: expected (agents, m) with both >= 1, got {shape}")
    return shape


class FiniteTimeESO(Stateful):
    """Finite-time extended state observer of eq. (12) (and eq. (24), same form).

    ``s_hat`` estimates the measured signal ``y`` and ``a_hat`` its derivative.
    ``sign="paper"`` keeps eq. (24)'s literal ``xi = s_hat - y``, which is positive
    feedback and diverges; the default ``corrected`` uses eq. (12)'s ``xi = y - s_hat``.
    """

    _arrays = ("s_hat", "a_hat")

    def __init__(self, params: EsoParams, rate_hz: float, shape, scheme: str = "euler",
                 sign: str = "corrected"):
        self.params = params
        self.h = 1.0 / check_number("rate_hz", rate_hz, positive=True)
        self.scheme = check_choice("scheme", scheme, SCHEMES)
        self.sign = check_choice("eso_sign", sign, ESO_SIGNS)
        self.shape = _shape(shape)
        self._rho = float(params.rho)
        self._exps = params.exponents
        self.s_hat = np.zeros(self.shape)
        self.a_hat = np.zeros(self.shape)

    def step(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance one period on the measurement ``y``; return the new ``(s_hat, a_hat)``.

        The returned arrays are the observer's own state: copy them to keep them.
        """
        if self.sign == "corrected":
            xi = y - self.s_hat                    # (12): xi = s - s_hat
        else:
            xi = self.s_hat - y                    # (24) as printed: xi = s_hat - s
        ds, da = eso_rates(xi, self.a_hat, self._rho, self._exps)
        self.s_hat += self.h * ds                  # explicit Euler of (12)
        self.a_hat += self.h * da
        return self.s_hat, self.a_hat


class SlidingModeDO(Stateful):
    """Sliding-mode disturbance observer output, eqs. (13), (26), (32).

    ``d_hat = -a_hat - c1 sig(sbar, 1/2) - c2 * integral(sign(sbar))`` with
    ``sbar = y + a_hat``.  With ``a_hat = 0`` it is the plain super-twisting
    observer of Lemma 2.
    """

    _arrays = ("integral",)

    def __init__(self, params: SmdobParams, rate_hz: float, shape, scheme: str = "euler"):
        self.params = params
        self.h = 1.0 / check_number("rate_hz", rate_hz, positive=True)
        self.scheme = check_choice("scheme", scheme, SCHEMES)
        self.shape = _shape(shape)
        self._c1 = float(params.c1)
        self._c2 = float(params.c2)
        self.integral = np.zeros(self.shape)

    def step(self, y: np.ndarray, a_hat: np.ndarray | float = 0.0) -> np.ndarray:
        """Return ``d_hat`` for this period and advance the integral of ``sign(sbar)``."""
        sbar = y + a_hat                           # sbar = s + a_hat, after (13) / before (26)
        d_hat = smdob_output(sbar, a_hat, self.integral, self._c1, self._c2)  # (13)/(26)/(32)
        self.integral += self.h * np.sign(sbar)    # explicit Euler of integral(sign(sbar))
        return d_hat


class Smeso(Stateful):
    """The ESO and the SMDOB together on one measured error ``y`` (eqs. 12-13, 24-26, 32).

    ``step(y)`` returns the disturbance estimate from the ESO state held from the
    last period, then advances both.
    """

    _children = ("eso", "smdob")

    def __init__(self, eso: EsoParams, smdob: SmdobParams, rate_hz: float, shape,
                 scheme: str = "euler", eso_sign: str = "corrected"):
        self.eso = FiniteTimeESO(eso, rate_hz, shape, scheme, eso_sign)
        self.smdob = SlidingModeDO(smdob, rate_hz, shape, scheme)

    def step(self, y: np.ndarray) -> np.ndarray:
        d_hat = self.smdob.step(y, self.eso.a_hat)
        self.eso.step(y)
        return d_hat
