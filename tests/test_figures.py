"""Tests of smdob.results.figures: the paper's Figures 2-6 are written as PNGs, and the
min/max envelope used to thin long runs keeps the extremes."""

from __future__ import annotations

import numpy as np
import pytest

from smdob.results.figures import FILES, envelope, write_figures
from smdob.scenario import build, load
from smdob.sim.runner import simulate

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SHORT = ["duration_s=2", "metrics.tail_s=1"]


def _check(paths, out_dir):
    assert [p.name for p in paths] == list(FILES.values())
    for p in paths:
        assert p.parent == out_dir and p.is_file()
        data = p.read_bytes()
        assert data[:8] == PNG_MAGIC
        assert len(data) > 5000, p.name


@pytest.mark.parametrize("extra", [[], ["controller.protocol=none"]], ids=["theorem11", "none"])
def test_paper_scenario_writes_five_pngs(tmp_path, extra):
    sc = load("scenarios/paper.toml", SHORT + extra)
    tr = simulate(sc)
    assert (tr.dh_hat is None) == bool(extra)
    _check(write_figures(sc, tr, tmp_path), tmp_path)


def test_two_component_scenario(tmp_path):
    raw = {
        "name": "m2",
        "duration_s": 1.0,
        "graph": {
            "adjacency": [[0, 0.2, 0, 0.3], [0.2, 0, 0.3, 0], [0, 0.2, 0, 0.3], [0.3, 0, 0.2, 0]],
            "pinning": [0.3, 0, 0, 0.3],
        },
        "plant": {
            "x0": [[-0.5, 0.1], [-0.4, 0.2], [0.7, -0.3], [0.4, 0.0]],
            "v0": [[0.5, 0.0], [0.1, 0.1], [0.2, -0.1], [0.0, 0.2]],
            "saturation": [5.0, 10.0],
            "unmatched": False,
            "matched": False,
        },
        "leader": {"kind": "sinusoid", "amplitude": [1.0, 0.5]},
        "metrics": {"tail_s": 0.5},
    }
    sc = build(raw)
    assert sc.m == 2
    tr = simulate(sc)
    _check(write_figures(sc, tr, tmp_path / "out"), tmp_path / "out")


def test_diverged_run_draws_only_valid_part(tmp_path):
    sc = load("scenarios/paper.toml", SHORT)
    tr = simulate(sc)
    tr.ticks_run = 500  # pretend the run stopped early
    tr.x[501:] = np.nan
    _check(write_figures(sc, tr, tmp_path), tmp_path)


@pytest.mark.parametrize("n", [10, 4000, 4001, 30001, 123457])
def test_envelope_keeps_extremes(n):
    rng = np.random.default_rng(n)
    t = np.arange(n) / 1000.0
    y = np.sin(3 * t) + 0.1 * rng.standard_normal(n)
    y[rng.integers(n)] = 7.5  # an isolated spike must survive
    td, yd = envelope(t, y, 4000)
    assert td.shape == yd.shape and yd.size <= 4000
    assert yd.max() == y.max() and yd.min() == y.min()
    assert np.all(np.diff(td) >= 0)  # still in time order
    assert np.all(np.isin(yd, y)) and td[0] == t[0] and td[-1] == t[-1]
    if n <= 4000:
        assert yd.size == n


def test_moving_mean_is_the_centred_window_average_and_skips_nan():
    from smdob.results.figures import moving_mean

    t = np.arange(1000) * 1e-3
    y = np.sin(37 * t) + np.where(np.arange(1000) % 2 == 0, 0.3, -0.3)  # chatter of +-0.3
    got = moving_mean(t, y, 0.01)  # 10 samples
    i = 500
    assert got[i] == pytest.approx(np.mean(y[i - 5 : i + 5]), abs=1e-12)
    assert np.max(np.abs(got[5:-5] - np.sin(37 * t[5:-5]))) < 0.05  # the chatter averages out
    y[100:104] = np.nan  # a gap in the telemetry
    got = moving_mean(t, y, 0.01)
    assert np.isfinite(got).all()
    assert got[105] == pytest.approx(np.mean(y[104:110]), abs=1e-12)  # the window, minus the gap


def test_bands_are_the_followers_percentiles_and_thinning_keeps_an_excursion():
    from smdob.results.figures import bands

    t = np.arange(10_000) * 1e-3
    y = np.tile(np.arange(101.0), (t.size, 1))  # follower i holds i: p5 = 5, median 50, p95 = 95
    tb, lo, mid, hi = bands(t, y, max_points=10_000)
    assert np.allclose(lo, 5.0) and np.allclose(mid, 50.0) and np.allclose(hi, 95.0) and tb.size == t.size
    y[4321] += 100.0  # every follower jumps at one sample
    y[6789, :] -= 100.0
    tb, lo, mid, hi = bands(t, y, max_points=500)
    assert tb.size <= 500 and hi.max() == pytest.approx(195.0) and lo.min() == pytest.approx(-95.0)
    assert np.all(np.diff(tb) > 0)


def test_worst_is_the_follower_with_the_largest_rms_and_skips_nan():
    from smdob.results.figures import worst

    rng = np.random.default_rng(3)
    y = rng.normal(size=(500, 40))
    y[:, 17] *= 3.0
    y[:, 5] = np.nan  # a follower with no samples is not the worst
    assert worst(y) == 17


def test_many_followers_are_drawn_as_bands_not_a_line_each(tmp_path, monkeypatch):
    from smdob.results import figures

    calls = []
    real = figures._draw_bands
    monkeypatch.setattr(figures, "_draw_bands", lambda ax, t, y: calls.append(y.shape) or real(ax, t, y))
    raw = {
        "duration_s": 1.0,
        "metrics": {"tail_s": 0.5},
        "graph": {"generate": {"kind": "ring", "agents": 30, "weight": 0.5}, "pinning": {"every": 5, "gain": 0.3}},
        "plant": {"x0": {"uniform": [-1.0, 1.0], "seed": 1}, "v0": [0.0] * 30, "saturation": [5.0, 10.0],
                  "unmatched": [{"amp": 1.0, "omega": 0.2}], "matched": [{"amp": 1.0, "omega": 1.0}]},
        "leader": {"kind": "sinusoid", "amplitude": 1.0, "omega": 1.0},
        "controller": {"rate_hz": 200.0},
    }  # fmt: skip
    sc = build(raw)
    _check(write_figures(sc, simulate(sc), tmp_path), tmp_path)
    assert len(calls) == 5 and all(shape[1] == 30 for shape in calls)
    calls.clear()
    small = load("scenarios/paper.toml", SHORT)
    write_figures(small, simulate(small), tmp_path)
    assert calls == []  # four followers: a line each, as the paper draws them
