"""Tests of lab.figures: the paper's Figures 2-6 are written as PNGs, and the
min/max envelope used to thin long runs keeps the extremes."""
from __future__ import annotations

import numpy as np
import pytest

from lab.figures import FILES, envelope, write_figures
from lab.runner import simulate
from lab.scenario import build, load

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
        "graph": {"adjacency": [[0, 0.2, 0, 0.3], [0.2, 0, 0.3, 0], [0, 0.2, 0, 0.3], [0.3, 0, 0.2, 0]],
                  "pinning": [0.3, 0, 0, 0.3]},
        "plant": {"x0": [[-0.5, 0.1], [-0.4, 0.2], [0.7, -0.3], [0.4, 0.0]],
                  "v0": [[0.5, 0.0], [0.1, 0.1], [0.2, -0.1], [0.0, 0.2]],
                  "saturation": [5.0, 10.0], "unmatched": False, "matched": False},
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
    tr.ticks_run = 500                      # pretend the run stopped early
    tr.x[501:] = np.nan
    _check(write_figures(sc, tr, tmp_path), tmp_path)


@pytest.mark.parametrize("n", [10, 4000, 4001, 30001, 123457])
def test_envelope_keeps_extremes(n):
    rng = np.random.default_rng(n)
    t = np.arange(n) / 1000.0
    y = np.sin(3 * t) + 0.1 * rng.standard_normal(n)
    y[rng.integers(n)] = 7.5                # an isolated spike must survive
    td, yd = envelope(t, y, 4000)
    assert td.shape == yd.shape and yd.size <= 4000
    assert yd.max() == y.max() and yd.min() == y.min()
    assert np.all(np.diff(td) >= 0)         # still in time order
    assert np.all(np.isin(yd, y)) and td[0] == t[0] and td[-1] == t[-1]
    if n <= 4000:
        assert yd.size == n
