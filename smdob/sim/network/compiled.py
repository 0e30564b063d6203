"""The fast virtual network's common tick compiled: every follower active, none starting,
no stale row (nominal weights), whatever the commands' fallbacks.  :class:`.fast.Loop` hands
runs of such ticks (within one plant table chunk) to :func:`steady_ticks`; every other tick
stays in Python.  The same kernels in the same order as the Python tick, so the fast path
still equals the reference network bit for bit (``tests/test_netsim.py``)."""

from __future__ import annotations

import numpy as np
from numba import njit

from controller import kernels, laws, schemes
from controller.cache import drop_stale
from plant_sim import integrator
from plant_sim.dynamics import VanDerPol
from plant_sim.integrator import rk4_period

from .. import compiled as loop_helpers
from ..compiled import (
    KINDS,
    THEOREM11,
    drift_into,
    outside,
    protocol_records,
    protocol_step,
    saturate,
    saturation_bounds,
)
from . import brackets as brackets_module
from .brackets import brackets

# It compiles the kernels, the helpers and the brackets into itself: its cache goes with any of them.
drop_stale(
    __file__, [__file__, *(m.__file__ for m in (kernels, laws, schemes, integrator, loop_helpers, brackets_module))]
)


@njit(cache=True)
def steady_ticks(k0, k1, flags, plant, tables, recs, sched, nominal, bufs, lve, inp, outs, records):
    """Ticks ``k0 .. k1 - 1``; returns the first tick not run (``k1``, or where the divergence
    check stopped)."""
    bound, kind, estimated, drift, clip = flags
    y, e, base_stride, substeps, hs, coeffs, lo, hi, u, safe = plant
    off, x0s, v0s = tables
    rec_x, rec_v, rec_x0, rec_v0, rec_vr, rec_u, rec_s, rec_dhh, rec_w, estimate_by_seq = recs
    own_sample, leader_sample, pinned, nbr_sample, nbr_row, nbr_agent, nbr_est_sample, w_seq, cmd_tick, fallback = sched
    ws, ps, ww, pw = nominal
    lead_v, ew, held = bufs
    w, step, degree, implicit = lve
    a, b, bc = coeffs
    n, m = inp.x.shape
    for k in range(k0, k1):
        row = k - k0 + off
        rec_x[k], rec_v[k] = y[0], y[1]
        rec_x0[k], rec_v0[k] = x0s[row], v0s[row]
        brackets(rec_x, rec_v, rec_x0, rec_v0, estimate_by_seq, w if estimated else inp.v, own_sample[k],
                 leader_sample[k], pinned, nbr_sample[k], nbr_row, nbr_agent, ws, ps, nbr_est_sample[k], ww, pw,
                 estimated, inp.x, inp.v, lead_v, inp.ex, inp.evc, ew)  # fmt: skip
        if estimated:
            inp.v_ff[:, :] = w
            kernels.cao_ren_step(w, ew, step, degree, implicit)  # Cao-Ren estimate
            for i in range(n):
                estimate_by_seq[w_seq[k, i], i] = w[i]  # the estimates sent at tick k
        else:
            inp.v_ff[:, :] = lead_v
        drift_into(inp, coeffs, drift, 0, n)
        vr, sliding = protocol_step(kind, inp, False, outs, records)
        rec_vr[k], rec_s[k] = vr, sliding
        if kind == THEOREM11:
            rec_dhh[k] = outs[1].dh_hat
        if estimated:
            rec_w[k] = inp.v_ff
        for i in range(n):  # the commands the plant holds (the safe one on a fallback)
            for j in range(m):
                held[i, j] = safe[i, j] if fallback[k, i] else rec_vr[cmd_tick[k, i], i, j]
        saturate(held, clip, lo, hi, u, 0, n)
        rk4_period(y, e, base_stride * row, substeps, hs, u, a, b, bc)  # eq. (19)
        rec_u[k] = u
        if k % 64 == 63 and outside(y, bound):
            return k + 1
    return k1


class SteadyTicks:
    """The arguments of :func:`steady_ticks` for one run of the fast loop, built once."""

    def __init__(self, loop):
        sc, sched, plant, proto = loop.sc, loop.sched, loop.plant, loop.proto
        n, m = sc.n, sc.m
        self.loop, self.plant = loop, plant
        z = np.zeros((n, m))
        self.inp = kernels.Inputs(loop.own_x, loop.own_v, loop.ex, loop.evc, z.copy(), z.copy())
        self.outs = (kernels.Outputs(z.copy(), z.copy()), kernels.Theorem11Outputs(z.copy(), z.copy(), z.copy()))
        self.u = z.copy()
        clip, lo, hi = saturation_bounds(sc)
        self.flags = (float(sc.divergence_bound), KINDS[sc.protocol.protocol], sc.estimated,
                      isinstance(plant.dynamics, VanDerPol), clip)  # fmt: skip
        self.fixed = (plant.dynamics.coefficients(n, m), lo, hi, self.u, np.ascontiguousarray(loop.safe, dtype=float))
        empty = np.zeros((1, n, m))
        self.recs = (loop.rec_x, loop.rec_v, loop.rec_x0, loop.rec_v0, loop.rec_vr, loop.rec_u, loop.rec_sliding,
                     empty if loop.rec_dh_hat is None else loop.rec_dh_hat,
                     empty if loop.rec_w is None else loop.rec_w, loop.estimate_by_seq)  # fmt: skip
        self.sched = tuple(
            np.ascontiguousarray(a)
            for a in (sched.own_sample, sched.leader_sample, sched.pinned, sched.neighbour_sample,
                      sched.neighbour_row, sched.neighbour_agent, sched.neighbour_estimate_sample,
                      sched.estimate_seq, sched.command_tick, sched.fallback)
        )  # fmt: skip
        self.nominal = tuple(np.ascontiguousarray(a, dtype=float) for a in sched.weights.nominal)
        self.bufs = (loop.lead_v, loop.ew, z.copy())
        if sc.estimated:
            w, step, degree, implicit = loop.lve.kernel_args()
            self.lve = (w, step, degree, implicit)
        else:
            self.lve = (z.copy(), 0.0, np.ones(n), False)
        self.records = protocol_records(sc, proto)

    def run(self, k0: int, k1: int, off: int, e, x0s, v0s) -> int:
        plant = self.plant
        coeffs, lo, hi, u, safe = self.fixed
        state = (plant.y, e, 2 * plant.substeps, plant.substeps, plant.hs, coeffs, lo, hi, u, safe)
        tables = (off, *(np.ascontiguousarray(a, dtype=np.float64) for a in (x0s, v0s)))
        self.loop.proto.set_started(True)
        got = steady_ticks(k0, k1, self.flags, state, tables, self.recs, self.sched, self.nominal, self.bufs,
                           self.lve, self.inp, self.outs, self.records)  # fmt: skip
        plant.advance_to(got, u)
        return got
