"""Control protocols: Theorem 7 (eq. 16), Theorem 11 (eqs. 22-33) and a no-observer baseline.

A protocol is a fixed-rate step object for one agent or a batch of agents.  It knows
nothing of the graph: the caller hands it, per agent, the consensus brackets

    ex_i  = sum_j a_ij (x_i - x_j) + b_i (x_i - x0)      (eqs. 7, 29)
    evc_i = sum_j a_ij (v_i - v_j) + b_i (v_i - v0)      (eqs. 9, 31)

and the leader-velocity feedforward ``v_ff`` (v0 itself, or the follower's own
estimate of it), so the same object serves the in-process batch and a controller
alone in its process.  ``model(x, v)`` is the known drift ``f_i`` of eq. (4).
The per-element arithmetic, with its equation numbers, is in :mod:`controller.kernels`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

import numpy as np

from . import kernels
from .observers import Smeso
from .params import ProtocolParams
from .shapes import as_input, check_shape
from .state import Stateful

Model = Callable[[np.ndarray, np.ndarray], np.ndarray]


class Protocol(Stateful):
    """Common shell: parameters, rate, shape, and the telemetry of the last step.

    After ``step`` the attributes ``command`` (vr or u), ``sliding`` (``ev + dh_hat``,
    eq. 30; ``ev`` where there is no unmatched estimate) and ``dh_hat`` (Theorem 11
    only, else ``None``) describe that step; each step writes new arrays.
    """

    _scalars = ("_started",)

    def __init__(self, params: ProtocolParams, model: Model, shape):
        self.params = params
        self.model = model
        self.shape = check_shape(shape)
        self.h = params.h
        self._eta = float(params.eta)
        self._k = float(params.k)
        self._protocol_scalars = kernels.ProtocolScalars(self._eta, self._k, float(self.h))
        self._params = None  # the step kernel's records, over the subclass's observers
        self._started = False
        self._anchor = False  # the next step re-anchors the auxiliary states (bridge)
        self.command = np.zeros(self.shape)
        self.sliding = np.zeros(self.shape)
        self.dh_hat = None

    def _inputs(self, x, v, ex, evc, v_ff) -> kernels.Inputs:
        shape = self.shape
        x, v = as_input("x", x, shape), as_input("v", v, shape)
        return kernels.Inputs(
            x,
            v,
            as_input("ex", ex, shape),
            as_input("evc", evc, shape),
            as_input("v_ff", v_ff, shape),
            as_input("model(x, v)", self.model(x, v), shape),
        )

    @property
    def started(self) -> bool:
        """Whether a step has been taken: the next one is not a first step."""
        return self._started

    def set_started(self, started: bool) -> None:
        """Make the next step a first step (``False``: the ``measured`` initialisation of
        docs/paper.md section 5 applies to it) or a continuing one (``True``).  For a batch
        whose agents start at different ticks (the impaired virtual network)."""
        self._started = bool(started)

    def _start(self) -> bool:
        """True on the first step when the ``measured`` initialisation applies, and on the
        first step after :meth:`bridge`."""
        first = not self._started
        self._started = True
        anchor, self._anchor = self._anchor, False
        return (first and self.params.init == "measured") or anchor

    @contextlib.contextmanager
    def stride(self, n: int) -> Iterator[None]:
        """Inside, each step is ``n`` periods long: the kernels' records with ``n h`` for
        ``h``, over the same state (a restarted controller crossing its gap in fewer steps,
        :func:`crossing`; not in the paper).  As before on leaving."""
        params, scalars = self._params, self._protocol_scalars
        self._params, self._protocol_scalars = _stretched(params, n), _stretched(scalars, n)
        try:
            yield
        finally:
            self._params, self._protocol_scalars = params, scalars

    def bridge(self, x_last, sliding_last) -> None:
        """Carry the state restored from a snapshot across a gap in the measurements (a
        restarted controller; not in the paper, docs/paper.md section 7).

        The observers (ESO and SMDOB states, the SMDOB integrals) and the leader-velocity
        estimate are kept as the snapshot has them.  The auxiliary integrators (``zx`` and
        ``alpha_hat`` of eqs. 22 and 32, ``zv`` of eq. 10) track the measured state and
        would see the whole jump of the measurement over the gap as an error: the next
        step re-anchors them on the new measurement as the ``measured`` start does at
        t = 0, but at the auxiliary errors the snapshot held (``sx = zx - x``,
        ``zeta = alpha_hat - alpha``; ``sv``) instead of 0.  So the observers' inputs, and
        the disturbance estimates they give, carry across the gap unchanged.
        ``x_last`` and ``sliding_last`` are the snapshot's last measurement and sliding
        variable.  The kernels' start adds the new measurement to what this leaves in
        the auxiliary states (0 for a fresh object)."""
        self._anchor = True

    def step(self, x, v, ex, evc, v_ff) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def kernel_records(self) -> tuple:
        """``(state, params)``: the records the step kernel updates and reads (a compiled
        loop over ticks calls the kernel on them)."""
        return self._state, self._params


class NoObserverProtocol(Protocol):
    """Consensus tracking with no observer: ``vr = -H - k ev`` (the baseline)."""

    def __init__(self, params: ProtocolParams, model: Model, shape):
        super().__init__(params, model, shape)
        self._kernel = kernels.Bound(kernels.none_step)

    def kernel_records(self) -> tuple:
        """No state: ``(None, scalars)``."""
        return None, self._protocol_scalars

    def step(self, x, v, ex, evc, v_ff):
        self._started = True
        inp = self._inputs(x, v, ex, evc, v_ff)
        out = kernels.Outputs(np.empty(self.shape), np.empty(self.shape))
        self._kernel(inp, self._protocol_scalars, out)
        self.command, self.sliding = out
        return self.command


class Theorem7Protocol(Protocol):
    """SMESO-based protocol for matched uncertainties, eqs. (7)-(16)."""

    _arrays = ("zv",)
    _children = ("observer",)

    def __init__(self, params: ProtocolParams, model: Model, shape):
        super().__init__(params, model, shape)
        p = params
        self.observer = Smeso(p.eso_x, p.smdob_x, p.rate_hz, self.shape, p.scheme, p.eso_sign, p.observer_substeps)
        self.zv = np.zeros(self.shape)  # updated in place only (the state record holds it)
        o = self.observer
        self._state = kernels.Theorem7State(self.zv, o.kernel_state)
        self._params = kernels.Theorem7Params(self._protocol_scalars, o.kernel_params)
        self._kernel = kernels.Bound(kernels.theorem7_step)

    def bridge(self, x_last, sliding_last) -> None:
        super().bridge(x_last, sliding_last)
        self.zv -= sliding_last  # sv = zv - ev, eq. (11): the start adds the new ev

    def step(self, x, v, ex, evc, v_ff):
        start = self._start()
        inp = self._inputs(x, v, ex, evc, v_ff)
        out = kernels.Outputs(np.empty(self.shape), np.empty(self.shape))
        self._kernel(inp, self._state, self._params, start, out)
        self.command, self.sliding = out
        return self.command


class Theorem11Protocol(Protocol):
    """SMDOB-based protocol for matched and unmatched uncertainties with saturation, eqs. (22)-(33)."""

    _arrays = ("zx", "alpha_hat")
    _children = ("observer_x", "observer_alpha")

    def __init__(self, params: ProtocolParams, model: Model, shape):
        super().__init__(params, model, shape)
        p = params
        self.observer_x = Smeso(p.eso_x, p.smdob_x, p.rate_hz, self.shape, p.scheme, p.eso_sign, p.observer_substeps)
        self.observer_alpha = Smeso(
            p.eso_alpha, p.smdob_alpha, p.rate_hz, self.shape, p.scheme, p.eso_sign, p.observer_substeps
        )
        self.zx = np.zeros(self.shape)  # zx, alpha_hat: updated in place only (the state
        self.alpha_hat = np.zeros(self.shape)  # record holds them)
        self.dh_hat = np.zeros(self.shape)
        ox, oa = self.observer_x, self.observer_alpha
        self._state = kernels.Theorem11State(self.zx, self.alpha_hat, ox.kernel_state, oa.kernel_state)
        self._params = kernels.Theorem11Params(self._protocol_scalars, ox.kernel_params, oa.kernel_params)
        self._kernel = kernels.Bound(kernels.theorem11_step)

    def bridge(self, x_last, sliding_last) -> None:
        super().bridge(x_last, sliding_last)
        self.zx -= x_last  # sx = zx - x, eq. (23): the start adds the new x
        self.alpha_hat -= sliding_last  # zeta = alpha_hat - alpha, eq. (32): and the new alpha

    def step(self, x, v, ex, evc, v_ff):
        start = self._start()
        inp = self._inputs(x, v, ex, evc, v_ff)
        out = kernels.Theorem11Outputs(np.empty(self.shape), np.empty(self.shape), np.empty(self.shape))
        self._kernel(inp, self._state, self._params, start, out)
        self.command, self.sliding, self.dh_hat = out
        return self.command


def _stretched(record, n: int):
    """A kernels' record (nested named tuples) with every field ``h`` times ``n`` (anything
    else, ``None`` included, as it is)."""
    if not hasattr(record, "_fields"):
        return record
    return type(record)(*(v * n if f == "h" else _stretched(v, n) for f, v in zip(record._fields, record)))


def crossing(periods: int, most: int) -> tuple[tuple[int, int], ...]:
    """``periods`` crossed in at most ``most`` steps: ``(stride, count)`` pairs, ``count``
    steps of ``stride`` periods each, in order.  One period a step while they fit; past
    that, exactly ``most`` steps of two neighbouring strides (``q + 1`` periods, then ``q``)."""
    most = max(1, most)
    if periods <= 0:
        return ()
    if periods <= most:
        return ((1, periods),)
    q, r = divmod(periods, most)
    return tuple((stride, count) for stride, count in ((q + 1, r), (q, most - r)) if count)


def crossed(periods: int, most: int, *objects) -> Iterator[int]:
    """The steps of a :func:`crossing` of ``periods``: before each, the step objects
    ``objects`` (their ``stride``) are put in its stride, and it yields the periods crossed
    at the step's end, from the first step's stride to ``periods``."""
    j = 0
    for stride, count in crossing(periods, most):
        with contextlib.ExitStack() as strides:
            for obj in objects:
                strides.enter_context(obj.stride(stride))
            for _ in range(count):
                j += stride
                yield j


def make_protocol(params: ProtocolParams, model: Model, shape) -> Protocol:
    cls = {"theorem11": Theorem11Protocol, "theorem7": Theorem7Protocol, "none": NoObserverProtocol}
    return cls[params.protocol](params, model, shape)
