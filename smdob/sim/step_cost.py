"""What a protocol step costs on the signals it meets in a run: the inputs of a scenario's
run recorded, then fed to a batch of any size (``smdob bench`` and ``smdob sweep --rates``).

An iterating step (the ``implicit`` scheme's solve) costs what its inputs make it cost,
so random numbers would measure something no run does.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from controller import make_protocol

from ..scenario import Scenario
from .runner import simulate


def recorded_inputs(sc: Scenario, ticks: int = 2000, start_s: float = 10.0) -> list[tuple[np.ndarray, ...]]:
    """``ticks`` of the protocol's inputs ``(x, v, ex, evc, v_ff)`` recorded from the scenario
    run in process, from ``start_s`` on (earlier if the run is shorter)."""
    return inputs_of(sc, simulate(sc), ticks, start_s)


def inputs_of(sc: Scenario, tr, ticks: int, start_s: float) -> list[tuple[np.ndarray, ...]]:
    """The same inputs from a run ``tr`` of ``sc`` already made."""
    g = sc.graph
    k0 = max(0, min(round(start_s * sc.rate_hz), tr.ticks_run - ticks))
    out = []
    for k in range(k0, min(k0 + ticks, tr.ticks_run)):
        x, v = tr.x[k], tr.v[k]
        v_ff = tr.w[k] if tr.w is not None else np.broadcast_to(tr.v0[k], x.shape)
        out.append((x, v, g.disagreement(x, tr.x0[k]), g.disagreement(v, tr.v0[k]), np.array(v_ff)))
    return out


def scheme_step_time(sc: Scenario, params, inputs, agents: int, blocks: int = 5) -> float:
    """Median seconds per step of the protocol ``params`` on a batch of ``agents`` fed
    ``inputs`` (from :func:`recorded_inputs`, tiled across the batch), with the scenario's
    drift as its model."""
    n = inputs[0][0].shape[0]
    reps = -(-agents // n)
    tiled = [tuple(np.ascontiguousarray(np.tile(a, (reps, 1))[:agents]) for a in step) for step in inputs]
    m = tiled[0][0].shape[1]
    model = sc.plant.dynamics.subset(np.arange(agents) % n).drift((agents, m), params.precision)
    per_step = []
    for _ in range(blocks):
        proto = make_protocol(params, model, (agents, m))
        proto.step(*tiled[0])  # first call: kernel load, and the measured initialisation
        t0 = time.perf_counter()
        for step in tiled[1:]:
            proto.step(*step)
        per_step.append((time.perf_counter() - t0) / (len(tiled) - 1))
    return statistics.median(per_step)
