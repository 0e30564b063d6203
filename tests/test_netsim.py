"""smdob sim over an impaired virtual network (issue 4, first part)."""
from __future__ import annotations

import math
import pathlib

import numpy as np
import pytest

from lab.netsim import simulate_network
from lab.runner import simulate
from lab.scenario import ScenarioError, load

PAPER = pathlib.Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"


def test_an_ideal_virtual_network_computes_exactly_what_smdob_sim_computes():
    """The virtual network runs the networked controllers' own code (lab.controller_node)."""
    sc = load(PAPER, ["duration_s=2", "network.seed=3"])
    ours, (net, _) = simulate(sc), simulate_network(sc)
    for name in ("x", "v", "vr", "u", "sliding", "dh_hat", "w"):
        assert np.array_equal(getattr(ours, name), getattr(net, name)), name


def test_configured_loss_and_delay_are_what_the_edges_realise():
    sc = load(PAPER, ["duration_s=2", "network.default.loss=0.2", "network.default.delay_ms=5",
                      "network.seed=7"])
    tr, edges = simulate_network(sc)
    assert np.isfinite(tr.x[-1]).all()
    for name, e in edges.items():
        n, p = e["sent"], 0.2
        assert abs(e["lost"] - n * p) <= 4.4 * math.sqrt(n * p * (1 - p)) + 1, name
        assert e["delay_p50_s"] == pytest.approx(0.005, abs=1e-9), name
    assert {name.split(":")[0] for name in edges} == {"sensor", "neighbour", "leader", "command"}


def test_the_same_seed_repeats_the_run_and_another_seed_does_not():
    over = ["duration_s=1", "network.default.loss=0.3", "network.default.jitter_ms=2"]
    a, _ = simulate_network(load(PAPER, over + ["network.seed=1"]))
    b, _ = simulate_network(load(PAPER, over + ["network.seed=1"]))
    c, _ = simulate_network(load(PAPER, over + ["network.seed=2"]))
    assert np.array_equal(a.x, b.x) and not np.array_equal(a.x, c.x)


@pytest.mark.parametrize("override, needle", [
    ("network.default.loss=1.5", "network.default: loss"),
    ("network.sensor.delay_ms=-1", "network.sensor: delay_s"),
    ("network.default.lag=3", "network.default.lag: unknown key"),
    ("network.bogus=1", "network.bogus: unknown key"),
    ("network.seed=-1", "network.seed"),
    ("network.command.burst.q=0.1", "network.command.burst.q: unknown key"),
])
def test_bad_network_tables_name_the_key(override, needle):
    with pytest.raises(ScenarioError, match=needle.replace(".", r"\.")):
        load(PAPER, [override])
