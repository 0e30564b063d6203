"""The fixed-rate loop of a controller on its own clock (``controller.clock = "timer"``):
its start, phase-locked to the plant's samples, and with ``[clocks]`` the clock it keeps
(:class:`plant_sim.hardware.ClockModel`) and what it notes of its sampling."""

from __future__ import annotations

import math
import time

from transport.loop import FixedRateLoop
from transport.node import Node

from ..scenario import Scenario


def phase_locked_start(node: Node, own_key: str, period: float, timeout: float, offset: float = 0.0) -> float | None:
    """The loop's first deadline: just after a measurement arrives (and ``offset`` later: a
    ``[clocks]`` offset), in ``time.perf_counter`` time.

    The plant publishes at its own fixed rate on the same clock, so a controller whose
    ticks fall ``margin`` after the plant's samples arrive uses each one fresh instead
    of up to a period late (at 100 Hz that is 8 ms of waiting saved).  The plant starts
    only when every process is ready, so the first sample may take a while; ``None``
    (start now) when none comes within ``timeout``.
    """
    margin = min(0.5 * period, 0.002)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not node.stop.is_set():
        node.inbox.poll()
        item = node.inbox.latest(own_key)
        if item is not None:
            arrival_perf = time.perf_counter() - (time.time_ns() - item[1]) / 1e9
            return arrival_perf + margin + offset
        time.sleep(min(period, 0.001))
    return time.perf_counter() + offset if offset else None


class PlantClock:
    """The plant's clock as a controller process sees it: the plant's loop keeps absolute
    deadlines on this host's clock, so its tick k falls at ``E + k T``; a sample's stamp is
    that deadline plus the plant's own lateness, never less, so ``E`` is the least
    ``stamp - k T`` of the samples seen.  :meth:`note` gives the record each tick of the
    process's own clock: its deadline, in the plant's periods from the first sample's
    ``stamp - k T`` (the report's origin is ``E`` there)."""

    def __init__(self, record, rate_hz: float):
        self.record, self.period_ns = record, 1e9 / rate_hz
        self.first_ns: float | None = None
        self.epoch_ns = math.inf

    def note(self, loop: FixedRateLoop, k: int, msg) -> None:
        """Tick k of the loop's own clock, on the newest sample ``msg`` (a late wake-up of
        this process is not its clock's: the tick's deadline counts)."""
        start_ns = msg.stamp_ns - msg.tick * self.period_ns
        if self.first_ns is None:
            self.first_ns = start_ns
        self.epoch_ns = min(self.epoch_ns, start_ns)
        deadline_ns = time.time_ns() - (time.perf_counter() - loop.due(k)) * 1e9
        self.record.note(k, msg.tick, (deadline_ns - self.first_ns) / self.period_ns)

    def report(self) -> dict:
        origin = 0.0 if self.first_ns is None else (self.epoch_ns - self.first_ns) / self.period_ns
        return self.record.report(origin)


def own_loop(sc: Scenario, i: int) -> tuple[FixedRateLoop, PlantClock | None]:
    """The process's fixed-rate loop, on follower i's clock with ``[clocks]`` (its period
    stretched, each deadline late by its jitter's draw: the run's ticks and 1 s more drawn
    before the loop, then again from the first), and what notes its sampling against the
    plant's clock (:class:`plant_sim.hardware.ClockRecord`; None without ``[clocks]``)."""
    if sc.clocks is None:
        return FixedRateLoop(sc.rate_hz), None
    c = sc.clocks
    lateness = c.lateness(i, sc.ticks + int(sc.rate_hz))
    loop = FixedRateLoop(sc.rate_hz, stretch=c.stretch(i), lateness=lateness)
    return loop, PlantClock(c.record(i, sc.rate_hz, sc.ticks), sc.rate_hz)
