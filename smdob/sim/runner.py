"""In-process closed loop in virtual time: plant, network (ideal here) and controllers on one tick.

Tick k: the plant's state at ``t_k = k / rate`` is what every controller sees; all
controllers step on it (the batch protocol computes, row by row, what each follower's
own controller would compute from its neighbours); the commands are held over
``[t_k, t_k+1)``.  Leader-velocity estimates are exchanged the same way: at tick k
follower i uses its neighbours' estimates of the end of tick k - 1.
"""

from __future__ import annotations

import time

import numpy as np

from controller import make_protocol

from ..results.trajectories import Trajectories, with_exogenous
from ..scenario import Scenario, build_plant


def simulate(sc: Scenario) -> Trajectories:
    """Run the scenario's closed loop in virtual time and record it.

    A run that leaves ``metrics.divergence_bound`` (or turns non-finite) stops within
    64 ticks; ``ticks_run`` says where.  numpy's overflow warnings on the way there
    are silenced: the divergence is reported, not warned about.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        return _simulate(sc)


def _simulate(sc: Scenario) -> Trajectories:
    wall0 = time.perf_counter()
    n, m, ticks = sc.n, sc.m, sc.ticks
    graph = sc.graph
    plant = build_plant(sc)
    proto = make_protocol(sc.protocol, plant.dynamics.f, (n, m))
    estimated = sc.estimated
    lve = sc.leader_velocity_estimator()
    pinned = graph.pinning[:, None] > 0
    theorem11 = sc.protocol.protocol == "theorem11"

    rec_x = np.full((ticks + 1, n, m), np.nan)
    rec_v = np.full((ticks + 1, n, m), np.nan)
    rec_vr = np.full((ticks, n, m), np.nan)
    rec_u = np.full((ticks, n, m), np.nan)
    rec_s = np.full((ticks, n, m), np.nan)
    rec_dhh = np.full((ticks, n, m), np.nan) if theorem11 else None
    rec_w = np.full((ticks, n, m), np.nan) if estimated else None
    bound = sc.divergence_bound

    if estimated:
        lve.start(np.where(pinned, plant.leader_state()[1], sc.v0))  # own velocity, or v0 if pinned
    k = 0
    for k in range(ticks):
        x, v = plant.x, plant.v
        x0, v0 = plant.leader_state()
        rec_x[k], rec_v[k] = x, v
        if estimated:
            v_ff = lve.w.copy()
            rec_w[k] = v_ff
            lve.step(graph.disagreement(v_ff, v0))
        else:
            v_ff = v0
        ex = graph.disagreement(x, x0)  # bracket of (7)/(29)
        evc = graph.disagreement(v, v0)  # bracket of (9)/(31)
        vr = proto.step(x, v, ex, evc, v_ff)
        plant.step(vr)
        rec_vr[k], rec_u[k], rec_s[k] = vr, plant.u, proto.sliding
        if theorem11:
            rec_dhh[k] = proto.dh_hat
        if k % 64 == 63 and not (np.abs(plant.x).max() <= bound and np.abs(plant.v).max() <= bound):
            k += 1
            break  # diverged (NaN fails the comparison too)
    else:
        k = ticks
    if k == ticks:
        rec_x[k], rec_v[k] = plant.x, plant.v
    # the exogenous signals and the actuator's clipping, vectorised after the loop
    return with_exogenous(sc, rec_x, rec_v, rec_vr, rec_u, rec_s, rec_dhh, rec_w, k, wall0)
