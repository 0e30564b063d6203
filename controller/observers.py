"""Fixed-rate observers: the finite-time ESO (eqs. 12, 24) and the SMDOB (eqs. 13, 26, 32).

Discretisation (``scheme``, docs/paper.md section 7): ``euler``, explicit Euler at the
control rate, the paper's equations as written: every step uses the states held from
the previous step, so there is no algebraic loop (docs/paper.md section 3);
``substeps``, ``n`` explicit Euler steps a period on the held sample; ``implicit``,
backward Euler with the set-valued ``sign`` solved exactly (:mod:`controller.schemes`).
The arithmetic is the C core's (``controller/core/smdob.c``; :mod:`controller.schemes` is
its readable reference); these classes hold the state and check shapes.  Their
constructors default to ``euler``, the building blocks as the paper writes
them; a scenario's protocols take ``controller.scheme``, whose default is ``implicit``.
``precision`` (``controller.precision``) is the build of the core they step on
(:class:`controller.binding.Precision`): with ``float`` the states are float32 and every
input is rounded to float32 where it enters.
"""

from __future__ import annotations

import numpy as np

from .binding import SCHEME_CODES, ObserverParams, core_of
from .params import ESO_SIGNS, SCHEMES, EsoParams, SmdobParams, check_choice, check_number
from .shapes import as_input, check_shape
from .state import Stateful


def observer_params(
    eso: EsoParams | None, smdob: SmdobParams | None, h: float, sign: str, scheme: str = "euler", substeps: int = 1
) -> ObserverParams:
    """The core's record ``ObserverParams(rho, lam1, th1, lam2, th2, c1, c2, h, flip, scheme, substeps)``."""
    check_choice("scheme", scheme, SCHEMES)
    if scheme == "implicit" and sign != "corrected":
        raise ValueError(
            "scheme 'implicit' needs eso_sign 'corrected': eq. (24) as printed is positive feedback, "
            "and its backward Euler equation has no unique root"
        )
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ValueError(f"observer_substeps: expected an integer >= 1, got {substeps!r}")
    rho, exps = (eso.rho, eso.exponents) if eso is not None else (0.0, (0.0, 0.0, 0.0, 0.0))
    lam1, th1, lam2, th2 = exps
    if eso is not None and not (abs(lam2 - (2 * lam1 - 1)) <= 1e-12 and abs(th2 - (th1 + lam1 - 1)) <= 1e-12):
        # the core takes lam2 and th2 from lam1 and th1 through these relations (laws.eso_rates)
        raise ValueError(f"ESO exponents {exps}: not Remark 5's (lam2 = 2 lam1 - 1, th2 = th1 + lam1 - 1)")
    c1, c2 = (smdob.c1, smdob.c2) if smdob is not None else (0.0, 0.0)
    flip = 1.0 if sign == "corrected" else -1.0
    floats = (float(x) for x in (rho, *exps, c1, c2, h, flip))
    return ObserverParams(*floats, SCHEME_CODES[scheme], int(substeps))


class FiniteTimeESO(Stateful):
    """Finite-time extended state observer of eq. (12) (and eq. (24), same form).

    ``s_hat`` estimates the measured signal ``y`` and ``a_hat`` its derivative.
    ``sign="paper"`` keeps eq. (24)'s literal ``xi = s_hat - y``, which is positive
    feedback and diverges; the default ``corrected`` uses eq. (12)'s ``xi = y - s_hat``.
    """

    _arrays = ("s_hat", "a_hat")

    def __init__(
        self,
        params: EsoParams,
        rate_hz: float,
        shape,
        scheme: str = "euler",
        sign: str = "corrected",
        substeps: int = 1,
        precision: str = "double",
    ):
        self.params = params
        self.h = 1.0 / check_number("rate_hz", rate_hz, positive=True)
        self.scheme = check_choice("scheme", scheme, SCHEMES)
        self.sign = check_choice("eso_sign", sign, ESO_SIGNS)
        self.shape = check_shape(shape)
        _, self.core, self.dtype = core_of(precision)
        self._p = observer_params(params, None, self.h, sign, scheme, substeps).packed(self.core)
        self.s_hat = np.zeros(self.shape, self.dtype)  # updated in place only
        self.a_hat = np.zeros(self.shape, self.dtype)

    def step(self, y) -> tuple[np.ndarray, np.ndarray]:
        """Advance one period on the measurement ``y``; return the new ``(s_hat, a_hat)``.

        The returned arrays are the observer's own state: copy them to keep them.
        """
        self.core.eso_rows(self._p, as_input("y", y, self.shape, self.dtype), self.s_hat, self.a_hat)  # (12)
        return self.s_hat, self.a_hat


class SlidingModeDO(Stateful):
    """Sliding-mode disturbance observer output, eqs. (13), (26), (32).

    ``d_hat = -a_hat - c1 sig(sbar, 1/2) - c2 * integral(sign(sbar))`` with
    ``sbar = y + a_hat``.  With ``a_hat = 0`` it is the plain super-twisting
    observer of Lemma 2.
    """

    _arrays = ("integral",)

    def __init__(
        self,
        params: SmdobParams,
        rate_hz: float,
        shape,
        scheme: str = "euler",
        substeps: int = 1,
        precision: str = "double",
    ):
        self.params = params
        self.h = 1.0 / check_number("rate_hz", rate_hz, positive=True)
        self.scheme = check_choice("scheme", scheme, SCHEMES)
        self.shape = check_shape(shape)
        _, self.core, self.dtype = core_of(precision)
        self._p = observer_params(None, params, self.h, "corrected", scheme, substeps).packed(self.core)
        self.integral = np.zeros(self.shape, self.dtype)  # updated in place only

    def step(self, y, a_hat=0.0) -> np.ndarray:
        """Return ``d_hat`` for this period and advance the integral of ``sign(sbar)``."""
        out = np.empty(self.shape, self.dtype)
        y, a_hat = as_input("y", y, self.shape, self.dtype), as_input("a_hat", a_hat, self.shape, self.dtype)
        self.core.smdob_rows(self._p, y, a_hat, self.integral, out)  # (13)/(26)/(32)
        return out


class Smeso(Stateful):
    """The ESO and the SMDOB together on one measured error ``y`` (eqs. 12-13, 24-26, 32).

    ``step(y)`` returns the disturbance estimate from the ESO state held from the
    last period, then advances both.  ``params`` is the pair's record for the core and
    ``states`` its state arrays (the children's own) in the core's field order.
    """

    _children = ("eso", "smdob")

    def __init__(
        self,
        eso: EsoParams,
        smdob: SmdobParams,
        rate_hz: float,
        shape,
        scheme: str = "euler",
        eso_sign: str = "corrected",
        substeps: int = 1,
        precision: str = "double",
    ):
        self.eso = FiniteTimeESO(eso, rate_hz, shape, scheme, eso_sign, substeps, precision)
        self.smdob = SlidingModeDO(smdob, rate_hz, shape, scheme, substeps, precision)
        self.shape = self.eso.shape
        self.core, self.dtype = self.eso.core, self.eso.dtype
        self.params = observer_params(eso, smdob, self.eso.h, eso_sign, scheme, substeps)
        self._p = self.params.packed(self.core)
        self.states = (self.eso.s_hat, self.eso.a_hat, self.smdob.integral)  # smdob_observer_state

    def step(self, y) -> np.ndarray:
        out = np.empty(self.shape, self.dtype)
        self.core.smeso_rows(self._p, as_input("y", y, self.shape, self.dtype), *self.states, out)  # (12), (13)
        return out
