"""In-process closed loop in virtual time: plant, network (ideal here) and controllers on one tick.

Tick k: the plant's state at ``t_k = k / rate`` is what every controller sees; all
controllers step on it (the batch protocol computes, row by row, what each follower's
own controller would compute from its neighbours); the commands are held over
``[t_k, t_k+1)``.  Leader-velocity estimates are exchanged the same way: at tick k
follower i uses its neighbours' estimates of the end of tick k - 1.
"""

from __future__ import annotations

import os
import time

import numpy as np

from controller import make_protocol

from ..results.running import RunningStats
from ..results.trajectories import Trajectories, with_exogenous
from ..scenario import Scenario, build_plant

THREADS_FROM = 256  # followers from which a batch's step is shared by every core's thread


def batch_threads(n: int) -> int:
    """Threads for a batch of ``n`` followers: one per core from :data:`THREADS_FROM` on (a
    step's work then outweighs the threads' start), else 1; the values are the same."""
    return len(os.sched_getaffinity(0)) if n >= THREADS_FROM else 1


def simulate(sc: Scenario, record_every: int = 1) -> Trajectories:
    """Run the scenario's closed loop in virtual time and record it, every tick or (a
    divisor of the ticks) every ``record_every``-th: then the summary's figures come from
    full-rate running sums (:class:`smdob.results.running.RunningStats`), and memory is
    bounded by the recording, not by n x ticks.

    Each tick steps the followers' objects, whose arithmetic is the C core's, as every
    other engine does.

    A run that leaves ``metrics.divergence_bound`` (or turns non-finite) stops within
    64 ticks; ``ticks_run`` says where.  numpy's overflow warnings on the way there
    are silenced: the divergence is reported, not warned about.

    With ``[clocks]`` each controller steps at its own clock's instants, which the batch
    loop cannot do: the run goes message by message through the controllers' own code
    (:func:`smdob.sim.network.simulate_network_reference`, ideal links), every tick
    recorded.
    """
    if sc.clocks is not None:
        if record_every != 1:
            raise ValueError(f"--record-every {record_every}: a [clocks] run records every tick")
        from .network.reference import simulate_network_reference

        return simulate_network_reference(sc)
    with np.errstate(over="ignore", invalid="ignore"):
        return _simulate(sc, record_every)


def _simulate(sc: Scenario, every: int) -> Trajectories:
    wall0 = time.perf_counter()
    n, m, ticks = sc.n, sc.m, sc.ticks
    graph = sc.graph
    plant = build_plant(sc)
    precision = sc.protocol.precision  # the core's build the law steps on; the plant stays double
    proto = make_protocol(sc.protocol, plant.dynamics.drift((n, m), precision), (n, m))
    proto.threads = batch_threads(n)
    estimated = sc.estimated
    lve = sc.leader_velocity_estimator()
    pinned = graph.pinning[:, None] > 0
    theorem11 = sc.protocol.protocol == "theorem11"

    if ticks % every:
        raise ValueError(f"record_every = {every} does not divide the run's {ticks} ticks")
    rows = ticks // every
    rec_x = np.full((rows + 1, n, m), np.nan)
    rec_v = np.full((rows + 1, n, m), np.nan)
    rec_vr = np.full((rows, n, m), np.nan)
    rec_u = np.full((rows, n, m), np.nan)
    rec_s = np.full((rows, n, m), np.nan)
    rec_dhh = np.full((rows, n, m), np.nan) if theorem11 else None
    rec_w = np.full((rows, n, m), np.nan) if estimated else None
    rec_dh = np.full((rows + 1, n, m), np.nan)  # the tables' dh at each kept tick the loop runs
    stats = RunningStats(sc, n) if every > 1 else None
    bound = sc.divergence_bound

    if estimated:  # its own velocity as its sensor reads it, or v0 if pinned
        lve.start(np.where(pinned, plant.leader_state()[1], plant.measured()[1]))
    recs = (rec_x, rec_v, rec_vr, rec_u, rec_s, rec_dhh, rec_w, rec_dh)
    k = 0
    for k in range(ticks):
        x, v = plant.x, plant.v
        x0, v0 = plant.leader_state()
        r, kept = divmod(k, every)
        kept = kept == 0
        if kept:
            rec_x[r], rec_v[r], rec_dh[r] = x, v, plant.unmatched_now()
        if stats is not None:
            stats.state(k, x, v, x0, v0)
        x, v = plant.measured()  # what the controllers read: the state itself without [sensors]
        if estimated:
            v_ff = lve.w.copy()
            if kept:
                rec_w[r] = v_ff
            lve.step(graph.disagreement(v_ff, v0, precision))
        else:
            v_ff = v0
        ex = graph.disagreement(x, x0, precision)  # bracket of (7)/(29)
        evc = graph.disagreement(v, v0, precision)  # bracket of (9)/(31)
        vr = proto.step(x, v, ex, evc, v_ff)
        if stats is not None:
            stats.tick(k, vr, proto.dh_hat if theorem11 else None, plant.unmatched_now())
        plant.step(vr)
        if kept:
            rec_vr[r], rec_u[r], rec_s[r] = vr, plant.u, proto.sliding
            if theorem11:
                rec_dhh[r] = proto.dh_hat
        if k % 64 == 63 and not (np.abs(plant.x).max() <= bound and np.abs(plant.v).max() <= bound):
            k += 1
            break  # diverged (NaN fails the comparison too)
    else:
        k = ticks
    return _finish(sc, plant, recs, stats, k, rows, wall0, every)


def _finish(sc, plant, recs, stats, k: int, rows: int, wall0: float, every: int) -> Trajectories:
    """The last state (a run that finished), then the exogenous signals and the actuator's
    clipping, vectorised after the loop."""
    rec_x, rec_v = recs[0], recs[1]
    if k == sc.ticks:
        rec_x[rows], rec_v[rows] = plant.x, plant.v
        if stats is not None:
            stats.state(k, plant.x, plant.v, *plant.leader_state())
    filled = -(-k // every)  # the rows of the ticks run: the rest, the last state's, from at_ticks
    return with_exogenous(sc, *recs[:7], k, wall0, every, stats, dh=(recs[7], filled))
