"""Tests of smdob.results.figures: what the paper's Figures 2-6 draw (each line's data, the
labels, the legend, the saturation bounds), read from the figure objects before they are
closed, and the min/max envelope used to thin long runs keeps the extremes."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest

from smdob.results import figures
from smdob.results.figures import FILES, envelope, write_figures
from smdob.scenario import build, load
from smdob.sim.runner import simulate

SHORT = ["duration_s=2", "metrics.tail_s=1"]


@pytest.fixture
def drawn(monkeypatch):
    """The figures ``write_figures`` draws, by number, kept open until the test ends."""
    kept, close = [], plt.close  # the real one: the patch outlives this fixture's teardown
    monkeypatch.setattr(figures.plt, "close", kept.append)
    yield lambda: {int(f._suptitle.get_text().split(":")[0].split()[1]): f for f in kept}
    for fig in kept:
        close(fig)


def _write(sc, tr, out_dir):
    paths = write_figures(sc, tr, out_dir)
    assert [p.name for p in paths] == list(FILES.values()) and all(p.is_file() for p in paths)


def _lines(ax):
    """(label, x, y) of every line of an axis, the envelope lines included."""
    return [(ln.get_label(), ln.get_xdata(), ln.get_ydata()) for ln in ax.get_lines()]


def _legend(ax):
    return [text.get_text() for text in ax.get_legend().get_texts()]


def test_the_paper_figures_draw_each_follower_the_leader_and_the_bounds(tmp_path, drawn):
    sc = load("scenarios/paper.toml", SHORT)
    tr = simulate(sc)
    _write(sc, tr, tmp_path)
    figs = drawn()
    assert sorted(figs) == [2, 3, 4, 5, 6]
    assert figs[3]._suptitle.get_text() == "Figure 3: Each agent state (protocol theorem11)"
    t = tr.t
    (ax,) = figs[3].axes
    assert ax.get_ylabel() == "x" and ax.get_xlabel() == "t [s]"
    assert _legend(ax) == ["agent 1", "agent 2", "agent 3", "agent 4", "leader"]
    lines = _lines(ax)
    for i, (_, x, y) in enumerate(lines[:4]):
        tx, ty = envelope(t, tr.x[:, i, 0])
        assert np.array_equal(x, tx) and np.array_equal(y, ty)
    leader = ax.get_lines()[4]
    assert leader.get_linestyle() == "--" and leader.get_color() == "k"
    assert np.array_equal(leader.get_ydata(), envelope(t, tr.x0[:, 0])[1])
    (ax,) = figs[4].axes
    assert ax.get_ylabel() == "x - x0"
    assert np.array_equal(_lines(ax)[1][2], envelope(t, tr.x[:, 1, 0] - tr.x0[:, 0])[1])
    (ax,) = figs[6].axes
    bounds = [ln for ln in ax.get_lines() if ln.get_linestyle() == ":"]
    assert sorted(ln.get_ydata()[0] for ln in bounds) == [-5.0, 10.0]
    assert _legend(ax)[-1] == "saturation bound" and _legend(ax).count("saturation bound") == 1
    assert np.array_equal(_lines(ax)[2][2], envelope(t[:-1], tr.u[:, 2, 0])[1])


def test_the_chattering_signals_draw_a_faint_raw_line_under_each_running_mean(tmp_path, drawn):
    sc = load("scenarios/paper.toml", SHORT)
    tr = simulate(sc)
    _write(sc, tr, tmp_path)
    (ax,) = drawn()[2].axes
    assert ax.get_ylabel() == "dh_hat - dh"
    assert _legend(ax) == [f"agent {i} (0.1 s mean)" for i in range(1, 5)]
    raw, mean = ax.get_lines()[0], ax.get_lines()[1]
    err = tr.dh_hat[:, 0, 0] - tr.dh[:-1, 0, 0]
    assert raw.get_alpha() == 0.25 and np.array_equal(raw.get_ydata(), envelope(tr.t[:-1], err)[1])
    assert mean.get_color() == raw.get_color()
    assert np.array_equal(mean.get_ydata(), envelope(tr.t[:-1], figures.moving_mean(tr.t[:-1], err, 0.1))[1])


def test_without_an_unmatched_estimate_figure_2_says_so_and_draws_nothing(tmp_path, drawn):
    sc = load("scenarios/paper.toml", [*SHORT, "controller.protocol=none"])
    tr = simulate(sc)
    assert tr.dh_hat is None
    _write(sc, tr, tmp_path)
    (ax,) = drawn()[2].axes
    assert ax.get_lines() == [] and ax.get_legend() is None
    assert [t.get_text() for t in ax.texts] == [
        "No unmatched-uncertainty estimate for protocol 'none'\n(only theorem11 has one)"
    ]


def test_two_component_scenario(tmp_path, drawn):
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
    _write(sc, tr, tmp_path / "out")
    axes = drawn()[3].axes
    assert [ax.get_ylabel() for ax in axes] == ["x\ncomponent 1", "x\ncomponent 2"]
    assert axes[0].get_legend() is not None and axes[1].get_legend() is None  # one legend, on top
    assert np.array_equal(axes[1].get_lines()[3].get_ydata(), envelope(tr.t, tr.x[:, 3, 1])[1])
    assert np.array_equal(axes[1].get_lines()[4].get_ydata(), envelope(tr.t, tr.x0[:, 1])[1])


def test_diverged_run_draws_only_valid_part(tmp_path, drawn):
    sc = load("scenarios/paper.toml", SHORT)
    tr = simulate(sc)
    tr.ticks_run = 500  # pretend the run stopped early
    tr.x[501:] = np.nan
    _write(sc, tr, tmp_path)
    for number, fig in drawn().items():
        for _, x, y in _lines(fig.axes[0]):
            if number == 6 and len(x) == 2:  # a saturation bound spans the axis
                continue
            assert np.isfinite(y).all() and x.max() <= tr.t[500], number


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
    moving_mean = figures.moving_mean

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
    bands = figures.bands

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
    worst = figures.worst

    rng = np.random.default_rng(3)
    y = rng.normal(size=(500, 40))
    y[:, 17] *= 3.0
    y[:, 5] = np.nan  # a follower with no samples is not the worst
    assert worst(y) == 17


def test_many_followers_are_drawn_as_bands_not_a_line_each(tmp_path, monkeypatch, drawn):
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
    tr = simulate(sc)
    _write(sc, tr, tmp_path)
    assert len(calls) == 5 and all(shape[1] == 30 for shape in calls)
    (ax,) = drawn()[4].axes
    k = figures.worst(tr.x - tr.x0[:, None, :])
    assert _legend(ax) == ["5-95 % of 30 followers", "median", f"worst: agent {k + 1}"]
    assert len(ax.collections) == 1  # the band
    calls.clear()
    small = load("scenarios/paper.toml", SHORT)
    write_figures(small, simulate(small), tmp_path)
    assert calls == []  # four followers: a line each, as the paper draws them
