"""Distributed estimate of the leader velocity v0 (docs/paper.md section 4).

Eq. (7) gives every follower ``+ v0``, also those with ``b_i = 0`` that never hear
the leader.  In ``estimated`` mode each follower runs the finite-time estimator of
Cao and Ren (IEEE TAC 2012), using only its in-neighbours' estimates and, when
pinned, the leader's velocity:

    w_i' = -beta * sign(sum_j a_ij (w_i - w_j) + b_i (w_i - v0)),  beta > sup |u0|

and uses ``w_i`` in place of v0 in eq. (7)/(29).  ``broadcast`` mode (the paper's
literal assumption) needs no state: the caller passes v0 itself.
"""

from __future__ import annotations

import numpy as np

from . import kernels
from .params import LeaderVelocityParams, check_number
from .shapes import as_input, check_shape
from .state import Stateful


class LeaderVelocityEstimator(Stateful):
    _arrays = ("w",)
    _scalars = ("started",)

    def __init__(self, params: LeaderVelocityParams, rate_hz: float, shape):
        self.params = params
        self.h = 1.0 / check_number("rate_hz", rate_hz, positive=True)
        self.shape = check_shape(shape)
        self._beta = float(params.beta)
        self.w = np.zeros(self.shape)
        self.started = False
        self._kernel = kernels.Bound(kernels.cao_ren_step)

    def start(self, w0: np.ndarray) -> None:
        """Set the first estimate (the ``measured`` initialisation); idempotent after the first call."""
        if not self.started:
            self.w[...] = w0
            self.started = True

    def step(self, disagreement: np.ndarray) -> np.ndarray:
        """Advance on ``sum_j a_ij (w_i - w_j) + b_i (w_i - v0)``; return the new ``w``."""
        self.started = True
        self._kernel(self.w, as_input("disagreement", disagreement, self.shape), self.h * self._beta)  # Cao-Ren
        return self.w
