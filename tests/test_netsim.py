"""smdob sim over an impaired virtual network (issue 4)."""

from __future__ import annotations

import math
import pathlib

import numpy as np
import pytest
from compare import assert_same_runs

from controller import Graph
from smdob.scenario import ScenarioError, load
from smdob.sim.network import event_table, report, simulate_network, simulate_network_reference
from smdob.sim.runner import simulate

PAPER = pathlib.Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"


@pytest.mark.parametrize("precision", ["double", "float"])
def test_an_ideal_virtual_network_computes_exactly_what_smdob_sim_computes(precision):
    sc = load(PAPER, ["duration_s=2", "network.seed=3", f"controller.precision={precision}"])
    ours, (net, _) = simulate(sc), simulate_network(sc)
    assert_same_runs(ours, net)


@pytest.mark.parametrize(
    "over",
    [
        # losses and duplicates: followers start late, at different ticks
        [
            "network.default.loss=0.3",
            "network.default.delay_ms=7",
            "network.default.jitter_ms=4",
            "network.default.duplicate=0.2",
        ],
        # reordering, large jitter, a short timeout: stale neighbours dropped, idle steps, the watchdog
        [
            "network.default.loss=0.5",
            "network.default.delay_ms=30",
            "network.default.jitter_ms=40",
            "network.default.reorder=true",
            "controller.stale_timeout_s=0.02",
            "network.seed=5",
        ],
        # burst loss with the hold policy, Theorem 7 with the leader's velocity broadcast
        [
            "network.default.burst.p=0.02",
            "network.default.burst.r=0.05",
            "controller.stale_timeout_s=0.01",
            "controller.stale_policy=hold",
            "controller.leader_velocity=broadcast",
            "controller.protocol=theorem7",
        ],
        # the no-observer baseline, per-edge overrides
        [
            "controller.protocol=none",
            'network.edge."neighbour:2->1".loss=0.9',
            'network.edge."command:3->plant".delay_ms=40',
            "controller.stale_timeout_s=0.01",
        ],
        # the float build of the core: the samples and the stale rows' gains rounded as they enter
        [
            "network.default.loss=0.5",
            "network.default.delay_ms=30",
            "network.default.jitter_ms=40",
            "controller.stale_timeout_s=0.02",
            "controller.precision=float",
        ],
    ],
)
def test_the_fast_virtual_network_computes_what_the_controllers_own_code_computes(over):
    """simulate_network schedules every link up front and steps the batch; the reference
    sends message by message through smdob.follower.Follower, the code the zenoh
    controllers run.  Bit for bit the same, impaired."""
    sc = load(PAPER, ["duration_s=1.5", *over])
    fast, record = simulate_network(sc)
    assert_same_runs(fast, simulate_network_reference(sc))
    assert fast.ticks_run == sc.ticks


def test_configured_loss_and_delay_are_what_the_edges_realise():
    sc = load(PAPER, ["duration_s=2", "network.default.loss=0.2", "network.default.delay_ms=5", "network.seed=7"])
    tr, record = simulate_network(sc)
    links = report(sc, record)["links"]
    assert np.isfinite(tr.x[-1]).all()
    for name, e in links.items():
        n, p = e["sent"], 0.2
        assert abs(e["lost"] - n * p) <= 4.4 * math.sqrt(n * p * (1 - p)) + 1, name
        assert e["delay_p50_s"] == pytest.approx(0.005, abs=1e-9), name
        assert e["configured"]["loss"] == 0.2
    assert {name.split(":")[0] for name in links} == {"sensor", "neighbour", "leader", "command"}
    light = report(sc, record, age_quantiles=False)["links"]  # a sweep's row: all but the age quantiles
    assert any("age_used_s" in e for e in links.values())
    assert light == {name: {k: v for k, v in e.items() if k != "age_used_s"} for name, e in links.items()}


def test_a_per_edge_override_changes_that_edge_only():
    sc = load(
        PAPER,
        [
            "duration_s=1",
            "network.default.delay_ms=2",
            'network.edge."neighbour:2->1".delay_ms=30',
            'network.edge."neighbour:2->1".loss=0.5',
        ],
    )
    links = report(sc, simulate_network(sc)[1])["links"]
    for name, e in links.items():
        want = (0.03, 0.5) if name.startswith("neighbour:2->1") else (0.002, 0.0)
        assert (e["configured"]["delay_s"], e["configured"]["loss"]) == pytest.approx(want), name
        assert e["delay_p50_s"] == pytest.approx(want[0]), name


def test_the_event_log_joins_the_samples_used_by_sequence_number():
    """For every tick and link, the sample used was sent before the tick, arrived by it,
    and its age is the tick's time minus the time the sample is of."""
    sc = load(
        PAPER,
        [
            "duration_s=1",
            "network.default.loss=0.3",
            "network.default.delay_ms=4",
            "network.default.jitter_ms=3",
            "network.seed=11",
        ],
    )
    tab = event_table(simulate_network(sc)[1])
    names = list(tab["link_names"])
    checked = 0
    for col, name in enumerate(tab["used_link_names"]):
        if "/w" in name:
            continue  # estimates: seq is not the tick
        rows = tab["link"] == names.index(name)
        arrives = np.fmin(tab["arrives"][rows], tab["copy_arrives"][rows])
        for k in range(0, tab["used_seq"].shape[0], 97):
            seq = tab["used_seq"][k, col]
            if seq < 0:
                continue
            assert arrives[seq] <= k / sc.rate_hz + 1e-9 and not np.isnan(arrives[seq])
            assert tab["used_age_s"][k, col] == pytest.approx((k - seq) / sc.rate_hz)
            # nothing newer had arrived: the receiver used the newest sample it had
            newer = arrives[seq + 1 : k + 1]
            assert not (newer <= k / sc.rate_hz - 1e-9).any()
            checked += 1
    assert checked > 100


def test_the_same_seed_repeats_the_run_and_another_seed_does_not():
    over = ["duration_s=1", "network.default.loss=0.3", "network.default.jitter_ms=2"]
    a, _ = simulate_network(load(PAPER, over + ["network.seed=1"]))
    b, _ = simulate_network(load(PAPER, over + ["network.seed=1"]))
    c, _ = simulate_network(load(PAPER, over + ["network.seed=2"]))
    assert np.array_equal(a.x, b.x) and not np.array_equal(a.x, c.x)


def test_a_lost_first_estimate_on_a_cycle_does_not_stall_the_start():
    """Followers 1 and 2 hear each other's estimates; each republishes its start value
    until its first step, so heavy loss delays the start but never prevents it."""
    sc = load(PAPER, ["duration_s=0.5", "network.neighbour.loss=0.6", "network.seed=4"])
    record = simulate_network(sc)[1]
    assert (record["start_tick"] < sc.ticks).all() and (record["start_tick"] > 0).any()


def test_a_silent_neighbour_is_dropped_and_the_others_keep_tracking():
    """Link 2->1 loses everything after the start: under ``drop`` follower 1 uses only
    its other inputs, renormalised; under ``hold`` it keeps using a frozen sample."""
    base = [
        "duration_s=6",
        "plant.saturation=false",
        'network.edge."neighbour:2->1".burst.p=0.001',
        'network.edge."neighbour:2->1".burst.r=0.0',
        "network.seed=1",
        "metrics.tail_s=2",
    ]
    from smdob.results.metrics import summarize

    drop_sc = load(PAPER, base + ["controller.stale_policy=drop"])
    hold_sc = load(PAPER, base + ["controller.stale_policy=hold"])
    drop_tr, drop_rec = simulate_network(drop_sc)
    hold_tr, _ = simulate_network(hold_sc)
    stale = report(drop_sc, drop_rec)["links"]["neighbour:2->1"]["stale_fraction"]
    assert stale > 0.5
    drop, hold = summarize(drop_sc, drop_tr), summarize(hold_sc, hold_tr)
    assert drop["stable"] and drop["tracking_rms_tail"] < 0.2
    assert hold["tracking_rms_tail"] > 3 * drop["tracking_rms_tail"]


def test_row_weights_drop_and_renormalise():
    g = Graph([[0, 1, 0], [1, 0, 2], [0, 1, 0]], [1, 0, 0])
    assert g.row_weights(0, {1: True}, True) == ({1: 1.0}, 1.0)
    assert g.row_weights(0, {1: False}, True) == ({1: 0.0}, 2.0)  # total 2 kept by the leader
    assert g.row_weights(1, {0: True, 2: False}, True) == ({0: 3.0, 2: 0.0}, 0.0)
    assert g.row_weights(1, {0: False, 2: False}, True) == ({0: 1.0, 2: 2.0}, 0.0)  # nothing fresh: hold
    assert g.row_weights(0, {1: False}, False, "hold") == ({1: 1.0}, 1.0)


@pytest.mark.parametrize(
    "override, needle",
    [
        ("network.default.loss=1.5", "network.default: loss"),
        ("network.sensor.delay_ms=-1", "network.sensor: delay_s"),
        ("network.default.lag=3", "network.default.lag: unknown key"),
        ("network.bogus=1", "network.bogus: unknown key"),
        ("network.seed=-1", "network.seed"),
        ("network.command.burst.q=0.1", "network.command.burst.q: unknown key"),
        ('network.edge."neighbour:3->1".loss=0.1', 'network.edge."neighbour:3->1": no such edge'),
        ('network.edge."neighbour:2->1".loss=2', 'network.edge."neighbour:2->1": loss'),
        ("controller.stale_policy=forget", "controller.stale_policy"),
        ("controller.stale_timeout_s=0", "controller.stale_timeout_s"),
    ],
)
def test_bad_network_tables_name_the_key(override, needle):
    with pytest.raises(ScenarioError, match=needle.replace(".", r"\.").replace(">", ">")):
        load(PAPER, [override])


def test_the_compiled_newest_sample_equals_the_array_version():
    """The schedule's one-pass ``_newest_arrived`` and ``_newest`` against the array code they
    replace (``np.maximum.at`` over the usable ticks, then a running maximum), with lost
    messages, ties within a tick, arrivals past the run and arrivals at 0."""
    from smdob.sim.network import schedule

    def newest_ref(usable, ticks):
        out = np.full(ticks, -1, dtype=np.int64)
        ok = usable < ticks
        np.maximum.at(out, usable[ok], np.flatnonzero(ok))
        return np.maximum.accumulate(out)

    rng = np.random.default_rng(5)
    rate, ticks = 1000.0, 400
    for _ in range(50):
        n = int(rng.integers(0, 600))
        arrives = np.sort(rng.uniform(0.0, 0.5, n)) if rng.random() < 0.5 else rng.uniform(0.0, 0.5, n)
        on_tick = rng.random(n) < 0.1  # exactly at a tick: usable at that tick
        arrives[on_tick] = np.round(arrives[on_tick] * rate) / rate
        arrives[rng.random(n) < 0.2] = np.nan
        arrives[: min(n, 2)] = 0.0
        usable = schedule._usable(arrives, rate)
        want = newest_ref(usable, ticks)
        for fn in (schedule._newest_arrived, schedule._newest_arrived.py_func):  # py_func: bounds checked
            assert np.array_equal(fn(arrives, rate, ticks), want)
        for fn in (schedule._newest, schedule._newest.py_func):
            assert np.array_equal(fn(usable, ticks), want)
    # arrivals beyond any run (or an infinite delay) are past it, not converted first
    far = np.array([0.0011, np.inf, 0.0025, 1e16, 1e300, 0.0045, 0.0049999])
    # 4.5 and 4.9999 ms are usable at tick 5, past the run.  numba does not check bounds (a
    # tick past the run would be written past the array, silently): the Python function does
    for newest in (schedule._newest_arrived, schedule._newest_arrived.py_func):
        assert newest(far, rate, 5).tolist() == [-1, -1, 0, 2, 2]
