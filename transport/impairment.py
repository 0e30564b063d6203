"""Message-level network impairment: delay, jitter, loss, burst loss, duplication, reordering.

Linux netem is not available on these machines, so the project injects impairment
itself, seeded and logged (issue 4; this module is its first part, the models).  A
:class:`Channel` is one directed edge (sensor to controller, neighbour link, command,
leader link); ``send(t, seq)`` says when, if ever, each copy of that message arrives:

- delay ``delay_s`` plus jitter, uniform on ``[-jitter_s, jitter_s]`` or normal with
  standard deviation ``jitter_s``, truncated at zero;
- Bernoulli loss with probability ``loss``;
- Gilbert-Elliott burst loss: a two-state Markov chain stepped once per message, good to
  bad with probability ``p``, bad to good with ``r``, losing with ``loss_good`` or
  ``loss_bad``; its long-run loss rate is ``(r loss_good + p loss_bad) / (p + r)``;
- duplication with probability ``duplicate`` (the copy gets its own delay);
- reordering on or off: off, no message arrives before one sent earlier on the channel.

The same objects serve virtual time and the wall clock: times are plain seconds.  Every
decision is logged as an :class:`Event`, and one seed makes a channel repeatable.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numpy as np

JITTER_KINDS = ("uniform", "normal")


def _prob(name: str, value) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or not 0.0 <= value <= 1.0
    ):
        raise ValueError(f"{name}: expected a probability in [0, 1], got {value!r}")
    return float(value)


def _nonneg(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")
    return float(value)


@dataclass(frozen=True, slots=True)
class GilbertElliott:
    p: float  # good -> bad, per message
    r: float  # bad -> good, per message
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self):
        for name in ("p", "r", "loss_good", "loss_bad"):
            _prob(f"gilbert_elliott.{name}", getattr(self, name))
        if self.p + self.r == 0:
            raise ValueError("gilbert_elliott: p and r cannot both be 0 (the chain never moves)")

    @property
    def stationary_loss(self) -> float:
        """Long-run loss rate: bad-state share ``p / (p + r)``, weighted by each state's loss."""
        return (self.r * self.loss_good + self.p * self.loss_bad) / (self.p + self.r)


@dataclass(frozen=True, slots=True)
class ChannelModel:
    delay_s: float = 0.0
    jitter_s: float = 0.0
    jitter: str = "uniform"
    loss: float = 0.0
    burst: GilbertElliott | None = None
    duplicate: float = 0.0
    reorder: bool = False

    def __post_init__(self):
        _nonneg("delay_s", self.delay_s)
        _nonneg("jitter_s", self.jitter_s)
        if self.jitter not in JITTER_KINDS:
            raise ValueError(f"jitter: expected one of {JITTER_KINDS}, got {self.jitter!r}")
        _prob("loss", self.loss)
        _prob("duplicate", self.duplicate)
        if not isinstance(self.reorder, bool):
            raise ValueError(f"reorder: expected true or false, got {self.reorder!r}")

    @property
    def ideal(self) -> bool:
        return (
            self.delay_s == 0 and self.jitter_s == 0 and self.loss == 0 and self.burst is None and self.duplicate == 0
        )


@dataclass(frozen=True, slots=True)
class Event:
    """One decision about one message: ``what`` is ``delivered``, ``duplicated`` or ``lost``."""

    channel: str
    seq: int
    sent: float
    what: str
    arrives: float | None


_BLOCK = 4096  # decisions drawn per block


def _gilbert_elliott_loop(u_move, u_loss, p, r, loss_good, loss_bad, bad):  # pragma: no cover - compiled
    """Step the two-state chain once per message; returns the losses and the last state."""
    lost = np.empty(u_move.size, dtype=np.bool_)
    for i in range(u_move.size):
        bad = (u_move[i] >= r) if bad else (u_move[i] < p)
        lost[i] = u_loss[i] < (loss_bad if bad else loss_good)
    return lost, bad


def _arrivals_loop(times, lost, d1, d2, dup, last, reorder):  # pragma: no cover - compiled
    """Arrivals of messages sent at ``times`` (NaN: lost; the copy's also when none) and the
    latest arrival.  Without ``reorder`` each is no earlier than any before it (a message
    first, then its copy), from ``last`` on: :func:`_arrivals_numpy` in one pass."""
    n = times.size
    a1, a2 = np.empty(n), np.empty(n)
    for i in range(n):
        if lost[i]:
            a1[i] = a2[i] = np.nan
            continue
        a1[i] = times[i] + d1[i]
        a2[i] = times[i] + d2[i] if dup[i] else np.nan
        if not reorder:  # a NaN (never, from valid inputs) stays NaN, as np.fmax skips it
            if a1[i] == a1[i]:
                last = max(last, a1[i])
                a1[i] = last
            if a2[i] == a2[i]:
                last = max(last, a2[i])
                a2[i] = last
    return a1, a2, last


def _arrivals_numpy(times, lost, d1, d2, dup, last, reorder):
    """:func:`_arrivals_loop` in array operations: the interpreted kernels' version."""
    a1 = np.where(lost, np.nan, times + d1)
    a2 = np.where(lost | ~dup, np.nan, times + d2)
    if not reorder:  # nothing overtakes what was sent before
        both = np.empty(2 * times.size + 1)
        both[0] = last
        both[1::2], both[2::2] = a1, a2
        run = np.fmax.accumulate(both)  # the latest arrival so far, NaN skipped
        a1 = np.where(np.isnan(a1), np.nan, run[1::2])
        a2 = np.where(np.isnan(a2), np.nan, run[2::2])
        last = float(run[-1])
    return a1, a2, last


_compiled: dict = {}


def _kernel(loop, interpreted=None):
    """``loop`` compiled with numba where a process has loaded it already (the plant's, the
    simulators'), at its first use; elsewhere (a controller's, which never loads numba, the
    recorder's) ``interpreted`` if given (an array version), else ``loop`` as written: the
    same decisions either way (tested)."""
    mode = "compiled" if "numba" in sys.modules else "interpreted"
    fn = _compiled.get((loop, mode))
    if fn is None:
        if mode == "interpreted":
            fn = interpreted or loop
        else:
            import numba

            fn = numba.njit(cache=True)(loop)
        _compiled[loop, mode] = fn
    return fn


def _gilbert_elliott(*args):
    return _kernel(_gilbert_elliott_loop)(*args)


class Channel:
    """One directed edge with its own random stream (``np.random.default_rng(seed)``).

    The random decisions about the i-th message sent on the channel (lost or not, its
    delay, duplicated or not, the copy's delay) are drawn in blocks, the same numbers
    whatever the model's parameters, and do not depend on when a message is sent.  So
    :meth:`send` (one message, the wall-clock delay line of ``smdob run``) and
    :meth:`schedule` (many at once, the virtual network of ``smdob sim``) make the same
    decisions for the same seed, and two runs that differ only in, say, the loss rate
    see the same delays (common random numbers: a sweep's points differ by their
    parameters, not by their luck).
    """

    def __init__(self, name: str, model: ChannelModel, seed: int | np.random.SeedSequence):
        self.name, self.model = name, model
        self._rng = np.random.default_rng(seed)
        assert isinstance(self._rng.bit_generator, np.random.PCG64)  # _uniforms: one draw a double
        self._bad = False
        if model.burst is not None:  # the chain's loop loaded now, not at the first message
            b, none = model.burst, np.zeros(0)  # (inside a real-time loop, that was a stall)
            _gilbert_elliott(none, none, b.p, b.r, b.loss_good, b.loss_bad, False)
        self._last_arrival = -math.inf
        self._drawn = 0  # decisions drawn so far
        self._offset = 0  # the message the kept decisions start at
        self._used = 0  # messages sent so far
        self._lost = np.empty(0, dtype=bool)
        self._d1 = self._d2 = np.empty(0)
        self._dup = np.empty(0, dtype=bool)
        self._log_seq: list[np.ndarray] = []
        self._log_sent: list[np.ndarray] = []
        self._log_a1: list[np.ndarray] = []
        self._log_a2: list[np.ndarray] = []
        self._one: list[tuple] = []  # messages sent one at a time, not yet in the log arrays

    # -- decisions ---------------------------------------------------------------------
    def _uniforms(self, n: int, used: bool) -> np.ndarray | None:
        """``n`` numbers of [0, 1), or, when the model has no use for them, None and the
        stream moved past them: a double is one draw of the generator, so what is drawn
        next is the same either way (and so is every decision, whatever the parameters)."""
        if used:
            return self._rng.random(n)
        self._rng.bit_generator.advance(n)
        return None

    def _jitter(self, n: int, used: bool = True) -> np.ndarray | None:
        """``n`` delays: the delay plus the jitter's noise, truncated at zero; None when not
        ``used``.  A uniform noise is one draw a number and is skipped when unused or
        multiplied by zero; a normal one takes a varying number of draws, so it is drawn
        whatever its use, to keep the stream where the next numbers expect it."""
        m = self.model
        if m.jitter == "uniform":
            if not used or m.jitter_s == 0:
                self._uniforms(n, False)  # skipped, as a uniform of [0, 1) is
                return np.full(n, m.delay_s) if used else None  # delay + 0 * noise, exactly
            noise = self._rng.uniform(-1.0, 1.0, n)
        else:
            noise = self._rng.standard_normal(n)
            if not used:
                return None
        return np.maximum(0.0, m.delay_s + m.jitter_s * noise)  # truncated at zero

    def _draw(self, need: int) -> None:
        """Make sure decisions exist for the first ``need`` messages."""
        while self._drawn < need:
            # six numbers a message, in blocks, in this order, drawn or skipped (_uniforms)
            n, m = _BLOCK, self.model
            bursty, dup = m.burst is not None, m.duplicate > 0
            u_loss = self._uniforms(n, m.loss > 0)
            u_move, u_state = self._uniforms(n, bursty), self._uniforms(n, bursty)
            u_dup = self._uniforms(n, dup)
            d1 = self._jitter(n)
            d2 = self._jitter(n, dup)
            if d2 is None:  # no copies: a copy's delay is never read
                d2 = d1
            lost = u_loss < m.loss if u_loss is not None else np.zeros(n, dtype=bool)
            if bursty:
                b = m.burst
                burst, self._bad = _gilbert_elliott(u_move, u_state, b.p, b.r, b.loss_good, b.loss_bad, self._bad)
                lost |= burst
            keep = slice(self._used - self._offset, None)  # decisions already used are not kept
            self._lost = np.concatenate([self._lost[keep], lost])
            self._d1 = np.concatenate([self._d1[keep], d1])
            self._d2 = np.concatenate([self._d2[keep], d2])
            self._dup = np.concatenate([self._dup[keep], u_dup < m.duplicate if dup else np.zeros(n, dtype=bool)])
            self._offset = self._used
            self._drawn += n

    def _arrivals(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        n = times.size
        self._draw(self._used + n)
        lo = self._used - self._offset
        sel = slice(lo, lo + n)
        arrivals = _kernel(_arrivals_loop, _arrivals_numpy)
        a1, a2, last = arrivals(
            times, self._lost[sel], self._d1[sel], self._d2[sel], self._dup[sel], self._last_arrival, self.model.reorder
        )
        return a1, a2, float(last)

    def preview(self, times) -> tuple[np.ndarray, np.ndarray]:
        """What :meth:`schedule` would return for ``times``, without sending anything."""
        a1, a2, _ = self._arrivals(np.asarray(times, dtype=float))
        return a1, a2

    def schedule(self, times, seqs=None) -> tuple[np.ndarray, np.ndarray]:
        """Arrival times of the next ``len(times)`` messages, sent at ``times`` (non-decreasing):
        ``(first, copy)``, NaN where a message was lost or not duplicated."""
        times = np.asarray(times, dtype=float)
        n = times.size
        seqs = np.arange(self._used, self._used + n) if seqs is None else np.asarray(seqs, dtype=np.int64)
        a1, a2, self._last_arrival = self._arrivals(times)
        self._used += n
        self._flush()
        self._log_seq.append(seqs)
        self._log_sent.append(times)
        self._log_a1.append(a1)
        self._log_a2.append(a2)
        return a1, a2

    def send(self, t: float, seq: int) -> list[float]:
        """Arrival times of the copies of message ``seq`` sent at ``t`` (empty: lost).

        The same decisions and arithmetic as :meth:`schedule`, for one message, in plain
        Python: a few microseconds, which the delay lines of ``smdob run`` (one call per
        message received) need."""
        if self._used >= self._drawn:
            self._draw(self._used + 1)
        i = self._used - self._offset
        self._used += 1
        a1 = a2 = math.nan
        if not self._lost[i]:
            a1 = t + float(self._d1[i])
            if self._dup[i]:
                a2 = t + float(self._d2[i])
        if not self.model.reorder:
            if a1 == a1:
                a1 = self._last_arrival = max(a1, self._last_arrival)
            if a2 == a2:
                a2 = self._last_arrival = max(a2, self._last_arrival)
        self._one.append((seq, t, a1, a2))
        return [a for a in (a1, a2) if a == a]

    def _flush(self) -> None:
        if self._one:
            seq, sent, a1, a2 = zip(*self._one)
            self._log_seq.append(np.array(seq, dtype=np.int64))
            self._log_sent.append(np.array(sent, dtype=float))
            self._log_a1.append(np.array(a1, dtype=float))
            self._log_a2.append(np.array(a2, dtype=float))
            self._one = []

    # -- the log -----------------------------------------------------------------------
    def table(self) -> dict[str, np.ndarray]:
        """Every message sent: ``seq``, ``sent``, ``arrives`` and ``copy_arrives`` (NaN: lost / none)."""
        self._flush()
        cat = lambda parts, dtype: np.concatenate(parts) if parts else np.empty(0, dtype)
        return {
            "seq": cat(self._log_seq, np.int64),
            "sent": cat(self._log_sent, float),
            "arrives": cat(self._log_a1, float),
            "copy_arrives": cat(self._log_a2, float),
        }

    @property
    def events(self) -> list[Event]:
        """The log as one :class:`Event` per decision (a duplicated message gives two)."""
        tab, out = self.table(), []
        for seq, sent, a1, a2 in zip(
            tab["seq"].tolist(), tab["sent"].tolist(), tab["arrives"].tolist(), tab["copy_arrives"].tolist()
        ):
            if math.isnan(a1):
                out.append(Event(self.name, seq, sent, "lost", None))
                continue
            out.append(Event(self.name, seq, sent, "delivered", a1))
            if not math.isnan(a2):
                out.append(Event(self.name, seq, sent, "duplicated", a2))
        return out

    def realised(self) -> dict:
        """Loss rate and delay quantiles actually drawn, beside the configured ones."""
        tab = self.table()
        sent = int(tab["seq"].size)
        lost = int(np.isnan(tab["arrives"]).sum())
        d = np.concatenate([tab["arrives"] - tab["sent"], tab["copy_arrives"] - tab["sent"]])
        d = d[~np.isnan(d)]
        # the three quantiles from one partition (the same numbers as three calls, in 2/3 the time)
        p50, p99, top = (float(q) for q in np.percentile(d, [50, 99, 100])) if d.size else (None,) * 3
        return {
            "sent": sent,
            "lost": lost,
            "loss_rate": lost / sent if sent else None,
            "duplicated": int((~np.isnan(tab["copy_arrives"])).sum()),
            "delay_p50_s": p50,
            "delay_p99_s": p99,
            "delay_max_s": top,
        }


def log_table(channels) -> dict[str, np.ndarray]:
    """The logs of several channels in one table: ``link`` indexes ``link_names``, the
    other columns are those of :meth:`Channel.table`."""
    channels = list(channels)
    parts = [ch.table() for ch in channels]
    out = {
        "link_names": np.array([ch.name for ch in channels]),
        "link": np.concatenate([np.full(p["seq"].size, e, dtype=np.int32) for e, p in enumerate(parts)])
        if parts
        else np.zeros(0, np.int32),
    }
    for col in ("seq", "sent", "arrives", "copy_arrives"):
        out[col] = np.concatenate([p[col] for p in parts]) if parts else np.zeros(0)
    return out
