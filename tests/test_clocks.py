"""Each controller's clock (issue 33, [clocks]): the model, the scenario keys, the virtual run
that steps each controller at its own instants, and the fixed-rate loop on a clock of its own
(on simulated time).  The real-process run is in tests/test_network.py."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest
from compare import assert_refused_in_one_line, assert_same_runs
from simtime import SimClock

from smdob import cli
from smdob.scenario import ScenarioError, build, load
from smdob.sim.network import simulate_network, simulate_network_reference
from smdob.sim.runner import simulate
from transport.loop import FixedRateLoop

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
HARDWARE = ROOT / "scenarios" / "hardware.toml"


def _without_clocks(sc):
    return build({k: v for k, v in sc.raw.items() if k != "clocks"})


# ------------------------------------------------------------------ the scenario keys
@pytest.mark.parametrize(
    "setting, key",
    [
        ("clocks.ppm=nan", "clocks.ppm"),
        ("clocks.ppm=inf", "clocks.ppm"),
        ("clocks.ppm=-1e6", "clocks.ppm"),
        ("clocks.ppm=[1.0, 2.0]", "clocks.ppm"),
        ("clocks.ppm={uniform = [-50.0, 50.0]}", "clocks.ppm.seed"),
        ("clocks.offset_s=-1e-3", "clocks.offset_s"),
        ("clocks.offset_s=inf", "clocks.offset_s"),
        ("clocks.jitter_s=-1e-5", "clocks.jitter_s"),
        ("clocks.jitter_s=1e-3", "clocks.jitter_s"),  # a whole period at 1 kHz
        ("clocks.jitter_s={uniform = [-1e-5, 1e-5], seed = 1}", "clocks.jitter_s"),
        ("clocks.seed=-1", "clocks.seed"),
        ("clocks.seed=1.5", "clocks.seed"),
        ("clocks.drift=1", "clocks.drift"),
    ],
)
def test_a_bad_clock_value_is_one_line_naming_its_key_and_status_2(setting, key, capsys):
    assert_refused_in_one_line(PAPER, setting, key, capsys)


def test_clocks_need_the_controllers_own_loops_and_default_to_them(capsys):
    assert load(PAPER, ["clocks.ppm=50.0"]).stale.clock == "timer"
    assert load(PAPER).stale.clock == "measurement" and load(PAPER).clocks is None
    assert cli.main(["sim", str(PAPER), "--no-figures", "--set", "clocks.ppm=50.0",
                     "--set", "controller.clock=measurement"]) == 2  # fmt: skip
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("smdob: controller.clock"), lines


def test_per_agent_values_and_seeded_draws_are_each_followers_clock():
    sc = load(PAPER, ["clocks.ppm=[10.0, -20.0, 30.0, 0.0]", "clocks.offset_s={uniform = [0.0, 1e-3], seed = 2}"])
    c = sc.clocks
    assert c.ppm.tolist() == [10.0, -20.0, 30.0, 0.0] and c.ppm.shape == (4,)
    again = load(PAPER, ["clocks.offset_s={uniform = [0.0, 1e-3], seed = 2}"]).clocks
    assert np.array_equal(c.offset_s, again.offset_s) and np.unique(c.offset_s).size == 4
    assert np.all((c.offset_s >= 0) & (c.offset_s <= 1e-3)) and np.all(c.jitter_s == 0)
    assert not c.shared([0, 1]) and load(PAPER, ["clocks.ppm=5.0"]).clocks.shared([0, 1, 2, 3])
    hw = load(HARDWARE).clocks
    assert np.all(np.abs(hw.ppm) <= 50) and np.unique(hw.ppm).size == 4


# ------------------------------------------------------------------ the model
def test_an_ideal_clocks_instants_are_the_plants_ticks_exactly():
    c = load(PAPER, ["clocks.ppm=0.0"]).clocks
    assert np.array_equal(c.instants(2, 1000.0, 5000), np.arange(5000, dtype=float))


def test_the_instants_drift_by_ppm_and_are_late_by_the_seeded_jitter_alone():
    sc = load(PAPER, ["clocks.ppm=[50.0, -50.0, 0.0, 0.0]", "clocks.offset_s=2.5e-4", "clocks.jitter_s=1e-4",
                      "clocks.seed=9"])  # fmt: skip
    c, rate = sc.clocks, sc.rate_hz
    j = np.arange(20000)
    for i, d in ((0, 50e-6), (1, -50e-6)):
        late = c.instants(i, rate, j.size) - (0.25 + j * (1 + d))  # in periods
        assert np.all((late >= 0) & (late < 0.1)), (late.min(), late.max())
        assert abs(late.mean() - 0.05) < 0.002  # uniform on [0, 0.1 period)
    assert np.array_equal(c.lateness(0, 500), c.lateness(0, 20000)[:500])  # a function of (seed, i, j)
    assert not np.array_equal(c.lateness(0, 500), c.lateness(1, 500))
    other = load(PAPER, ["clocks.jitter_s=1e-4", "clocks.seed=10"]).clocks
    assert not np.array_equal(c.lateness(0, 500), other.lateness(0, 500))


def test_the_fixed_rate_loop_keeps_deadlines_on_its_own_clock():
    """On simulated time: tick k is due at t0 + k T (1 + d) + its lateness, and it wakes then."""
    clock = SimClock(10.0)
    late = np.array([0.0, 3e-4, 1e-4, 0.0, 5e-4])
    loop = FixedRateLoop(1000.0, clock=clock, sleep=clock.sleep, stretch=1 + 5000e-6, lateness=late)
    loop.start(10.0)
    woke = []
    for _ in range(12):
        k = loop.wait()
        woke.append((k, clock.now))
    expect = [10.0 + k * 1.005e-3 + late[k % 5] for k in range(12)]
    assert [k for k, _ in woke] == list(range(12))
    assert np.allclose([t for _, t in woke], expect, rtol=0, atol=1e-12)
    assert loop.missed == 0 and loop.report()["rate_hz"] == pytest.approx(1000 / 1.005)
    plain = FixedRateLoop(1000.0, stretch=1.0, lateness=np.zeros(3))  # an ideal clock: the host's deadlines
    plain.start(0.0)
    assert plain.period == 1.0 / 1000.0 and plain.due(7) == 7 * (1.0 / 1000.0)


def test_the_record_counts_what_a_clock_did_to_the_samples_it_used():
    c = load(PAPER, ["clocks.ppm=0.0"]).clocks
    r = c.record(0, 1000.0, end_tick=10)
    # its periods 0..9 on the samples 0, 1, 1, 2, 4, 5, 6, 7 (one used twice, one never), then
    # twice more on 7 (the plant stalled), then the run is over
    for j, k in enumerate([0, 1, 1, 2, 4, 5, 6, 7, 7, 7, 10, 10]):
        r.note(j, k, j + 0.5 + 0.01 * j)
    got = r.report()
    assert got["instants"] == 10 and got["samples_reused"] == 3 and got["samples_skipped"] == 1
    assert (got["plant_ticks"], got["own_ticks"], got["missing_periods"]) == (8, 8, 0)
    assert got["offset_start_s"] == pytest.approx(0.5e-3) and got["drift_s"] == pytest.approx(0.09e-3)
    assert r.report(origin=0.25)["offset_end_s"] == pytest.approx((0.59 - 0.25) * 1e-3)
    # an ideal clock whose first instant got a sample a period late (the plant's start), and
    # whose last new sample came late too: neither is a missing period
    late = c.record(0, 1000.0, end_tick=100)
    for j in range(99):
        late.note(j, {0: 0, 97: 97}.get(j, j + 1), j + 1.5)
    got = late.report()
    assert (got["plant_ticks"], got["own_ticks"]) == (100, 99)  # the spans see a period more
    assert got["missing_periods"] == 0 and got["samples_skipped"] == 2 and got["samples_reused"] == 1


# ------------------------------------------------------------------ virtual time
def test_zero_clocks_compute_what_no_clocks_compute_bit_for_bit():
    ideal = simulate(load(PAPER, ["duration_s=1"]))
    assert_same_runs(ideal, simulate(load(PAPER, ["duration_s=1", "clocks.ppm=0.0"])))
    hardware = simulate(load(HARDWARE, ["duration_s=1", "clocks.ppm=0.0", "clocks.jitter_s=0.0"]))
    assert_same_runs(simulate(_without_clocks(load(HARDWARE, ["duration_s=1"]))), hardware)


@pytest.mark.parametrize("ppm", [5000.0, -5000.0])
def test_a_drifting_clock_misses_or_adds_the_periods_its_drift_makes(ppm):
    """2 s at 1 kHz: a clock 5000 ppm slow runs 1991 periods of the plant's 2000 and uses
    every sample but 9; one as fast runs 2011 and uses 11 twice.  Its offset against the
    plant's grows by d T a period: 10 ms over the run."""
    sc = load(PAPER, ["duration_s=2", f"clocks.ppm=[{ppm}, 0.0, 0.0, 0.0]"])
    tr = simulate(sc)
    drifting, ideal = tr.clocks["1"], tr.clocks["2"]
    assert ideal["missing_periods"] == ideal["samples_skipped"] == ideal["samples_reused"] == 0
    assert ideal["instants"] == 2000 and ideal["offset_end_s"] == 0.0
    own = int(np.ceil(2000 / (1 + ppm * 1e-6)))  # its instants before the plant's tick 2000
    assert drifting["instants"] == own and drifting["plant_ticks"] == 2000
    assert drifting["missing_periods"] == 2000 - own
    assert drifting["samples_skipped" if ppm > 0 else "samples_reused"] == abs(2000 - own)
    assert drifting["samples_reused" if ppm > 0 else "samples_skipped"] == 0
    assert drifting["drift_s"] == pytest.approx(drifting["model_drift_s"], abs=1e-9)
    assert drifting["drift_s"] == pytest.approx((own - 1) * 1e-3 * ppm * 1e-6, abs=1e-9)  # about 10 ms
    # its commands come a tick late (its instants fall after the plant's), the others' not
    base = simulate(load(PAPER, ["duration_s=2"]))
    assert not np.array_equal(tr.u[:, 0], base.u[:, 0])
    assert np.isnan(tr.vr[:, 0]).sum() == max(0, 2000 - own)  # the periods it had no instant in


def test_smdob_sim_writes_each_followers_clock_in_the_summary(tmp_path, capsys):
    out = tmp_path / "sim"
    assert cli.main(["sim", str(PAPER), "--no-figures", "--out", str(out), "--set", "duration_s=1",
                     "--set", "clocks.ppm=[2000.0, 0.0, 0.0, -2000.0]"]) == 0  # fmt: skip
    clocks = json.loads((out / "summary.json").read_text())["clocks"]
    assert list(clocks) == ["1", "2", "3", "4"]
    assert clocks["1"]["ppm"] == 2000.0 and clocks["1"]["missing_periods"] > 0 and clocks["1"]["drift_s"] > 0
    assert clocks["4"]["missing_periods"] < 0 and clocks["4"]["drift_s"] < 0
    assert clocks["2"]["missing_periods"] == 0 and clocks["2"]["drift_s"] == 0


def test_the_fast_network_refuses_clocks_and_smdob_sim_runs_them_over_the_impaired_network():
    sc = load(PAPER, ["duration_s=0.5", "network.default.delay_ms=2", "clocks.ppm=1000.0"])
    with pytest.raises(ScenarioError, match="^clocks: "):
        simulate_network(sc)
    tr = simulate(sc)
    # its instants from the first it had heard its whole row (2 ms late) on, a period each
    assert 490 <= tr.clocks["1"]["instants"] < 500 and np.isfinite(tr.x).all()
    # without [clocks] the message-by-message path is the fast one's, bit for bit (tests/test_netsim.py)
    assert_same_runs(simulate_network_reference(_without_clocks(sc)), simulate_network(_without_clocks(sc))[0])


def test_a_packed_process_has_one_clock(tmp_path, capsys):
    args = ["run", str(PAPER), "--no-figures", "--duration", "1", "--out", str(tmp_path / "never")]
    assert cli.main([*args, "--agents-per-process", "2", "--set", "clocks.ppm=[0.0, 1.0, 2.0, 3.0]"]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("smdob: clocks: followers 1, 2 share"), lines
    assert not (tmp_path / "never").exists()
