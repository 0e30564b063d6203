"""The C core's records as the step objects build them (``controller/core/smdob.h``).

The core takes flat structs: an observer's constants (:class:`ObserverParams`), a
protocol's gains and period with its observers' (:class:`ProtocolScalars` and up to two
observers), and, per element, the protocol's state fields.  The records are built here
once, as Python named tuples (the reference code of :mod:`controller.schemes` reads the
same fields) and packed by the core itself into the bytes its functions take.

The core is built twice (``setup.py``): ``core64`` in double and ``core32`` in float.  A
step object's :class:`Precision` (``controller.precision``) is the build it calls, the
dtype of its arrays and the build whose packers lay out its records.
"""

from __future__ import annotations

from types import ModuleType
from typing import NamedTuple

import numpy as np

from . import core32, core64

EULER, SUBSTEPS, IMPLICIT = 0, 1, 2
SCHEME_CODES = {"euler": EULER, "substeps": SUBSTEPS, "implicit": IMPLICIT}

#: The protocols the core knows, by name: ``(index, number of state fields)``.
PROTOCOLS = {name: (index, n_state) for index, (name, n_state) in enumerate(core64.protocols())}


class Precision(NamedTuple):
    """One build of the core: its name (``controller.precision``), the module and the dtype
    of every array its functions take."""

    name: str
    core: ModuleType
    dtype: np.dtype


PRECISIONS = {
    "double": Precision("double", core64, np.dtype(np.float64)),
    "float": Precision("float", core32, np.dtype(np.float32)),
}


def core_of(name: str) -> Precision:
    """The build of ``controller.precision`` ``name`` (``double`` or ``float``)."""
    try:
        return PRECISIONS[name]
    except (KeyError, TypeError):
        raise ValueError(f"controller.precision: expected 'double' or 'float', got {name!r}") from None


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

    def packed(self, core: ModuleType = core64) -> bytes:
        """The core's ``smdob_observer_params``, laid out by the build ``core``."""
        return core.observer_params(*self)

    def stretched(self, n: int) -> ObserverParams:
        """The same observer stepping ``n`` periods at once (``h`` times ``n``)."""
        return self._replace(h=self.h * n)


class ProtocolScalars(NamedTuple):
    """A protocol's gains ``eta`` (eqs. 8, 29) and ``k`` (eqs. 16, 33) and its period ``h``."""

    eta: float
    k: float
    h: float


def protocol_record(
    scalars: ProtocolScalars, observers: tuple[ObserverParams, ...], n: int = 1, core: ModuleType = core64
) -> bytes:
    """The core's ``smdob_protocol_params``: gains, period and observers, every ``h``
    times ``n`` (a step of ``n`` periods), laid out by the build ``core``."""
    obs = [o.stretched(n).packed(core) for o in observers] + [None] * (2 - len(observers))
    return core.protocol_params(scalars.eta, scalars.k, scalars.h * n, obs[0], obs[1])
