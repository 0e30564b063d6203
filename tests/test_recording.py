"""Issue 12: trajectories recorded at a stride (``smdob sim --record-every``), the summary's
figures still full rate.

The expectations come from the full-rate run of the same scenario in the same test: the
strided recording is its rows ``[::s]`` bit for bit, and the summary computed from running
sums equals the one computed from the full-rate arrays to rounding (only the order of the
additions differs: per-tick rows into running sums against numpy's pairwise sums).
"""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from smdob.results.metrics import summarize
from smdob.results.trajectories import RECORD_BUDGET, record_stride
from smdob.scenario import load
from smdob.sim.runner import simulate

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
RING = ROOT / "scenarios" / "ring1000.toml"
CASES = {
    "theorem11, estimated v0, saturated": ["duration_s=3.0", "metrics.tail_s=2.0"],
    "theorem7, broadcast v0, no saturation": [
        "duration_s=3.0",
        'controller.protocol="theorem7"',
        'controller.leader_velocity="broadcast"',
        "plant.saturation=false",
    ],
}


def _close(a, b, path=""):
    """Equal summaries: numbers to 1e-12 relative, everything else exactly."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and not isinstance(b, bool):
        assert b == pytest.approx(a, rel=1e-12, abs=1e-15), path
    else:
        assert a == b, path


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("every", [3, 10])
def test_a_strided_recording_is_the_full_rate_rows_and_the_summary_does_not_change(case, every):
    sc = load(PAPER, CASES[case])
    full, thin = simulate(sc), simulate(sc, every)
    assert thin.record_every == every and full.record_every == 1
    for name, arr in full.arrays().items():
        if name == "record_every":
            continue
        assert np.array_equal(thin.arrays()[name], arr[::every], equal_nan=True), name
    a, b = summarize(sc, full), summarize(sc, thin)
    a.pop("wall_s"), b.pop("wall_s")
    _close(a, b)


def test_a_diverging_run_recorded_at_a_stride_reports_what_the_full_rate_run_does():
    sc = load(PAPER, ["duration_s=3.0", 'controller.eso_sign="paper"', 'controller.scheme="euler"'])
    full, thin = simulate(sc), simulate(sc, 5)
    assert full.ticks_run < sc.ticks and thin.ticks_run == full.ticks_run
    a, b = summarize(sc, full), summarize(sc, thin)
    assert a["stable"] is b["stable"] is False
    assert b["saturation_fraction"] == pytest.approx(a["saturation_fraction"], rel=1e-12)


def test_the_automatic_stride_is_full_rate_for_the_paper_and_keeps_large_runs_in_budget():
    assert record_stride(load(PAPER, [])) == 1
    ring = load(RING, [])
    s = record_stride(ring)
    assert ring.ticks % s == 0 and ring.n * (ring.ticks // s + 1) <= RECORD_BUDGET
    assert ring.n * (ring.ticks // (s - 1) + 1) > RECORD_BUDGET or ring.ticks % (s - 1)  # the smallest such
    assert record_stride(ring, 1) == 1  # full rate when asked
    with pytest.raises(ValueError, match=r"--record-every 7: expected a whole number of ticks >= 1 that divides"):
        record_stride(ring, 7)


def test_record_every_that_does_not_divide_the_ticks_is_a_one_line_error(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "smdob.cli", "sim", str(PAPER), "--record-every", "7", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "--record-every 7" in r.stderr, r.stderr


def test_smdob_sim_writes_the_stride_with_the_trajectories(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "smdob.cli", "sim", str(PAPER), "--set", "duration_s=2.0", "--record-every", "4"]
        + ["--out", str(tmp_path), "--no-figures"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    d = np.load(tmp_path / "trajectories.npz")
    assert int(d["record_every"]) == 4 and d["t"][1] == pytest.approx(4 / 1000.0) and d["x"].shape[0] == 501
    assert len(json.loads((tmp_path / "summary.json").read_text())["followers"]) == 4


def test_record_every_on_an_impaired_network_run_is_refused_in_one_line(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "smdob.cli", "sim", str(PAPER), "--set", "network.default={delay_ms=5.0}"]
        + ["--record-every", "5", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "--record-every 5: a [network] run records every tick" in r.stderr
