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
from dataclasses import dataclass

import numpy as np

JITTER_KINDS = ("uniform", "normal")


def _prob(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not 0.0 <= value <= 1.0:
        raise ValueError(f"{name}: expected a probability in [0, 1], got {value!r}")
    return float(value)


def _nonneg(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")
    return float(value)


@dataclass(frozen=True, slots=True)
class GilbertElliott:
    p: float            # good -> bad, per message
    r: float            # bad -> good, per message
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
        return (self.delay_s == 0 and self.jitter_s == 0 and self.loss == 0 and self.burst is None
                and self.duplicate == 0)


@dataclass(frozen=True, slots=True)
class Event:
    """One decision about one message: ``what`` is ``delivered``, ``duplicated`` or ``lost``."""

    channel: str
    seq: int
    sent: float
    what: str
    arrives: float | None


class Channel:
    """One directed edge with its own random stream (``np.random.default_rng(seed)``)."""

    def __init__(self, name: str, model: ChannelModel, seed: int | np.random.SeedSequence):
        self.name, self.model = name, model
        self._rng = np.random.default_rng(seed)
        self._bad = False
        self._last_arrival = -math.inf
        self.events: list[Event] = []

    def _delay(self) -> float:
        m = self.model
        if m.jitter_s == 0:
            return m.delay_s
        if m.jitter == "uniform":
            d = m.delay_s + self._rng.uniform(-m.jitter_s, m.jitter_s)
        else:
            d = m.delay_s + self._rng.normal(0.0, m.jitter_s)
        return max(0.0, d)                          # truncated at zero

    def _lost(self) -> bool:
        m = self.model
        lost = m.loss > 0 and self._rng.random() < m.loss
        if m.burst is not None:
            b = m.burst
            self._bad = (self._rng.random() >= b.r) if self._bad else (self._rng.random() < b.p)
            lost = (self._rng.random() < (b.loss_bad if self._bad else b.loss_good)) or lost
        return lost

    def _arrival(self, t: float) -> float:
        arrives = t + self._delay()
        if not self.model.reorder:
            arrives = max(arrives, self._last_arrival)   # nothing overtakes what was sent before
        self._last_arrival = max(self._last_arrival, arrives)
        return arrives

    def send(self, t: float, seq: int) -> list[float]:
        """Arrival times of the copies of message ``seq`` sent at ``t`` (empty: lost)."""
        if self._lost():
            self.events.append(Event(self.name, seq, t, "lost", None))
            return []
        times = [self._arrival(t)]
        self.events.append(Event(self.name, seq, t, "delivered", times[0]))
        if self.model.duplicate > 0 and self._rng.random() < self.model.duplicate:
            times.append(self._arrival(t))
            self.events.append(Event(self.name, seq, t, "duplicated", times[1]))
        return times

    def realised(self) -> dict:
        """Loss rate and delay quantiles actually drawn, beside the configured ones."""
        sent = sum(1 for e in self.events if e.what != "duplicated")
        lost = sum(1 for e in self.events if e.what == "lost")
        delays = np.array([e.arrives - e.sent for e in self.events if e.arrives is not None])
        q = (lambda p: float(np.percentile(delays, p)) if delays.size else None)
        return {"sent": sent, "lost": lost, "loss_rate": lost / sent if sent else None,
                "delay_p50_s": q(50), "delay_p99_s": q(99), "delay_max_s": q(100)}
