"""Control protocols: Theorem 7 (eq. 16), Theorem 11 (eqs. 22-33) and a no-observer baseline.

A protocol is a fixed-rate step object for one agent or a batch of agents.  It knows
nothing of the graph: the caller hands it, per agent, the consensus brackets

    ex_i  = sum_j a_ij (x_i - x_j) + b_i (x_i - x0)      (eqs. 7, 29)
    evc_i = sum_j a_ij (v_i - v_j) + b_i (v_i - v0)      (eqs. 9, 31)

and the leader-velocity feedforward ``v_ff`` (v0 itself, or the follower's own
estimate of it), so the same object serves the in-process batch and a controller
alone in its process.  ``model(x, v)`` is the known drift ``f_i`` of eq. (4).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from .observers import Smeso, _shape
from .params import ProtocolParams
from .state import Stateful

Model = Callable[[np.ndarray, np.ndarray], np.ndarray]


class Protocol(Stateful):
    """Common shell: parameters, rate, shape, and the telemetry of the last step.

    After ``step`` the attributes ``command`` (vr or u), ``sliding`` (``ev + dh_hat``,
    eq. 30; ``ev`` where there is no unmatched estimate) and ``dh_hat`` (Theorem 11
    only, else ``None``) describe that step.
    """

    _scalars = ("started",)

    def __init__(self, params: ProtocolParams, model: Model, shape):
        self.params = params
        self.model = model
        self.shape = _shape(shape)
        self.h = params.h
        self._eta = float(params.eta)
        self._k = float(params.k)
        self.started = False
        self.command = np.zeros(self.shape)
        self.sliding = np.zeros(self.shape)
        self.dh_hat = None

    def _tracking_error(self, v, ex, v_ff):
        vd = -self._eta * ex + v_ff        # (7) / (29)
        return v - vd                      # (8): ev = v - vd

    def step(self, x, v, ex, evc, v_ff) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


class NoObserverProtocol(Protocol):
    """Consensus tracking with no observer: ``vr = -H - k ev`` (the baseline)."""

    def step(self, x, v, ex, evc, v_ff):
        self.started = True
        ev = self._tracking_error(v, ex, v_ff)
        big_h = self.model(x, v) + self._eta * evc          # H of (31)
        self.command = -big_h - self._k * ev
        self.sliding = ev
        return self.command


class Theorem7Protocol(Protocol):
    """SMESO-based protocol for matched uncertainties, eqs. (7)-(16)."""

    _arrays = ("zv",)
    _children = ("observer",)

    def __init__(self, params: ProtocolParams, model: Model, shape):
        super().__init__(params, model, shape)
        p = params
        self.observer = Smeso(p.eso_x, p.smdob_x, p.rate_hz, self.shape, p.scheme, p.eso_sign)
        self.zv = np.zeros(self.shape)

    def step(self, x, v, ex, evc, v_ff):
        ev = self._tracking_error(v, ex, v_ff)              # (7), (8)
        big_f = self.model(x, v) + self._eta * evc          # (9): F
        if not self.started:
            self.started = True
            if self.params.init == "measured":
                self.zv[...] = ev                           # sv(0) = 0 (SPEC section 5)
        sv = self.zv - ev                                   # (11)
        df_hat = self.observer.step(sv)                     # (12), (13)
        u = -big_f - df_hat - self._k * self.zv             # (16)
        self.zv += self.h * (big_f + u + df_hat)            # (10), explicit Euler
        self.command = u
        self.sliding = ev
        return u


class Theorem11Protocol(Protocol):
    """SMDOB-based protocol for matched and unmatched uncertainties with saturation, eqs. (22)-(33)."""

    _arrays = ("zx", "alpha_hat")
    _children = ("observer_x", "observer_alpha")

    def __init__(self, params: ProtocolParams, model: Model, shape):
        super().__init__(params, model, shape)
        p = params
        self.observer_x = Smeso(p.eso_x, p.smdob_x, p.rate_hz, self.shape, p.scheme, p.eso_sign)
        self.observer_alpha = Smeso(p.eso_alpha, p.smdob_alpha, p.rate_hz, self.shape, p.scheme, p.eso_sign)
        self.zx = np.zeros(self.shape)
        self.alpha_hat = np.zeros(self.shape)

    def step(self, x, v, ex, evc, v_ff):
        first = not self.started
        measured = first and self.params.init == "measured"
        self.started = True
        if measured:
            self.zx[...] = x                                # sx(0) = 0 (SPEC section 5)
        sx = self.zx - x                                    # (23)
        dh_hat = self.observer_x.step(sx)                   # (24), (26)
        ev = self._tracking_error(v, ex, v_ff)              # (29), ev of (30)
        alpha = ev + dh_hat                                 # (30)
        big_h = self.model(x, v) + self._eta * evc          # (31): H
        if measured:
            self.alpha_hat[...] = alpha                     # zeta(0) = 0 (SPEC section 5)
        zeta = self.alpha_hat - alpha                       # (32): zeta = alpha_hat - alpha
        dbig_h_hat = self.observer_alpha.step(zeta)         # second ESO + (32): dH_hat
        vr = -big_h - dbig_h_hat - self._k * self.alpha_hat  # (33)
        self.zx += self.h * (v + dh_hat)                    # (22), explicit Euler
        self.alpha_hat += self.h * (big_h + vr + dbig_h_hat)  # (32), explicit Euler
        self.command = vr
        self.sliding = alpha
        self.dh_hat = dh_hat
        return vr


def make_protocol(params: ProtocolParams, model: Model, shape) -> Protocol:
    cls = {"theorem11": Theorem11Protocol, "theorem7": Theorem7Protocol, "none": NoObserverProtocol}
    return cls[params.protocol](params, model, shape)
