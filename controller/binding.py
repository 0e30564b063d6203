"""The C core's records as the step objects build them (``controller/core/smdob.h``).

The core takes flat structs: an observer's constants (:class:`ObserverParams`), a
protocol's gains and period with its observers' (:class:`ProtocolScalars` and up to two
observers), and, per element, the protocol's state fields.  The records are built here
once, as Python named tuples (the reference code of :mod:`controller.schemes` reads the
same fields) and packed by the core itself into the bytes its functions take.
"""

from __future__ import annotations

from typing import NamedTuple

from . import core64

EULER, SUBSTEPS, IMPLICIT = 0, 1, 2
SCHEME_CODES = {"euler": EULER, "substeps": SUBSTEPS, "implicit": IMPLICIT}

#: The protocols the core knows, by name: ``(index, number of state fields)``.
PROTOCOLS = {name: (index, n_state) for index, (name, n_state) in enumerate(core64.protocols())}


class ObserverParams(NamedTuple):
    """One observer's constants: the ESO of eq. (12)/(24), the SMDOB of eq. (13)/(26)/(32).

    ``flip = 1`` gives eq. (12)'s ``xi = y - s_hat``, ``flip = -1`` eq. (24) as printed.
    ``scheme`` is the discretisation (:data:`EULER`, :data:`SUBSTEPS`, :data:`IMPLICIT`),
    ``substeps`` the number of steps a period for ``SUBSTEPS``.
    """

    rho: float
    lam1: float
    th1: float
    lam2: float
    th2: float
    c1: float
    c2: float
    h: float
    flip: float
    scheme: int = 0
    substeps: int = 1

    def packed(self) -> bytes:
        """The core's ``smdob_observer_params``."""
        return core64.observer_params(*self)

    def stretched(self, n: int) -> ObserverParams:
        """The same observer stepping ``n`` periods at once (``h`` times ``n``)."""
        return self._replace(h=self.h * n)


class ProtocolScalars(NamedTuple):
    """A protocol's gains ``eta`` (eqs. 8, 29) and ``k`` (eqs. 16, 33) and its period ``h``."""

    eta: float
    k: float
    h: float


def protocol_record(scalars: ProtocolScalars, observers: tuple[ObserverParams, ...], n: int = 1) -> bytes:
    """The core's ``smdob_protocol_params``: gains, period and observers, every ``h``
    times ``n`` (a step of ``n`` periods)."""
    obs = [o.stretched(n).packed() for o in observers] + [None] * (2 - len(observers))
    return core64.protocol_params(scalars.eta, scalars.k, scalars.h * n, obs[0], obs[1])
