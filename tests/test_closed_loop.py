"""The closed loop on the paper's Section 4 scenario, against the baseline protocol and the baseline code."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from smdob.results.metrics import summarize
from smdob.scenario import load
from smdob.sim.baseline import run_baseline
from smdob.sim.runner import simulate

PAPER = pathlib.Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"


def _summary(*overrides):
    sc = load(PAPER, list(overrides))
    return summarize(sc, simulate(sc))


@pytest.fixture(scope="module")
def theorem11():
    return _summary()


def test_theorem11_tracks_the_paper_scenario(theorem11):
    assert theorem11["stable"]
    assert theorem11["tracking_rms_tail"] < 0.5
    assert theorem11["unmatched_estimation_rms_tail"] < 0.3
    assert 0.0 < theorem11["saturation_fraction"] < 0.5  # the actuator limits do bind


def test_controller_scheme_euler_reproduces_the_explicit_1khz_row():
    """The explicit-Euler figures of docs/results.md, section 1 (1 kHz, 30 s, estimated
    v0, tail 10 s): dh estimation 0.24, tracking 0.086 without
    saturation and 0.43 with it, 20 % of the commands clipped."""
    sat = _summary("controller.scheme=euler")
    free = _summary("controller.scheme=euler", "plant.saturation=false")
    assert round(sat["unmatched_estimation_rms_tail"], 2) == 0.24
    assert round(free["tracking_rms_tail"], 3) == 0.086
    assert round(sat["tracking_rms_tail"], 2) == 0.43
    assert round(100 * sat["saturation_fraction"]) == 20


def test_the_implicit_default_meets_issue_11s_accuracy_targets(theorem11):
    """docs/results.md: dh estimation <= 0.03 at 1 kHz and <= 0.10 at 100 Hz, tracking
    without saturation <= 0.086 at 100 Hz, and with saturation at 1 kHz at most 8 % of the
    commands clipped and tracking <= 0.43."""
    assert theorem11["unmatched_estimation_rms_tail"] <= 0.03
    assert theorem11["saturation_fraction"] <= 0.08 and theorem11["tracking_rms_tail"] <= 0.43
    slow = _summary("controller.rate_hz=100")
    slow_free = _summary("controller.rate_hz=100", "plant.saturation=false")
    assert slow["unmatched_estimation_rms_tail"] <= 0.10
    assert slow_free["tracking_rms_tail"] <= 0.086


def test_none_baseline_does_not_survive_the_saturated_scenario(theorem11):
    """With saturation, the observer-free law diverges: Theorem 11's error is infinitely smaller."""
    none = _summary("controller.protocol=none")
    assert not none["stable"] and none["diverged_at_s"] is not None
    assert none["tracking_rms_tail"] is None


def test_theorem11_beats_the_none_baseline_tenfold_without_saturation():
    ours = _summary("plant.saturation=false")
    none = _summary("plant.saturation=false", "controller.protocol=none")
    assert ours["stable"] and none["stable"]
    assert ours["tracking_rms_tail"] * 10 < none["tracking_rms_tail"]
    assert ours["tracking_max_tail"] * 10 < none["tracking_max_tail"]


def test_theorem7_beats_none_on_matched_uncertainty_alone():
    """Theorem 7's setting: matched disturbance only, no saturation (eqs. 3-18)."""
    common = ("plant.unmatched=false", "plant.saturation=false")
    t7 = _summary(*common, "controller.protocol=theorem7")
    none = _summary(*common, "controller.protocol=none")
    assert t7["stable"] and none["stable"]
    assert t7["tracking_rms_tail"] * 10 < none["tracking_rms_tail"]


def test_eq24_as_printed_breaks_the_loop():
    """The sign typo of eq. (24) kept on purpose: the closed loop does not survive it."""
    assert not _summary("controller.eso_sign=paper", "controller.scheme=euler")["stable"]


def test_broadcast_and_estimated_leader_velocity_both_track(theorem11):
    broadcast = _summary("controller.leader_velocity=broadcast")
    assert broadcast["stable"]
    assert broadcast["tracking_rms_tail"] == pytest.approx(theorem11["tracking_rms_tail"], rel=0.1)


def test_leader_velocity_estimates_reach_v0_from_neighbours_only():
    sc = load(PAPER, ["duration_s=10", "metrics.tail_s=5"])
    tr = simulate(sc)
    beta, h = sc.leader_velocity.beta, 1.0 / sc.rate_hz
    tail = slice(5000, 10000)
    err = np.abs(tr.w[tail] - tr.v0[tail][:, None, :])
    # sign-based estimator: explicit Euler chatters a few steps of h * beta once converged
    # (the implicit default lands on v0 between the leader's changes)
    assert err.max() < 4 * h * beta * sc.n


def test_same_scenario_gives_bit_identical_trajectories():
    sc = load(PAPER, ["duration_s=3", "metrics.tail_s=1"])
    a, b = simulate(sc), simulate(sc)
    for name, arr in a.arrays().items():
        assert np.array_equal(arr, b.arrays()[name], equal_nan=True), name


def test_runner_agrees_with_the_straightforward_baseline():
    """Two implementations that share no control or plant code: the runner and smdob.sim.baseline."""
    sc = load(PAPER, ["controller.leader_velocity=broadcast", "controller.scheme=euler", "duration_s=10"])
    ours = simulate(sc)
    base = run_baseline(sc)
    assert np.abs(ours.x - base["x"]).max() < 1e-9


def test_summary_keys_and_tail_definition():
    sc = load(PAPER, ["duration_s=4", "metrics.tail_s=2"])
    tr = simulate(sc)
    s = summarize(sc, tr)
    tail = tr.x[2000:] - tr.x0[2000:][:, None, :]
    assert s["tracking_rms_tail"] == pytest.approx(float(np.sqrt(np.mean(tail**2))), rel=1e-12)
    assert s["tracking_max_tail"] == pytest.approx(float(np.abs(tail).max()), rel=1e-12)
    assert s["rate_hz"] == 1000.0 and s["duration_s"] == 4.0 and s["wall_s"] > 0
    assert s["saturation_fraction"] == pytest.approx(float(np.mean((tr.vr > 10.0) | (tr.vr < -5.0))), rel=1e-12)


def test_summary_has_a_row_per_follower_that_adds_up_to_the_run():
    sc = load(PAPER, ["duration_s=4", "metrics.tail_s=2"])
    s = summarize(sc, simulate(sc))
    rows = s["followers"]
    assert [r["agent"] for r in rows] == [1, 2, 3, 4]
    # equal sample counts per follower: the run's RMS is the RMS of the followers' RMS
    assert np.sqrt(np.mean([r["tracking_rms_tail"] ** 2 for r in rows])) == pytest.approx(s["tracking_rms_tail"])
    assert np.sqrt(np.mean([r["unmatched_estimation_rms_tail"] ** 2 for r in rows])) == pytest.approx(
        s["unmatched_estimation_rms_tail"]
    )
    assert max(r["tracking_max_tail"] for r in rows) == s["tracking_max_tail"]
    assert all(0.0 <= r["saturation_fraction_tail"] <= 1.0 for r in rows)
    t7 = load(PAPER, ["duration_s=2", "metrics.tail_s=1", "controller.protocol=theorem7"])
    none = summarize(t7, simulate(t7))
    assert all(r["unmatched_estimation_rms_tail"] is None for r in none["followers"])
