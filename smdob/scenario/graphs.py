"""``[graph]`` in three forms: a dense ``adjacency``, an edge list, or a generated graph.

Followers are numbered from 1 in a file.  ``a_ij > 0`` means follower i hears follower j
(docs/paper.md section 1); an edge ``[i, j, w]`` says the same: i hears j with weight w.

    [graph]
    generate = { kind = "ring", agents = 1000, neighbours = 2, weight = 0.5 }
    pinning = { agents = [1, 11, 21], gain = 0.3 }    # or { every = 10, gain = 0.3 },
                                                      # or { fraction = 0.1, gain = 0.3, seed = 1 }

Generated kinds: ``ring`` (each follower hears the ``neighbours`` nearest, alternately
behind and ahead: offsets -1, +1, -2, +2, ...), ``line`` (the previous follower, and with
``neighbours = 2`` the next), ``star`` (follower 1 the hub, heard by and hearing every
other), ``grid`` (``rows`` x ``cols``, each hearing its four neighbours), ``complete``, and
``random`` (each follower hears ``in_degree`` others drawn without replacement, ``seed``).
Every form gives the same arrays as the dense form written out (tested), and reachability
from the leader is checked on the result as before.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .fields import ScenarioError, count, matrix, number, table, vector


class Edges(NamedTuple):
    """``a_ij = weights[k]`` for ``i, j = rows[k], cols[k]`` (followers from 0)."""

    rows: np.ndarray
    cols: np.ndarray
    weights: np.ndarray


FORMS = ("adjacency", "edges", "generate")
KINDS = {
    "ring": {"kind", "agents", "weight", "neighbours"},
    "line": {"kind", "agents", "weight", "neighbours"},
    "star": {"kind", "agents", "weight"},
    "grid": {"kind", "agents", "weight", "rows", "cols"},
    "complete": {"kind", "agents", "weight"},
    "random": {"kind", "agents", "weight", "in_degree", "seed"},
}


def graph_arrays(g: dict) -> tuple[int, Edges | np.ndarray, np.ndarray]:
    """``(n, edges or adjacency, pinning)`` of a ``[graph]`` table: the dense matrix for the
    ``adjacency`` form, ``(rows, cols, weights)`` (followers from 0) for the others, so
    that a large graph never becomes an n x n matrix.  Errors name the key."""
    forms = [f for f in FORMS if f in g]
    if len(forms) != 1:
        got = ", ".join(forms) if forms else "none"
        raise ScenarioError(f"graph: expected exactly one of adjacency, edges, generate (got {got})")
    if "pinning" not in g:
        raise ScenarioError("graph.pinning: missing")
    if "agents" in g and forms[0] != "edges":
        raise ScenarioError("graph.agents: only with graph.edges (generate takes its own agents)")
    if forms[0] == "adjacency":
        a = matrix("graph.adjacency", g["adjacency"])
        if a.shape[1] != a.shape[0]:
            raise ScenarioError(f"graph.adjacency: expected a square matrix, got {a.shape[0]} x {a.shape[1]}")
        n = a.shape[0]
    elif forms[0] == "edges":
        n, a = _edges(g["edges"], g.get("agents"))
    else:
        n, a = generate(table("graph.generate", g["generate"]))
    return n, a, pinning(g["pinning"], n)


def _edges(edges, agents) -> np.ndarray:
    if not isinstance(edges, list) or not edges:
        raise ScenarioError(f"graph.edges: expected a list of [i, j, weight], got {edges!r}")
    for k, e in enumerate(edges):
        if not isinstance(e, list) or len(e) != 3:
            raise ScenarioError(f"graph.edges[{k}]: expected [i, j, weight], got {e!r}")
        count(f"graph.edges[{k}][0]", e[0])
        count(f"graph.edges[{k}][1]", e[1])
        if not number(f"graph.edges[{k}][2]", e[2]) > 0:
            raise ScenarioError(f"graph.edges[{k}][2]: a weight must be > 0, got {e[2]}")
    n = count("graph.agents", agents) if agents is not None else max(max(e[0], e[1]) for e in edges)
    seen = set()
    for k, (i, j, _) in enumerate(edges):
        if i > n or j > n:
            raise ScenarioError(f"graph.edges[{k}]: follower {max(i, j)} is beyond graph.agents = {n}")
        if i == j:
            raise ScenarioError(f"graph.edges[{k}]: follower {i} hears itself")
        if (i, j) in seen:
            raise ScenarioError(f"graph.edges[{k}]: {i} hears {j} twice")
        seen.add((i, j))
    rows, cols, w = zip(*edges)
    return n, Edges(np.array(rows) - 1, np.array(cols) - 1, np.array(w, dtype=float))


def generate(spec: dict) -> tuple[int, Edges]:
    """``(n, edges)`` of a generated graph (see the module's docstring)."""
    kind = spec.get("kind")
    if kind not in KINDS:
        raise ScenarioError(f"graph.generate.kind: expected one of {', '.join(KINDS)}, got {kind!r}")
    table("graph.generate", spec, KINDS[kind])
    w = float(number("graph.generate.weight", spec.get("weight", 1.0), positive=True))
    if kind == "grid":
        height, width = (count(f"graph.generate.{k}", spec.get(k)) for k in ("rows", "cols"))
        n = count("graph.generate.agents", spec.get("agents", height * width), 2)
        if n != height * width:
            raise ScenarioError(f"graph.generate.agents: {n} is not rows x cols = {height * width}")
    else:
        if "agents" not in spec:
            raise ScenarioError("graph.generate.agents: missing")
        n = count("graph.generate.agents", spec["agents"], 2)
    idx = np.arange(n)
    rows, cols = [], []

    def hear(i, j):  # each i in ``i`` hears the matching j
        rows.append(np.asarray(i))
        cols.append(np.asarray(j))

    if kind == "ring":
        k = count("graph.generate.neighbours", spec.get("neighbours", 2))
        if k > n - 1:
            raise ScenarioError(f"graph.generate.neighbours: {k} is more than the other {n - 1} followers")
        for r in range(k):
            step = (r // 2 + 1) * (-1 if r % 2 == 0 else 1)  # -1, +1, -2, +2, ...
            hear(idx, (idx + step) % n)
    elif kind == "line":
        k = count("graph.generate.neighbours", spec.get("neighbours", 2))
        if k > 2:
            raise ScenarioError(f"graph.generate.neighbours: a line has 1 or 2, got {k}")
        hear(idx[1:], idx[:-1])
        if k == 2:
            hear(idx[:-1], idx[1:])
    elif kind == "star":
        hear(np.zeros(n - 1, dtype=int), idx[1:])
        hear(idx[1:], np.zeros(n - 1, dtype=int))
    elif kind == "grid":
        r, c = np.divmod(idx, width)
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            ok = (r + dr >= 0) & (r + dr < height) & (c + dc >= 0) & (c + dc < width)
            hear(idx[ok], ((r + dr) * width + c + dc)[ok])
    elif kind == "complete":
        i, j = np.divmod(np.arange(n * n), n)
        hear(i[i != j], j[i != j])
    else:  # random
        k = count("graph.generate.in_degree", spec.get("in_degree", 2))
        if k > n - 1:
            raise ScenarioError(f"graph.generate.in_degree: {k} is more than the other {n - 1} followers")
        rng = np.random.default_rng(count("graph.generate.seed", spec.get("seed", 0), 0))
        for i in range(n):
            others = np.delete(idx, i)
            hear(np.full(k, i), rng.choice(others, size=k, replace=False))
    # Duplicates (a ring whose offsets wrap onto the same follower) count once, as in a matrix.
    key = np.unique(np.concatenate(rows) * n + np.concatenate(cols))
    return n, Edges(key // n, key % n, np.full(key.size, w))


def pinning(spec, n: int) -> np.ndarray:
    """``b`` from a list of n gains, or a table ``{agents = [...], gain}`` (followers from 1),
    ``{every = k, gain}`` (followers 1, k + 1, 2k + 1, ...) or ``{fraction, gain, seed}``
    (that share of the followers, at least one, drawn)."""
    if not isinstance(spec, dict):
        return vector("graph.pinning", spec, n)
    given = [k for k in ("agents", "every", "fraction") if k in spec]
    if len(given) > 1:
        raise ScenarioError(f"graph.pinning: give one of agents, every, fraction, not {' and '.join(given)}")
    if "every" in spec:
        table("graph.pinning", spec, {"every", "gain"})
        chosen = np.arange(0, n, count("graph.pinning.every", spec["every"]))
    elif "agents" in spec:
        table("graph.pinning", spec, {"agents", "gain"})
        agents = spec["agents"]
        if not isinstance(agents, list) or not agents:
            raise ScenarioError(f"graph.pinning.agents: expected a list of followers, got {agents!r}")
        for k, i in enumerate(agents):
            count(f"graph.pinning.agents[{k}]", i)
            if i > n:
                raise ScenarioError(f"graph.pinning.agents[{k}]: follower {i} is beyond the {n} followers")
        chosen = np.asarray(agents, dtype=int) - 1
    elif "fraction" in spec:
        table("graph.pinning", spec, {"fraction", "gain", "seed"})
        share = float(number("graph.pinning.fraction", spec["fraction"], positive=True))
        if share > 1:
            raise ScenarioError(f"graph.pinning.fraction: must be <= 1, got {share}")
        rng = np.random.default_rng(count("graph.pinning.seed", spec.get("seed", 0), 0))
        chosen = rng.choice(n, size=max(1, round(share * n)), replace=False)
    else:
        raise ScenarioError("graph.pinning: expected a list of gains or a table with agents, every or fraction")
    if "gain" not in spec:
        raise ScenarioError("graph.pinning.gain: missing")
    b = np.zeros(n)
    b[chosen] = float(number("graph.pinning.gain", spec["gain"], positive=True))
    return b
