"""Control protocols: Theorem 7 (eq. 16), Theorem 11 (eqs. 22-33) and a no-observer baseline.

A protocol is a fixed-rate step object for one agent or a batch of agents.  It knows
nothing of the graph: the caller hands it, per agent, the consensus brackets

    ex_i  = sum_j a_ij (x_i - x_j) + b_i (x_i - x0)      (eqs. 7, 29)
    evc_i = sum_j a_ij (v_i - v_j) + b_i (v_i - v0)      (eqs. 9, 31)

and the leader-velocity feedforward ``v_ff`` (v0 itself, or the follower's own
estimate of it), so the same object serves the in-process batch and a controller
alone in its process.  ``model(x, v)`` is the known drift ``f_i`` of eq. (4).
The per-element arithmetic, with its equation numbers, is the C core's
(``controller/core/smdob.c``), in the build ``params.precision`` names: with ``float``
the states, the inputs (rounded to float32 as they enter) and the outputs are float32; a
float32 command is an exact double for the plant.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

import numpy as np

from .binding import PROTOCOLS, ProtocolScalars, core_of, protocol_record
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

    A subclass names its step in the core (``name``, a row of ``smdob_protocols``), its
    state arrays in the order of the core's state struct (``state_arrays()``) and its
    observers (``observers``); the step itself is the core's.
    """

    name = ""  # the core's protocol (controller/core/smdob.c, smdob_protocols)
    unmatched = False  # whether the step writes an unmatched estimate dh_hat
    threads = 1  # how many threads share a step's rows (the values are the same for any number)
    _scalars = ("_started",)

    def __init__(self, params: ProtocolParams, model: Model, shape):
        self.params = params
        self.model = model
        self.shape = check_shape(shape)
        _, self.core, self.dtype = core_of(params.precision)
        self.h = params.h
        self._eta = float(params.eta)
        self._k = float(params.k)
        self._protocol_scalars = ProtocolScalars(self._eta, self._k, float(self.h))
        self._kind, n_state = PROTOCOLS[self.name]
        self._started = False
        self._anchor = False  # the next step re-anchors the auxiliary states (bridge)
        self.command = np.zeros(self.shape, self.dtype)
        self.sliding = np.zeros(self.shape, self.dtype)
        self.dh_hat = np.zeros(self.shape, self.dtype) if self.unmatched else None
        self.observers: tuple[Smeso, ...] = self._observers(params)
        self._states = self.state_arrays()
        if len(self._states) != n_state:
            raise TypeError(f"{type(self).__name__}: {len(self._states)} state arrays, {self.name} has {n_state}")
        self._record = self.record()

    def _observers(self, params: ProtocolParams) -> tuple[Smeso, ...]:
        return ()

    def state_arrays(self) -> tuple[np.ndarray, ...]:
        """The arrays the core's step updates, in its state struct's field order."""
        return ()

    def record(self, n: int = 1) -> bytes:
        """The core's parameter record for a step of ``n`` periods."""
        return protocol_record(self._protocol_scalars, tuple(o.params for o in self.observers), n, self.core)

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
        """Inside, each step is ``n`` periods long: the core's record with ``n h`` for
        ``h``, over the same state (a restarted controller crossing its gap in fewer steps,
        :func:`crossing`; not in the paper).  As before on leaving."""
        record, self._record = self._record, self.record(n)
        try:
            yield
        finally:
            self._record = record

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
        variable.  The core's start adds the new measurement to what this leaves in
        the auxiliary states (0 for a fresh object)."""
        self._anchor = True

    def step(self, x, v, ex, evc, v_ff) -> np.ndarray:
        """One period on the states and brackets of every agent; returns the command."""
        start = self._start()
        shape, dt = self.shape, self.dtype
        x, v = as_input("x", x, shape, dt), as_input("v", v, shape, dt)
        fx = as_input("model(x, v)", self.model(x, v), shape, dt)  # f_i of eq. (4) on the rounded x, v
        ex, evc = as_input("ex", ex, shape, dt), as_input("evc", evc, shape, dt)
        v_ff = as_input("v_ff", v_ff, shape, dt)
        command, sliding = np.empty(shape, dt), np.empty(shape, dt)
        dh_hat = np.empty(shape, dt) if self.unmatched else None
        self.core.protocol_rows(
            self._kind,
            self._record,
            self._states,
            x,
            v,
            ex,
            evc,
            v_ff,
            fx,
            start,
            command,
            sliding,
            dh_hat,
            0,
            shape[0],
            self.threads,
        )
        self.command, self.sliding = command, sliding
        if dh_hat is not None:
            self.dh_hat = dh_hat
        return command


class NoObserverProtocol(Protocol):
    """Consensus tracking with no observer: ``vr = -H - k ev`` (the baseline)."""

    name = "none"


class Theorem7Protocol(Protocol):
    """SMESO-based protocol for matched uncertainties, eqs. (7)-(16)."""

    name = "theorem7"
    _arrays = ("zv",)
    _children = ("observer",)

    def _observers(self, p: ProtocolParams) -> tuple[Smeso, ...]:
        self.observer = Smeso(
            p.eso_x, p.smdob_x, p.rate_hz, self.shape, p.scheme, p.eso_sign, p.observer_substeps, p.precision
        )
        self.zv = np.zeros(self.shape, self.dtype)  # auxiliary state of eq. (10), updated in place only
        return (self.observer,)

    def state_arrays(self):
        return (self.zv, *self.observer.states)  # smdob_theorem7_state

    def bridge(self, x_last, sliding_last) -> None:
        super().bridge(x_last, sliding_last)
        self.zv -= sliding_last  # sv = zv - ev, eq. (11): the start adds the new ev


class Theorem11Protocol(Protocol):
    """SMDOB-based protocol for matched and unmatched uncertainties with saturation, eqs. (22)-(33)."""

    name = "theorem11"
    unmatched = True
    _arrays = ("zx", "alpha_hat")
    _children = ("observer_x", "observer_alpha")

    def _observers(self, p: ProtocolParams) -> tuple[Smeso, ...]:
        args = (p.rate_hz, self.shape, p.scheme, p.eso_sign, p.observer_substeps, p.precision)
        self.observer_x = Smeso(p.eso_x, p.smdob_x, *args)  # on sx, eqs. (24), (26)
        self.observer_alpha = Smeso(p.eso_alpha, p.smdob_alpha, *args)  # on zeta, eq. (32)
        self.zx = np.zeros(self.shape, self.dtype)  # auxiliary states of eqs. (22) and (32), updated in place only
        self.alpha_hat = np.zeros(self.shape, self.dtype)
        return (self.observer_x, self.observer_alpha)

    def state_arrays(self):
        # smdob_theorem11_state
        return (self.zx, self.alpha_hat, *self.observer_x.states, *self.observer_alpha.states)

    def bridge(self, x_last, sliding_last) -> None:
        super().bridge(x_last, sliding_last)
        self.zx -= x_last  # sx = zx - x, eq. (23): the start adds the new x
        self.alpha_hat -= sliding_last  # zeta = alpha_hat - alpha, eq. (32): and the new alpha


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


def protocol_classes() -> dict[str, type[Protocol]]:
    """Every protocol class with a step in the core, by the core's name."""
    found, todo = {}, [Protocol]
    while todo:
        for cls in todo.pop().__subclasses__():
            todo.append(cls)
            if cls.name in PROTOCOLS:
                found[cls.name] = cls
    return found


def make_protocol(params: ProtocolParams, model: Model, shape) -> Protocol:
    return protocol_classes()[params.protocol](params, model, shape)
