"""The plant process's fallback count (its report's ``fallback_ticks``, summary.json's
``timing.fallback_ticks``) is the periods its telemetry marks as on the safe command
(summary.json's ``transport.recording.fallback_ticks``), stalls included: a period integrated
after a stall holds what the tick before it decided, and is counted as such.  The loop runs on
simulated time; the session is a real zenoh one that connects to nothing."""

from __future__ import annotations

import pathlib

import numpy as np
from simtime import SimClock

from smdob.nodes.plant import PlantProcess, _real_time_ticks
from smdob.scenario import load
from transport.loop import FixedRateLoop
from transport.node import Node

PAPER = pathlib.Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"


def test_the_periods_integrated_after_a_stall_are_counted_as_their_rows_say():
    sc = load(PAPER, ["controller.rate_hz=100", "duration_s=0.5"])
    ticks, clock = sc.ticks, SimClock()
    node = Node("plant", "fallback-test")
    try:
        proc = PlantProcess(sc, node)
        proc.prepare(lockstep=False)
        rows = []
        record = proc.record
        proc.record = lambda fallback, u=None: (rows.append(fallback.copy()), record(fallback, u))
        polls = node.inbox.poll

        def poll_then_stall():  # tick 20's poll is held up for 7 periods
            polls()
            if proc.plant.tick == 20:
                clock.sleep(7.5 / sc.rate_hz)

        node.inbox.poll = poll_then_stall
        loop = FixedRateLoop(sc.rate_hz, clock=clock, sleep=clock.sleep)
        _real_time_ticks(proc, loop, ticks, None)
    finally:
        node.close()
    assert loop.missed >= 5 and len(rows) == ticks  # one row a period, the stalled ones too
    recorded = np.sum(rows, axis=0)
    assert recorded.tolist() == [ticks] * sc.n  # no controller: every period on the safe command
    assert proc.fallback_ticks.tolist() == recorded.tolist()
