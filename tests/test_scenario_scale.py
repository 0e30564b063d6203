"""Scenarios that scale (issue 12): edge lists, generated graphs, pinning tables and drawn
per-agent values, each held to the explicit form written out independently here."""

from __future__ import annotations

import json
import pathlib
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smdob.cli import main
from smdob.cli.commands import agents_per_process
from smdob.scenario import ScenarioError, build, load
from smdob.scenario.explicit import explicit_form

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
RING = ROOT / "scenarios" / "ring1000.toml"


def paper_with(graph: dict, **plant) -> dict:
    raw = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    n = explicit_n(graph)
    raw["graph"] = graph
    raw["plant"]["x0"] = [0.1 * i for i in range(n)]
    raw["plant"]["v0"] = [0.0] * n
    raw["plant"]["unmatched"] = [{"amp": 1.0, "omega": 0.2}]
    raw["plant"]["matched"] = [{"amp": 1.0, "omega": 1.0}]
    raw["plant"].update(plant)
    return raw


def explicit_n(graph: dict) -> int:
    g = graph.get("generate")
    if g is None:
        return graph.get("agents") or len(graph["adjacency"])
    return g.get("agents") or g["rows"] * g["cols"]


def expected(kind: str, n: int, w: float, **k) -> np.ndarray:
    """The adjacency written out by rule, element by element (0-based i hears j)."""
    a = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            if kind == "ring":
                d = (j - i) % n  # j is d ahead of i
                offsets = [(-(r // 2 + 1) if r % 2 == 0 else r // 2 + 1) % n for r in range(k["neighbours"])]
                hears = d in offsets
            elif kind == "line":
                hears = j == i - 1 or (k["neighbours"] == 2 and j == i + 1)
            elif kind == "star":
                hears = i == 0 or j == 0
            elif kind == "grid":
                (ri, ci), (rj, cj) = divmod(i, k["cols"]), divmod(j, k["cols"])
                hears = abs(ri - rj) + abs(ci - cj) == 1
            elif kind == "complete":
                hears = True
            a[i, j] = w if hears else 0.0
    return a


@pytest.mark.parametrize(
    "spec",
    [
        {"kind": "ring", "agents": 7, "neighbours": 2, "weight": 0.5},
        {"kind": "ring", "agents": 6, "neighbours": 3, "weight": 0.4},
        {"kind": "ring", "agents": 5, "neighbours": 1, "weight": 1.0},
        {"kind": "line", "agents": 5, "neighbours": 1, "weight": 0.3},
        {"kind": "line", "agents": 5, "neighbours": 2, "weight": 0.3},
        {"kind": "star", "agents": 6, "weight": 0.2},
        {"kind": "grid", "rows": 3, "cols": 4, "weight": 0.25},
        {"kind": "complete", "agents": 5, "weight": 0.1},
    ],
)
def test_a_generated_graph_equals_the_one_written_out(spec):
    kind, w = spec["kind"], spec["weight"]
    n = spec.get("agents") or spec["rows"] * spec["cols"]
    want = expected(kind, n, w, **{k: v for k, v in spec.items() if k in ("neighbours", "cols")})
    gen = build(paper_with({"generate": spec, "pinning": {"agents": [1], "gain": 0.3}}))
    np.testing.assert_array_equal(gen.graph.adjacency, want)
    # the same graph as a dense matrix and as an edge list builds the same scenario
    dense = build(paper_with({"adjacency": want.tolist(), "pinning": gen.graph.pinning.tolist()}))
    edges = [[i + 1, j + 1, want[i, j]] for i in range(n) for j in range(n) if want[i, j]]
    listed = build(paper_with({"edges": edges, "agents": n, "pinning": {"agents": [1], "gain": 0.3}}))
    for other in (dense, listed):
        np.testing.assert_array_equal(other.graph.adjacency, gen.graph.adjacency)
        np.testing.assert_array_equal(other.graph.pinning, gen.graph.pinning)


@settings(max_examples=30, deadline=None)
@given(st.integers(3, 40), st.integers(1, 3), st.integers(0, 2**31 - 1))
def test_a_random_graph_has_its_in_degree_and_its_seed_decides_it(n, k, seed):
    spec = {"kind": "random", "agents": n, "in_degree": min(k, n - 1), "weight": 0.5, "seed": seed}
    graph = {"generate": spec, "pinning": {"fraction": 1.0, "gain": 0.3}}
    a = build(paper_with(graph)).graph.adjacency
    assert np.all(np.count_nonzero(a, axis=1) == min(k, n - 1)) and not np.any(np.diag(a))
    np.testing.assert_array_equal(a, build(paper_with(graph)).graph.adjacency)


def test_pinning_tables_name_their_followers():
    n = 25
    ring = {"kind": "ring", "agents": n, "neighbours": 2, "weight": 0.5}
    b = build(paper_with({"generate": ring, "pinning": {"every": 10, "gain": 0.3}})).graph.pinning
    assert np.flatnonzero(b).tolist() == [0, 10, 20] and set(b[b > 0]) == {0.3}
    b = build(paper_with({"generate": ring, "pinning": {"agents": [2, 25], "gain": 0.4}})).graph.pinning
    assert np.flatnonzero(b).tolist() == [1, 24]
    drawn = {"fraction": 0.2, "gain": 0.3, "seed": 5}
    b1 = build(paper_with({"generate": ring, "pinning": drawn})).graph.pinning
    assert np.count_nonzero(b1) == 5
    np.testing.assert_array_equal(b1, build(paper_with({"generate": ring, "pinning": drawn})).graph.pinning)


def test_drawn_values_are_seeded_bounded_and_shaped():
    ring = {"generate": {"kind": "ring", "agents": 50, "weight": 0.5}, "pinning": {"every": 5, "gain": 0.3}}
    raw = paper_with(
        ring,
        x0={"uniform": [-1.0, 1.0], "seed": 2},
        v0={"normal": [0.0, 0.1], "seed": 3, "components": 2},
        unmatched=[{"amp": {"uniform": [0.5, 2.0], "seed": 4}, "omega": 0.2}],
    )
    raw["plant"]["x0"] = {"uniform": [-1.0, 1.0], "seed": 2, "components": 2}
    sc = build(raw)
    assert sc.x0.shape == (50, 2) and sc.v0.shape == (50, 2)
    assert np.all((sc.x0 >= -1.0) & (sc.x0 <= 1.0)) and np.unique(sc.x0).size == 100
    amp = sc.plant.unmatched.amp[0]
    assert np.all((amp >= 0.5) & (amp <= 2.0)) and np.unique(amp[:, 0]).size == 50
    np.testing.assert_array_equal(build(raw).x0, sc.x0)
    other = json.loads(json.dumps(raw))
    other["plant"]["x0"]["seed"] = 9
    assert not np.array_equal(build(other).x0, sc.x0)
    assert isinstance(sc.raw["plant"]["x0"], dict)  # the scenario keeps the compact form


def test_the_1000_ring_fits_in_2_kb_and_its_explicit_form_loads_to_the_same_scenario(tmp_path):
    assert RING.stat().st_size < 2048
    sc = load(RING)
    assert sc.n == 1000 and np.count_nonzero(sc.graph.adjacency) == 2000
    assert np.flatnonzero(sc.graph.pinning).tolist() == list(range(0, 1000, 10))
    out = tmp_path / "ring.json"
    assert main(["scenario", "expand", str(RING), "--out", str(out)]) == 0
    again = load(out)
    assert len(json.loads(out.read_text())["graph"]["edges"]) == 2000
    for name in ("x0", "v0"):
        np.testing.assert_array_equal(getattr(again, name), getattr(sc, name))
    np.testing.assert_array_equal(again.graph.adjacency, sc.graph.adjacency)
    np.testing.assert_array_equal(again.plant.unmatched.amp, sc.plant.unmatched.amp)
    assert explicit_form(again)["graph"] == explicit_form(sc)["graph"]


@pytest.mark.parametrize(
    "graph, needle",
    [
        ({"pinning": [0.3]}, "graph: expected exactly one of adjacency, edges, generate (got none)"),
        ({"edges": [[1, 2, 0.5]], "adjacency": [[0.0]], "pinning": [0.3]}, "graph: expected exactly one"),
        ({"edges": [[1, 1, 0.5]], "pinning": [0.3]}, "graph.edges[0]: follower 1 hears itself"),
        ({"edges": [[1, 2, 0.5], [1, 2, 0.1]], "pinning": [0.3, 0.0]}, "graph.edges[1]: 1 hears 2 twice"),
        ({"edges": [[1, 5, 0.5]], "agents": 3, "pinning": [0.3] * 3}, "graph.edges[0]: follower 5 is beyond"),
        ({"edges": [[1, 2, -0.5]], "pinning": [0.3, 0.0]}, "graph.edges[0][2]: a weight must be > 0"),
        ({"generate": {"kind": "torus", "agents": 4}, "pinning": [0.3] * 4}, "graph.generate.kind: expected one of"),
        ({"generate": {"kind": "ring", "agents": 4, "neighbours": 4}, "pinning": [0.3] * 4}, "neighbours: 4 is more"),
        ({"generate": {"kind": "ring", "agents": 4, "fanout": 2}, "pinning": [0.3] * 4}, "graph.generate.fanout"),
        ({"generate": {"kind": "grid", "rows": 2, "cols": 2, "agents": 5}, "pinning": [0.3] * 5}, "not rows x cols"),
        ({"generate": {"kind": "ring", "agents": 4}, "pinning": {"every": 2}}, "graph.pinning.gain: missing"),
        ({"generate": {"kind": "ring", "agents": 4}, "pinning": {"agents": [9], "gain": 1}}, "follower 9 is beyond"),
        ({"generate": {"kind": "ring", "agents": 4}, "pinning": {"every": 2, "fraction": 0.5}}, "not every and"),
        ({"generate": {"kind": "line", "agents": 4, "neighbours": 1}, "pinning": {"agents": [4], "gain": 1}},
         "graph: followers 1, 2, 3 (numbered from 1) cannot be reached"),
    ],
)  # fmt: skip
def test_a_bad_graph_is_one_error_naming_its_key(graph, needle):
    raw = paper_with({"adjacency": [[0.0]], "pinning": [0.3]})
    raw["graph"] = graph
    n = 4 if "generate" in graph else 2
    raw["plant"]["x0"], raw["plant"]["v0"] = [0.0] * n, [0.0] * n
    with pytest.raises(ScenarioError) as info:
        build(raw)
    assert needle in str(info.value), str(info.value)


@pytest.mark.parametrize(
    "x0, needle",
    [
        ({"uniform": [1.0, -1.0], "seed": 1}, "plant.x0.uniform: low 1.0 is above high -1.0"),
        ({"uniform": [0.0, 1.0]}, "plant.x0.seed: missing"),
        ({"normal": [0.0, -1.0], "seed": 1}, "plant.x0.normal: the standard deviation must be >= 0"),
        ({"uniform": [0.0, 1.0], "normal": [0.0, 1.0], "seed": 1}, "plant.x0: expected one of"),
        ({"uniform": [0.0], "seed": 1}, "plant.x0.uniform: expected [low, high]"),
        ({"uniform": [0.0, 1.0], "seed": 1, "scale": 2}, "plant.x0.scale: unknown key"),
    ],
)
def test_a_bad_draw_is_one_error_naming_its_key(x0, needle, tmp_path, capsys):
    raw = paper_with({"generate": {"kind": "ring", "agents": 5}, "pinning": {"every": 2, "gain": 0.3}}, x0=x0)
    with pytest.raises(ScenarioError) as info:
        build(raw)
    assert needle in str(info.value), str(info.value)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(raw), encoding="utf-8")
    assert main(["scenario", "expand", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "Traceback" not in err[0]


@pytest.mark.parametrize(
    "value, n, cores, want",
    [
        ("auto", 100, 2, 50),
        ("auto", 101, 2, 51),
        ("auto", 4, 2, 2),
        ("auto", 1, 8, 1),
        ("auto", 5, 1, 5),
        ("3", 4, 2, 3),
    ],
)
def test_agents_per_process_auto_is_one_controller_process_per_core(value, n, cores, want):
    k = agents_per_process(value, n, cores)
    assert k == want
    assert -(-n // k) <= cores or value != "auto"  # never more controller processes than cores


@pytest.mark.parametrize("value", ["0", "-2", "two", ""])
def test_bad_agents_per_process_is_a_one_line_error(value):
    with pytest.raises(ScenarioError, match=rf"--agents-per-process {value}: expected a number >= 1 or auto"):
        agents_per_process(value, 4, 2)
