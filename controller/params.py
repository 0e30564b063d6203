"""Parameters of the observers and protocols, checked against the paper's conditions.

Remark 5 fixes the ESO exponents from one free exponent ``lam`` in (0.5, 1) and asks
``rho > 1``; Lemma 2 (Levant 1998) asks ``c1 >= 1.5 sqrt(C)``, ``c2 >= 1.1 C`` of a
super-twisting observer whose perturbation has a derivative bounded by ``C``.
Remark 5 is a hard rule here (the exponents are derived, not chosen); Lemma 2 depends
on a bound only the user knows, so breaking it is a warning that gives the numbers.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

from .binding import PRECISIONS
from .binding import PROTOCOLS as CORE_PROTOCOLS

SCHEMES = ("euler", "substeps", "implicit")
INIT_MODES = ("measured", "zeros")
LEADER_VELOCITY_MODES = ("estimated", "broadcast")
ESO_SIGNS = ("corrected", "paper")


class Lemma2Warning(UserWarning):
    """The SMDOB gains do not meet Lemma 2 for the stated disturbance-rate bound."""


def check_number(
    name: str, value, *, positive: bool = False, above: float | None = None, below: float | None = None
) -> float:
    """Return ``value`` as a float or raise ``ValueError`` naming ``name``.

    NaN is rejected explicitly: ``nan <= 0`` is False and would slip through a
    plain range check.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name}: expected a finite number, got {value}")
    if positive and not value > 0:
        raise ValueError(f"{name}: must be > 0, got {value}")
    if above is not None and not value > above:
        raise ValueError(f"{name}: must be > {above}, got {value}")
    if below is not None and not value < below:
        raise ValueError(f"{name}: must be < {below}, got {value}")
    return value


def check_choice(name: str, value, choices) -> str:
    if value not in choices:
        raise ValueError(f"{name}: expected one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


@dataclass(frozen=True, slots=True)
class EsoParams:
    """Finite-time ESO of eq. (12)/(24): gain ``rho`` and exponent ``lam`` (Remark 5).

    ``name`` is used in error messages (``rho1``/``lam1`` or ``rho4``/``lam3``).
    """

    rho: float
    lam: float
    names: tuple[str, str] = ("rho1", "lam1")

    def __post_init__(self):
        rho_name, lam_name = self.names
        # Remark 5: 1 < rho < inf, 0.5 < lam < 1
        check_number(rho_name, self.rho, above=1.0)
        check_number(lam_name, self.lam, above=0.5, below=1.0)

    @property
    def exponents(self) -> tuple[float, float, float, float]:
        """``(lam1, th1, lam2, th2)`` of Remark 5.

        lam2 = 2 lam1 - 1, th1 = 1 / lam1, th2 = 1 / lam1 + lam1 - 1.
        Table 1 prints these rounded (1.67, 1.27); the exact values are used here.
        """
        lam = self.lam
        return lam, 1.0 / lam, 2.0 * lam - 1.0, 1.0 / lam + lam - 1.0


@dataclass(frozen=True, slots=True)
class SmdobParams:
    """Super-twisting gains of the SMDOB of eqs. (13)/(26)/(32): ``c1`` and ``c2``.

    ``rate_bound`` is an optional bound C on the derivative of what the observer
    estimates (Lemma 2); when it is given and the gains miss Lemma 2, a
    ``Lemma2Warning`` says by how much.
    """

    c1: float
    c2: float
    names: tuple[str, str] = ("rho2", "rho3")
    rate_bound: float | None = None
    rate_bound_name: str = "rate_bound"

    def __post_init__(self):
        n1, n2 = self.names
        check_number(n1, self.c1, positive=True)
        check_number(n2, self.c2, positive=True)
        if self.rate_bound is not None:
            c = check_number(self.rate_bound_name, self.rate_bound)
            if c < 0:
                raise ValueError(f"{self.rate_bound_name}: must be >= 0, got {c}")
            for msg in self.lemma2_violations(c):
                warnings.warn(msg, Lemma2Warning, stacklevel=3)

    def lemma2_violations(self, c: float) -> list[str]:
        """Lemma 2's conditions ``c1 >= 1.5 sqrt(C)`` and ``c2 >= 1.1 C`` that fail."""
        n1, n2 = self.names
        out = []
        need1, need2 = 1.5 * math.sqrt(c), 1.1 * c
        if self.c1 < need1:
            out.append(f"Lemma 2: {n1} = {self.c1:g} < 1.5 sqrt(C) = {need1:.4g} for C = {c:g}")
        if self.c2 < need2:
            out.append(f"Lemma 2: {n2} = {self.c2:g} < 1.1 C = {need2:.4g} for C = {c:g}")
        return out


@dataclass(frozen=True, slots=True)
class LeaderVelocityParams:
    """Distributed leader-velocity estimator (Cao and Ren 2012; docs/paper.md section 4).

    ``beta`` must exceed the bound of the leader's acceleration for finite-time
    convergence.  ``mode`` is ``estimated`` (default, neighbours only) or
    ``broadcast`` (the paper's literal assumption: every follower gets v0).
    """

    mode: str = "estimated"
    beta: float = 2.0

    def __post_init__(self):
        check_choice("controller.leader_velocity", self.mode, LEADER_VELOCITY_MODES)
        check_number("controller.leader_velocity_gain", self.beta, positive=True)


@dataclass(frozen=True, slots=True)
class ProtocolParams:
    """Everything a protocol needs besides the model and the graph.

    The defaults are Table 1 of the paper with ``eta = 1`` (the paper gives none), and the
    observers' ``implicit`` scheme (docs/paper.md section 7.1; ``euler`` is the paper's
    equations as written, explicit Euler).
    ``eso_sign = "paper"`` keeps eq. (24)'s literal ``xi = s_hat - sx``, which makes
    the ESO positive feedback; ``corrected`` (default) uses eq. (12)'s sign.
    ``precision`` is the build of the core the step objects run (``double``, or ``float``
    as a single-precision target computes; docs/paper.md section 7.3).
    """

    protocol: str = "theorem11"
    rate_hz: float = 1000.0
    eta: float = 1.0
    k: float = 2.0
    eso_x: EsoParams = EsoParams(2.0, 0.6, ("rho1", "lam1"))
    smdob_x: SmdobParams = SmdobParams(5.0, 5.0, ("rho2", "rho3"))
    eso_alpha: EsoParams = EsoParams(2.0, 0.8, ("rho4", "lam3"))
    smdob_alpha: SmdobParams = SmdobParams(9.0, 10.0, ("rho5", "rho6"))
    init: str = "measured"
    scheme: str = "implicit"
    eso_sign: str = "corrected"
    observer_substeps: int = 10
    precision: str = "double"

    def __post_init__(self):
        check_choice("controller.protocol", self.protocol, PROTOCOLS)
        check_number("controller.rate_hz", self.rate_hz, positive=True)
        check_number("controller.eta", self.eta, positive=True)
        check_number("controller.k", self.k, positive=True)
        check_choice("controller.init", self.init, INIT_MODES)
        check_choice("controller.scheme", self.scheme, SCHEMES)
        check_choice("controller.eso_sign", self.eso_sign, ESO_SIGNS)
        check_choice("controller.precision", self.precision, tuple(PRECISIONS))
        n = self.observer_substeps
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"controller.observer_substeps: expected an integer >= 1, got {n!r}")
        if self.scheme == "implicit" and self.eso_sign != "corrected":
            raise ValueError(
                "controller.scheme: 'implicit' needs controller.eso_sign = 'corrected' "
                "(eq. 24 as printed is positive feedback; its backward Euler equation has no unique root); "
                "with eso_sign = 'paper' set controller.scheme = 'euler'"
            )

    @property
    def h(self) -> float:
        return 1.0 / self.rate_hz


PROTOCOLS = tuple(CORE_PROTOCOLS)  # a protocol is a row of the core's table (docs/extending.md)
