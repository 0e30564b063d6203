"""Sensors and actuators of the followers: what a real agent's encoder, tachometer and drive do.

Not the paper's: the paper's plant (eq. 19) is read exactly and actuated at once, through
the saturation of eq. (20) alone.  This module is the project's model of hardware around
it, applied by :class:`plant_sim.plant.Plant` so that every engine (``smdob sim``, the
virtual networks, the plant process) reads and actuates the same way.

Sensor of follower i, component j, read at tick k (``d`` the delay in samples):

    x_m = Q_qx( x(k - d) + bias_x + n_x(i, j, k) ),   x(k - d) = x(0) for k < d

and the same for v; ``Q_q(y) = q * round(y / q)`` (no rounding without a quantum).  The
noise ``n`` is Gaussian with standard deviation ``sigma`` or uniform on
``[-sigma, sigma]``, a pure function of ``(seed, x or v, i, j, k)``: a counter-based
generator (splitmix64 over the counter k, keyed by the seed, the signal and the element),
so any engine, any process holding any subset of the followers, and any chunking of the
ticks draws the same values.

Drive of follower i, on the saturated command ``c = sat(vr)`` of eq. (20), in the order a
drive applies them: its dead band on the command it is given, the slew limit of its
reference, then the lag of the motor's current loop:

    c_db = sign(c) max(|c| - dead_band, 0)
    r_k  = r_{k-1} + clip(c_db - r_{k-1}, -rate_limit h, rate_limit h)
    u_k  = u_{k-1} + (1 - exp(-h / lag_s)) (r_k - u_{k-1})

``u_k`` is held over ``[t_k, t_k+1)`` (the lag's exact step response at the period's end,
sampled at the control rate), starting from rest (``r = u = 0``).

Clock of follower i's controller (its board's crystal), applied by the controller loops,
not the plant: with ``d = ppm 1e-6``, offset ``o`` and jitter ``J`` (seconds), its sample
instant j falls at plant time

    t_j = o + j T (1 + d) + J u(i, j),   u(i, j) uniform on [0, 1)

(``T`` the period; ``d > 0`` a slow clock, its period stretched), while its own clock reads
``j T`` there: its offset against the plant's is ``t_j - j T``, growing by ``d T`` a period.
``u`` is the same counter-based generator as the sensor noise (its own stream), so the real
loop and the virtual engines draw the same lateness.  A controller at instant t_j uses the
plant's newest sample, of tick ``floor(t_j / T)``, and the plant takes its command at its
first tick at or after t_j.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["NOISE_KINDS", "SensorModel", "ActuatorModel", "ClockModel", "ClockRecord", "Sensors", "Actuators",
           "unit_noise"]  # fmt: skip

NOISE_KINDS = ("gaussian", "uniform")

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_STREAMS = {"x": 1, "v": 2}  # the signals' streams; the second uniform of Box-Muller is stream + 8
_CLOCK_STREAM = 3  # the clocks' lateness


def _mix(z: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser on uint64 (wrapping arithmetic)."""
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


def _uniform01(seed: int, stream: int, ticks: np.ndarray, n: int, m: int) -> np.ndarray:
    """Uniforms in (0, 1), shape (len(ticks), n, m): splitmix64 of the tick keyed by
    (seed, stream, element)."""
    with np.errstate(over="ignore"):
        base = _mix(np.uint64(seed) * _GOLDEN + np.uint64(stream))
        elem = _mix(base ^ (np.arange(n * m, dtype=np.uint64).reshape(n, m) * _GOLDEN + _GOLDEN))
        z = _mix(elem[None] + ticks.astype(np.uint64)[:, None, None] * _GOLDEN)
    return ((z >> _S11).astype(np.float64) + 0.5) * 2.0**-53


def _uniform01_of(seed: int, stream: int, element: int, ticks: np.ndarray) -> np.ndarray:
    """:func:`_uniform01` of one element alone, shape (len(ticks),)."""
    with np.errstate(over="ignore"):
        base = _mix(np.uint64(seed) * _GOLDEN + np.uint64(stream))
        elem = _mix(base ^ (np.uint64(element) * _GOLDEN + _GOLDEN))
        z = _mix(elem + ticks.astype(np.uint64) * _GOLDEN)
    return ((z >> _S11).astype(np.float64) + 0.5) * 2.0**-53


def unit_noise(kind: str, seed: int, signal: str, ticks: np.ndarray, n: int, m: int) -> np.ndarray:
    """The unit noise of ``signal`` ('x' or 'v') at ``ticks``: N(0, 1) (Box-Muller) or U(-1, 1)."""
    s = _STREAMS[signal]
    u1 = _uniform01(seed, s, ticks, n, m)
    if kind == "uniform":
        return 2.0 * u1 - 1.0
    u2 = _uniform01(seed, s + 8, ticks, n, m)
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * math.pi * u2)


def _listed(value):
    return value if isinstance(value, float) else np.asarray(value).tolist()


@dataclass(frozen=True, eq=False)
class SensorModel:
    """``[sensors]``: per signal ('x', 'v') a noise level, a quantum (None: no rounding) and a
    bias, each a float or an (n, 1) / (n, m) array; the delay in samples and the seed."""

    kind: str = "gaussian"
    noise: dict = None  # signal -> float | array, >= 0
    quantum: dict = None  # signal -> float | array, > 0 (absent: no rounding)
    bias: dict = None  # signal -> float | array
    delay: int = 0
    seed: int = 0

    def start(self, y0: np.ndarray, chunk: int = 2048) -> Sensors:
        return Sensors(self, y0, chunk)

    def describe(self) -> dict:
        return {
            "kind": self.kind,
            "noise": {k: _listed(v) for k, v in (self.noise or {}).items()},
            "quantum": {k: _listed(v) for k, v in (self.quantum or {}).items()},
            "bias": {k: _listed(v) for k, v in (self.bias or {}).items()},
            "delay": self.delay,
            "seed": self.seed,
        }


class Sensors:
    """A :class:`SensorModel` running: the last ``delay + 1`` states and the noise of a chunk
    of ticks, drawn vectorised (a pure function of the tick, so the chunking changes nothing)."""

    def __init__(self, model: SensorModel, y0: np.ndarray, chunk: int):
        self.model = model
        _, self.n, self.m = y0.shape
        self.ring = np.repeat(np.array(y0, dtype=float)[None], model.delay + 1, axis=0)
        self.ring_tick = np.zeros(model.delay + 1, dtype=np.int64)  # the tick each slot holds (0: y0)
        self.y0 = np.array(y0, dtype=float)
        self._chunk = max(1, int(chunk))
        self._start = None
        self._noise = {}
        self.out = np.empty_like(self.y0)

    def restart(self, tick: int, y: np.ndarray) -> None:
        """A plant resumed at ``tick`` in state ``y``: the delay line holds that state."""
        self.ring[...] = y
        self.ring_tick[...] = tick
        self.y0 = np.array(y, dtype=float)

    def remember(self, tick: int, y: np.ndarray) -> None:
        slot = tick % self.ring.shape[0]
        self.ring[slot] = y
        self.ring_tick[slot] = tick

    def _noise_at(self, tick: int) -> dict:
        start = self._start
        if start is None or not (start <= tick < start + self._chunk):
            model = self.model
            ticks = np.arange(tick, tick + self._chunk, dtype=np.int64)
            self._noise = {
                s: unit_noise(model.kind, model.seed, s, ticks, self.n, self.m) * sigma
                for s, sigma in (model.noise or {}).items()
                if np.any(np.asarray(sigma) != 0)
            }
            self._start = start = tick
        return {s: table[tick - start] for s, table in self._noise.items()}

    def measure(self, tick: int, y: np.ndarray) -> np.ndarray:
        """``(x_m, v_m)`` stacked, (2, n, m), read at ``tick`` when the state is ``y``."""
        model = self.model
        self.remember(tick, y)
        past = tick - model.delay
        slot = past % self.ring.shape[0]
        src = self.ring[slot] if past >= 0 and self.ring_tick[slot] == past else self.y0
        out = self.out
        out[...] = src
        noise = self._noise_at(tick)
        for j, s in enumerate(("x", "v")):
            if model.bias and s in model.bias:
                out[j] += model.bias[s]
            if s in noise:
                out[j] += noise[s]
            if model.quantum and s in model.quantum:
                q = model.quantum[s]
                out[j] = np.round(out[j] / q) * q
        return out


@dataclass(frozen=True, eq=False)
class ActuatorModel:
    """``[actuators]``: dead band (>= 0), rate limit (> 0, units of u per second; None: none)
    and first-order lag time constant (>= 0 s; 0: none), each a float or an array."""

    lag_s: float | np.ndarray = 0.0
    rate_limit: float | np.ndarray | None = None
    dead_band: float | np.ndarray = 0.0

    def start(self, shape, rate_hz: float) -> Actuators:
        return Actuators(self, shape, rate_hz)

    def describe(self) -> dict:
        return {
            "lag_s": _listed(self.lag_s),
            "rate_limit": None if self.rate_limit is None else _listed(self.rate_limit),
            "dead_band": _listed(self.dead_band),
        }


class Actuators:
    """An :class:`ActuatorModel` running: the rate limiter's output ``r`` and the lag's ``u``."""

    def __init__(self, model: ActuatorModel, shape, rate_hz: float):
        self.model = model
        h = 1.0 / float(rate_hz)
        lag = np.asarray(model.lag_s, dtype=float)
        with np.errstate(divide="ignore"):
            self.alpha = np.where(lag > 0, -np.expm1(-h / np.where(lag > 0, lag, 1.0)), 1.0)
        self.no_lag = bool(np.all(lag <= 0))
        self.step_max = None if model.rate_limit is None else np.asarray(model.rate_limit, dtype=float) * h
        self.r = np.zeros(shape)
        self.u = np.zeros(shape)

    def apply(self, c: np.ndarray, commit: bool = True) -> np.ndarray:
        """The input held over the period for the saturated command ``c`` (eq. 20's output);
        ``commit=False`` leaves the drive's state as it was (a preview)."""
        db = self.model.dead_band
        out = np.sign(c) * np.maximum(np.abs(c) - db, 0.0) if np.any(np.asarray(db) != 0) else np.array(c, dtype=float)
        if self.step_max is not None:
            out = self.r + np.clip(out - self.r, -self.step_max, self.step_max)
        r = out
        u = r if self.no_lag else self.u + self.alpha * (r - self.u)
        if commit:
            self.r, self.u = r, u
        return u


@dataclass(frozen=True, eq=False)
class ClockModel:
    """``[clocks]``: per follower (n,) its controller clock's drift ``ppm`` (> -1e6), its
    ``offset_s`` (>= 0) and its ``jitter_s`` (in [0, T)); the jitter's ``seed``."""

    ppm: np.ndarray
    offset_s: np.ndarray
    jitter_s: np.ndarray
    seed: int = 0

    def stretch(self, i: int) -> float:
        """Follower i's period over the plant's: ``1 + d``."""
        return 1.0 + float(self.ppm[i]) * 1e-6

    def lateness(self, i: int, count: int) -> np.ndarray:
        """``J u(i, j)`` [s] for instants ``j = 0 .. count - 1``."""
        if self.jitter_s[i] == 0:
            return np.zeros(count)
        return float(self.jitter_s[i]) * _uniform01_of(self.seed, _CLOCK_STREAM, i, np.arange(count, dtype=np.int64))

    def instants(self, i: int, rate_hz: float, count: int) -> np.ndarray:
        """``t_j / T`` for ``j = 0 .. count - 1``: follower i's sample instants in the plant's
        periods (exactly ``j`` for an ideal clock)."""
        j = np.arange(count, dtype=np.float64)
        return float(self.offset_s[i]) * rate_hz + j * self.stretch(i) + self.lateness(i, count) * rate_hz

    def record(self, i: int, rate_hz: float, end_tick: int) -> ClockRecord:
        """What follower i's controller notes of its sampling (:class:`ClockRecord`)."""
        return ClockRecord(self, i, rate_hz, end_tick)

    def shared(self, agents) -> bool:
        """Whether the followers ``agents`` (0-based) have one clock (a process hosting them has one)."""
        a = list(agents)
        return all(bool(np.all(arr[a] == arr[a[0]])) for arr in (self.ppm, self.offset_s, self.jitter_s))

    def describe(self, i: int | None = None) -> dict:
        pick = (lambda a: a.tolist()) if i is None else (lambda a: float(a[i]))
        return {"ppm": pick(self.ppm), "offset_s": pick(self.offset_s), "jitter_s": pick(self.jitter_s),
                "seed": self.seed}  # fmt: skip


class ClockRecord:
    """What a controller's clock did to its sampling, noted instant by instant: the plant's
    tick of the sample it used, and the plant's clock there in periods (``t_j / T``, from an
    origin :meth:`report` is told), against its own clock's period ``j``.  Instants on a
    sample of the plant's end tick or later (the run is over) are not noted.  Keeps no
    history: a few numbers, and the last ``WINDOW`` leads.

    A sample's lead is its tick minus ``j``: the plant's periods its clock is ahead.  A
    sample that came late to an instant leads less, never more, so each end of the run is
    read as the largest lead of ``WINDOW`` instants: the first ones, and those up to the
    first on the plant's last sample (the instants a stall of the plant's left on it do not
    count)."""

    WINDOW = 8

    def __init__(self, model: ClockModel, i: int, rate_hz: float, end_tick: int):
        self.model, self.i, self.period, self.end_tick = model, i, 1.0 / rate_hz, end_tick
        self.first: tuple | None = None  # (j, sample tick, phase) of the first instant noted
        self.last: tuple | None = None  # and of the last
        self.newest: tuple | None = None  # (j, sample tick) of the first instant on the newest sample
        self.instants = self.reused = self.skipped = 0
        self.leads = [0] * self.WINDOW  # the last WINDOW leads, by instant modulo WINDOW
        self.lead_start = self.lead_end = 0

    def note(self, j: int, sample_tick: int, plant_periods: float) -> None:
        if sample_tick >= self.end_tick:
            return
        n, lead = self.instants, sample_tick - j
        if self.last is not None:
            gap = sample_tick - self.last[1]
            self.reused += gap == 0
            self.skipped += max(0, gap - 1)
        self.leads[n % self.WINDOW] = lead
        recent = self.leads if n >= self.WINDOW else self.leads[: n + 1]
        if n < self.WINDOW:
            self.lead_start = max(recent)
        if self.last is None or sample_tick != self.last[1]:
            self.newest = (j, sample_tick)
            self.lead_end = max(recent)
        self.last = (j, sample_tick, plant_periods - j)
        if self.first is None:
            self.first = self.last
        self.instants += 1

    def report(self, origin: float = 0.0) -> dict:
        """``offset_*_s``: the plant's clock minus its own at its first and last instant (the
        plant's tick 0 at ``origin`` periods of the noted times);
        ``drift_s`` their difference, ``model_drift_s`` the model's (``d T`` a period);
        ``plant_ticks`` the plant's ticks from its first sample's to its last's, ``own_ticks``
        its own periods from its first instant to the first on that last sample;
        ``missing_periods`` how much the samples' lead grew from the start to the end (see
        the class; negative: extra periods); samples the plant published that it never used,
        and instants on a sample used already."""
        out = {**self.model.describe(self.i), "instants": self.instants}
        if self.first is None:
            return out
        (j0, k0, p0), (j1, _, p1), h = self.first, self.last, self.period
        (jn, kn) = self.newest
        return {
            **out,
            "plant_ticks": kn - k0 + 1,
            "own_ticks": jn - j0 + 1,
            "missing_periods": self.lead_end - self.lead_start,
            "samples_skipped": self.skipped,
            "samples_reused": self.reused,
            "offset_start_s": (p0 - origin) * h,
            "offset_end_s": (p1 - origin) * h,
            "drift_s": (p1 - p0) * h,
            "model_drift_s": (j1 - j0) * h * float(self.model.ppm[self.i]) * 1e-6,
        }
