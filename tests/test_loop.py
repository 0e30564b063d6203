"""The fixed-rate loop's figures on simulated time, the sample-clocked loop's, the
process-usage figures, and the real-time verdict of a run."""

from __future__ import annotations

import pytest
from simtime import SimClock

from smdob.nodes.reports import REAL_TIME_MISS_LIMIT, real_time_verdict
from transport.loop import FixedRateLoop, SampleLoop
from transport.usage import ProcessUsage


def _run(work_s, ticks: int, rate_hz: float = 100.0) -> dict:
    """``ticks`` ticks whose work takes ``work_s(k)`` seconds of simulated time each."""
    clock = SimClock()
    loop = FixedRateLoop(rate_hz, clock=clock, sleep=clock.sleep)
    loop.start()
    for _ in range(ticks):
        k = loop.wait()
        clock.now += work_s(k)
    return loop.report()


def test_work_per_tick_is_the_time_from_waking_to_the_next_wait():
    r = _run(lambda k: 0.003 if k % 10 else 0.008, 200)
    assert r["work_p50_s"] == pytest.approx(0.003)
    assert r["work_p99_s"] == pytest.approx(0.008)
    assert r["missed"] == 0 and r["deadline_miss_fraction"] == 0.0


def test_work_longer_than_a_period_is_counted_as_missed_deadlines():
    # tick 50 works 2.5 periods, to t = 0.525 s: tick 51 is skipped (missed) and tick 52,
    # due at 0.52 s, still starts before tick 53's deadline, so it runs
    r = _run(lambda k: 0.025 if k == 50 else 0.001, 100)
    assert (
        r["missed"] == 1 and (r["ticks_run"], r["ticks_due"]) == (100, 101) and r["work_p50_s"] == pytest.approx(0.001)
    )


def _samples(arrivals, rate_hz: float = 1000.0, work_s: float = 0.0002) -> dict:
    """A sample-clocked loop fed ``(tick, arrival_s)`` pairs, working ``work_s`` after each."""
    clock = SimClock()
    loop = SampleLoop(rate_hz, clock=clock, sleep=clock.sleep)
    for k, at in arrivals:
        clock.now = at
        loop.arrived(k)
        clock.now += work_s
        loop.waiting()
    return loop.report()


def test_a_sample_clocked_loop_that_gets_every_sample_on_time_misses_nothing():
    r = _samples([(k, 0.0003 + k * 0.001) for k in range(500)])
    assert (r["ticks_due"], r["ticks_run"], r["missed"]) == (500, 500, 0)
    assert r["work_p50_s"] == pytest.approx(0.0002)  # from the arrival to the next wait, not the wait
    assert r["jitter_p99_s"] == pytest.approx(0.0, abs=1e-12)


def test_a_sample_clocked_loop_counts_the_ticks_it_never_saw_and_the_late_ones():
    ticks = [k for k in range(100) if k not in (10, 11, 40)]  # three samples never came
    arrivals = [(k, k * 0.001 + (0.0025 if k >= 70 else 0.0)) for k in ticks]  # a 2.5-period stall before 70
    r = _samples(arrivals)
    assert (r["ticks_due"], r["ticks_run"]) == (100, 97)
    assert r["missed"] == 3 + 1


def test_a_sample_clocked_loop_starts_at_its_senders_tick_and_goes_on_after_it_went_back():
    # a controller restarted at plant tick 3100; later the plant resumed from its snapshot, 80 ticks back
    first = [(k, k * 0.001) for k in range(3100, 3200)]
    back = [(k, 0.2 + k * 0.001) for k in range(3120, 3170)]
    r = _samples(first + back)
    assert (r["ticks_due"], r["ticks_run"], r["missed"]) == (150, 150, 0)


def test_process_usage_counts_this_process_cpu_and_memory():
    usage = ProcessUsage()
    x = 0
    for i in range(300_000):  # some CPU of our own
        x += i * i
    r = usage.report()
    assert r["cpu_user_s"] + r["cpu_system_s"] > 0 and r["cpu_per_s"] > 0
    assert r["peak_rss_mib"] >= 10 and (r["rss_mib"] is None or 0 < r["rss_mib"] <= r["peak_rss_mib"] + 1)


def test_real_time_verdict_names_the_worst_process():
    procs = {"plant": {"deadline_miss_fraction": 0.01}, "controller-2": {"deadline_miss_fraction": 0.3},
             "recorder": {"deadline_miss_fraction": None}}  # fmt: skip
    v = real_time_verdict(procs)
    assert v == {"real_time_ok": False, "worst_process": "controller-2", "worst_miss_fraction": 0.3}
    ok = real_time_verdict({"plant": {"deadline_miss_fraction": REAL_TIME_MISS_LIMIT}})
    assert ok["real_time_ok"] is True
    assert real_time_verdict({"plant": {"ticks_run": 5}})["real_time_ok"] is None  # lockstep: no loop
