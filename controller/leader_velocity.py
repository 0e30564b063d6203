"""Distributed estimate of the leader velocity v0 (docs/paper.md section 4).

Eq. (7) gives every follower ``+ v0``, also those with ``b_i = 0`` that never hear
the leader.  In ``estimated`` mode each follower runs the finite-time estimator of
Cao and Ren (IEEE TAC 2012), using only its in-neighbours' estimates and, when
pinned, the leader's velocity:

    w_i' = -beta * sign(sum_j a_ij (w_i - w_j) + b_i (w_i - v0)),  beta > sup |u0|

and uses ``w_i`` in place of v0 in eq. (7)/(29).  ``broadcast`` mode (the paper's
literal assumption) needs no state: the caller passes v0 itself.

``scheme = "implicit"`` takes the sign at the new step, with the neighbours' estimates
held: ``d+ = d - degree h beta sign``, ``degree_i = sum_j a_ij + b_i``, so that a follower
within ``degree h beta`` of agreement lands on it (``w -= d / degree``) instead of
stepping across it every period.  The ``drop`` stale policy keeps each row's total
weight, so the nominal degree stays exact.  ``substeps`` has no within-period model
for its neighbours and steps as ``euler``.  ``precision`` (``controller.precision``) is the
build of the core it steps on: with ``float`` the estimate is float32, the bracket rounded
to float32 as it enters.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np

from .binding import core_of
from .params import SCHEMES, LeaderVelocityParams, check_choice, check_number
from .shapes import as_input, check_shape
from .state import Stateful


class LeaderVelocityEstimator(Stateful):
    _arrays = ("w",)
    _scalars = ("started",)

    def __init__(
        self,
        params: LeaderVelocityParams,
        rate_hz: float,
        shape,
        scheme: str = "euler",
        degree=None,
        precision: str = "double",
    ):
        self.params = params
        _, self.core, self.dtype = core_of(precision)
        self.h = 1.0 / check_number("rate_hz", rate_hz, positive=True)
        self.shape = check_shape(shape)
        self.scheme = check_choice("scheme", scheme, SCHEMES)
        self._beta = float(params.beta)
        self._implicit = scheme == "implicit"
        ones = np.ones(self.shape[0], self.dtype)
        self._degree = ones if degree is None else np.array(degree, self.dtype).reshape(-1)  # rounded to the real
        if self._degree.shape != (self.shape[0],) or not np.all(self._degree > 0):
            raise ValueError(f"degree: expected {self.shape[0]} positive row weights, got {degree!r}")
        if self._implicit and degree is None:
            raise ValueError("scheme 'implicit': the estimator needs each row's degree sum_j a_ij + b_i")
        self.w = np.zeros(self.shape, self.dtype)
        self.started = False

    def start(self, w0: np.ndarray) -> None:
        """Set the first estimate (the ``measured`` initialisation); idempotent after the first call."""
        if not self.started:
            self.w[...] = w0
            self.started = True

    @contextlib.contextmanager
    def stride(self, n: int) -> Iterator[None]:
        """Inside, each step is ``n`` periods long (:meth:`controller.Protocol.stride`)."""
        h, self.h = self.h, self.h * n
        try:
            yield
        finally:
            self.h = h

    def step(self, disagreement: np.ndarray) -> np.ndarray:
        """Advance on ``sum_j a_ij (w_i - w_j) + b_i (w_i - v0)``; return the new ``w``."""
        self.started = True
        d = as_input("disagreement", disagreement, self.shape, self.dtype)
        self.core.cao_ren_rows(self.w, d, self.h * self._beta, self._degree, self._implicit)  # Cao-Ren
        return self.w
