"""A scenario in its explicit form, for inspection (``smdob scenario expand``): the graph
as an edge list with one pinning gain per follower, and every draw replaced by its values.
The result is a scenario table that ``load`` reads back (as ``.json``) to the same
scenario, bit for bit."""

from __future__ import annotations

import copy

import numpy as np

from .draws import expand_draws
from .parts import Scenario


def explicit_form(sc: Scenario) -> dict:
    raw = copy.deepcopy(sc.raw)
    g = sc.graph
    rows = np.repeat(np.arange(g.n), np.diff(g.indptr))
    raw["graph"] = {
        "agents": sc.n,
        "edges": [[int(i) + 1, int(j) + 1, float(w)] for i, j, w in zip(rows, g.indices, g.weights)],
        "pinning": [float(b) for b in sc.graph.pinning],
    }
    raw["plant"] = expand_draws(raw["plant"], sc.n)
    if "sensors" in raw or "actuators" in raw or "clocks" in raw:
        from .hardware import expand_hardware_draws

        expand_hardware_draws(raw, sc.n)
    return raw
