"""The in-process closed loop compiled over ticks (``smdob sim``'s default engine).

:func:`smdob.sim.runner.simulate` with ``engine="python"`` steps the objects tick by tick
from Python; here one compiled call runs a whole table chunk of ticks (up to 2048): the
leader-velocity estimator, the brackets, the protocol, eq. (20)'s saturation, the plant's
RK4 and the recording, calling the same compiled per-element kernels in the same order
on the same records.  So the two engines agree bit for bit (tested), and so does lockstep
over zenoh, which runs the step objects.  Python runs once a chunk: the exogenous tables.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numba import njit, prange

from controller import kernels, laws, make_protocol, schemes
from controller.cache import drop_stale
from plant_sim import integrator
from plant_sim.dynamics import VanDerPol
from plant_sim.integrator import rk4_period as kernels_rk4
from plant_sim.integrator import rk4_rows
from plant_sim.saturation import NoSaturation

from ..results import running
from ..results.running import state_sums, tick_sums

# The loop compiles every kernel it calls into itself: its cache goes when any of them changes.
drop_stale(
    __file__, [__file__, kernels.__file__, laws.__file__, schemes.__file__, integrator.__file__, running.__file__]
)

NONE, THEOREM7, THEOREM11 = 0, 1, 2
KINDS = {"none": NONE, "theorem7": THEOREM7, "theorem11": THEOREM11}


@njit(cache=True, inline="always")
def drift_into(inp, coeffs, drift, r0, r1):
    """``fx = f(x, v)`` of eq. (38), ``(b - b c x x) v - a x`` (0 for the double integrator),
    followers ``r0 .. r1 - 1``."""
    a, b, bc = coeffs
    m = inp.x.shape[1]
    for i in range(r0, r1):
        for j in range(m):
            x, v = inp.x[i, j], inp.v[i, j]
            inp.fx[i, j] = (b[i, j] - bc[i, j] * x * x) * v - a[i, j] * x if drift else 0.0


@njit(cache=True, inline="always")
def protocol_rows(kind, inp, first, outs, records, r0, r1):
    """The protocol's kernel on followers ``r0 .. r1 - 1`` of ``inp``."""
    st7, par7, st11, par11, scalars = records
    out2, out3 = outs
    if kind == THEOREM11:
        kernels.theorem11_rows(inp, st11, par11, first, out3, r0, r1)  # (22)-(33)
    elif kind == THEOREM7:
        kernels.theorem7_rows(inp, st7, par7, first, out2, r0, r1)  # (7)-(16)
    else:
        kernels.none_rows(inp, scalars, out2, r0, r1)  # the baseline


@njit(cache=True, inline="always")
def protocol_step(kind, inp, first, outs, records):
    """The protocol's kernel on ``inp``; returns ``(vr, sliding)``."""
    st7, par7, st11, par11, scalars = records
    out2, out3 = outs
    if kind == THEOREM11:
        kernels.theorem11_step(inp, st11, par11, first, out3)  # (22)-(33)
        return out3.command, out3.sliding
    if kind == THEOREM7:
        kernels.theorem7_step(inp, st7, par7, first, out2)  # (7)-(16)
    else:
        kernels.none_step(inp, scalars, out2)  # the baseline
    return out2.command, out2.sliding


@njit(cache=True, inline="always")
def saturate(vr, clip, lo, hi, u, r0, r1):
    """``u = clip(vr, lo, hi)``, eq. (20), as ``np.maximum`` then ``np.minimum`` (NaN stays),
    followers ``r0 .. r1 - 1``."""
    m = vr.shape[1]
    for i in range(r0, r1):
        for j in range(m):
            c = vr[i, j]
            if clip:
                c = c if not c < lo[i, j] else lo[i, j]
                c = c if not c > hi[i, j] else hi[i, j]
            u[i, j] = c


@njit(cache=True, inline="always")
def outside(y, bound):
    """Whether some state left ``bound`` (or is not finite)."""
    n, m = y.shape[1], y.shape[2]
    for i in range(n):
        for j in range(m):
            if not (abs(y[0, i, j]) <= bound and abs(y[1, i, j]) <= bound):
                return True
    return False


@njit(cache=True)
def tick_inputs(k, every, estimated, y, w, x0, v0, x, v, v_ff, recs, stats):
    """A tick's start, before any follower steps: the states and the estimates (or ``v0``)
    copied into the inputs, recorded on a kept tick, the states into the running sums.
    Not inlined: inlined into :func:`closed_loop_threads`, numba's parfor pass moved its
    array copies across the ``prange`` over the blocks (the recorded commands came out
    wrong), as it may with any array expression it sees whose order a call decides."""
    rec_x, rec_v, rec_w = recs[0], recs[1], recs[6]
    use_stats, tail0, ex2, ex_n, ex_max, ev2 = stats[0], stats[1], stats[2], stats[3], stats[4], stats[5]
    keep, r = k % every == 0, k // every
    x[:, :] = y[0]
    v[:, :] = y[1]
    if keep:
        rec_x[r], rec_v[r] = y[0], y[1]
    if use_stats:
        state_sums(y[0], y[1], x0, v0, k >= tail0, ex2, ex_n, ex_max, ev2, stats[10])
    if estimated:  # the estimate before this step's update feeds (7)/(29)
        v_ff[:, :] = w
        if keep:
            rec_w[r] = w
    else:
        for i in range(x.shape[0]):
            v_ff[i, :] = v0


@njit(cache=True)
def tick_outputs(k, every, theorem11, vr, u, sliding, dh_hat, lo, hi, dh, recs, stats):
    """A tick's end, after every follower stepped: the command and the estimate into the
    running sums, and the tick's outputs recorded on a kept tick, with the unmatched
    disturbance ``dh`` the plant's tables hold for it (not computed again after the run)."""
    rec_vr, rec_u, rec_s, rec_dhh, rec_dh = recs[2], recs[3], recs[4], recs[5], recs[7]
    use_stats, tail0, est2, est_n, clip_tail, known_tail = stats[0], stats[1], stats[6], stats[7], stats[8], stats[9]
    if use_stats:
        est = theorem11 and k >= tail0
        tick_sums(vr, lo, hi, dh_hat if est else stats[11], dh, k >= tail0, est, clip_tail, known_tail, est2, est_n,
                  stats[10])  # fmt: skip
    if k % every == 0:
        r = k // every
        rec_vr[r], rec_u[r], rec_s[r], rec_dh[r] = vr, u, sliding, dh
        if theorem11:
            rec_dhh[r] = dh_hat


@njit(cache=True)
def closed_loop(k0, k1, flags, plant, tables, graph, lve, inp, outs, recs, stats, records):
    """Ticks ``k0 .. k1 - 1`` of the loop of :func:`smdob.sim.runner.simulate`; returns the
    first tick not run (``k1``, or where the divergence check stopped it)."""
    every, bound, kind, start, estimated, drift, clip = flags
    y, e, base_stride, substeps, hs, coeffs, lo, hi, u = plant
    off, x0s, v0s, dhs = tables
    pin, indptr, indices, weights = graph
    w, d_buf, lve_step, degree, implicit = lve
    a, b, bc = coeffs
    n = inp.x.shape[0]
    for k in range(k0, k1):
        row = k - k0 + off
        x0, v0 = x0s[row], v0s[row]
        tick_inputs(k, every, estimated, y, w, x0, v0, inp.x, inp.v, inp.v_ff, recs, stats)
        if estimated:
            kernels.disagreement_step(inp.v_ff, v0, pin, indptr, indices, weights, d_buf)
            kernels.cao_ren_step(w, d_buf, lve_step, degree, implicit)  # Cao-Ren estimate
        kernels.disagreement_step(inp.x, x0, pin, indptr, indices, weights, inp.ex)  # bracket of (7)/(29)
        kernels.disagreement_step(inp.v, v0, pin, indptr, indices, weights, inp.evc)  # bracket of (9)/(31)
        drift_into(inp, coeffs, drift, 0, n)
        vr, sliding = protocol_step(kind, inp, start and k == 0, outs, records)
        saturate(vr, clip, lo, hi, u, 0, n)
        kernels_rk4(y, e, base_stride * row, substeps, hs, u, a, b, bc)  # eq. (19)
        tick_outputs(k, every, kind == THEOREM11, vr, u, sliding, outs[1].dh_hat, lo, hi, dhs[row], recs, stats)
        if k % 64 == 63 and outside(y, bound):
            return k + 1  # diverged (NaN fails the comparison too)
    return k1


FLAT_PARAMS = 42  # 3 + 11 (Theorem 7), 3 + 11 + 11 (Theorem 11), 3 (the scalars): unflat_params' offsets


def flat_params(records) -> np.ndarray:
    """The parameter records of :func:`protocol_records` (``par7``, ``par11``, ``scalars``:
    numbers only) as one float array, for :func:`unflat_params` in a thread."""
    _, par7, _, par11, scalars = records
    fields = (*par7.scalars, *par7.obs, *par11.scalars, *par11.obs_x, *par11.obs_alpha, *scalars)
    if len(fields) != FLAT_PARAMS:  # a field added to a record moves unflat_params' offsets
        raise RuntimeError(f"flat_params: {len(fields)} numbers, unflat_params reads {FLAT_PARAMS}")
    return np.array(fields, dtype=np.float64)


@njit(cache=True, inline="always")
def _observer(q, i):
    """The :class:`~controller.kernels.ObserverParams` at ``q[i:i + 11]``."""
    floats = (q[i], q[i + 1], q[i + 2], q[i + 3], q[i + 4], q[i + 5], q[i + 6], q[i + 7], q[i + 8])
    return kernels.ObserverParams(*floats, int(q[i + 9]), int(q[i + 10]))


@njit(cache=True, inline="always")
def unflat_params(q):
    """The records of :func:`flat_params` back (the same numbers, the same record types)."""
    par7 = kernels.Theorem7Params(kernels.ProtocolScalars(q[0], q[1], q[2]), _observer(q, 3))
    par11 = kernels.Theorem11Params(kernels.ProtocolScalars(q[14], q[15], q[16]), _observer(q, 17), _observer(q, 28))
    return par7, par11, kernels.ProtocolScalars(q[39], q[40], q[41])


@njit(cache=True)
def follower_block(
    r0, r1, first, kind, estimated, drift, clip, x0, v0, pin, indptr, indices, weights,
    w, d_buf, lve_step, degree, implicit, x, v, ex, evc, v_ff, fx, c2, s2, c3, s3, d3,
    zv, s7, a7, i7, zx, ah, s11, a11, i11, s12, a12, i12, params,
    y, e, base, substeps, hs, a, b, bc, lo, hi, u,
):  # fmt: skip
    """One tick's per-follower work on followers ``r0 .. r1 - 1``: the Cao-Ren estimate, the
    brackets, the protocol, eq. (20) and the plant's RK4, the serial loop's kernels in its
    order.  It takes the records' arrays one by one and builds the records here: numba
    hands no record of arrays into a ``prange`` body (and one built inside the body lost
    its writes), while one built in a function the body calls works as anywhere; the
    parameter records come as one array (:func:`flat_params`), for the same reason."""
    par7, par11, scalars = unflat_params(params)
    inputs = kernels.Inputs(x, v, ex, evc, v_ff, fx)
    st7 = kernels.Theorem7State(zv, kernels.ObserverState(s7, a7, i7))
    st11 = kernels.Theorem11State(zx, ah, kernels.ObserverState(s11, a11, i11), kernels.ObserverState(s12, a12, i12))
    outs = (kernels.Outputs(c2, s2), kernels.Theorem11Outputs(c3, s3, d3))
    if estimated:
        kernels.disagreement_rows(v_ff, v0, pin, indptr, indices, weights, d_buf, r0, r1)
        kernels.cao_ren_rows(w, d_buf, lve_step, degree, implicit, r0, r1)  # Cao-Ren estimate
    kernels.disagreement_rows(x, x0, pin, indptr, indices, weights, ex, r0, r1)  # bracket of (7)/(29)
    kernels.disagreement_rows(v, v0, pin, indptr, indices, weights, evc, r0, r1)  # bracket of (9)/(31)
    drift_into(inputs, (a, b, bc), drift, r0, r1)
    protocol_rows(kind, inputs, first, outs, (st7, par7, st11, par11, scalars), r0, r1)
    saturate(c3 if kind == THEOREM11 else c2, clip, lo, hi, u, r0, r1)
    rk4_rows(y, e, base, substeps, hs, u, a, b, bc, r0, r1)  # eq. (19)


@njit(cache=True, parallel=True)
def closed_loop_threads(k0, k1, flags, plant, tables, graph, lve, inp, outs, recs, stats, records, bounds, params):
    """:func:`closed_loop` with each tick's per-follower work split across threads: follower
    block ``bounds[c] .. bounds[c + 1] - 1`` on thread ``c`` (:func:`follower_block`).  Every
    follower's arithmetic is the serial loop's, on the same operands (the brackets read
    copies made before the split, the plant writes its own rows), and the sums over
    followers stay serial, in order: the two loops agree bit for bit (tested)."""
    every, bound, kind, start, estimated, drift, clip = flags
    y, e, base_stride, substeps, hs, coeffs, lo, hi, u = plant
    off, x0s, v0s, dhs = tables
    pin, indptr, indices, weights = graph
    w, d_buf, lve_step, degree, implicit = lve
    st7, _, st11, _, _ = records  # the parameters come flat, in params
    a, b, bc = coeffs
    x, v, ex, evc, v_ff, fx = inp
    out2, out3 = outs
    c2, s2, c3, s3, d3 = out2.command, out2.sliding, out3.command, out3.sliding, out3.dh_hat
    zv, s7, a7, i7 = st7.zv, st7.obs.s_hat, st7.obs.a_hat, st7.obs.integral
    zx, ah, o1, o2 = st11.zx, st11.alpha_hat, st11.obs_x, st11.obs_alpha
    s11, a11, i11, s12, a12, i12 = o1.s_hat, o1.a_hat, o1.integral, o2.s_hat, o2.a_hat, o2.integral
    vr = c3 if kind == THEOREM11 else c2
    sliding = s3 if kind == THEOREM11 else s2
    for k in range(k0, k1):
        row = k - k0 + off
        x0, v0 = x0s[row], v0s[row]
        tick_inputs(k, every, estimated, y, w, x0, v0, x, v, v_ff, recs, stats)
        first = start and k == 0
        base = base_stride * row
        for c in prange(bounds.size - 1):
            follower_block(
                bounds[c], bounds[c + 1], first, kind, estimated, drift, clip, x0, v0, pin, indptr, indices, weights,
                w, d_buf, lve_step, degree, implicit, x, v, ex, evc, v_ff, fx, c2, s2, c3, s3, d3,
                zv, s7, a7, i7, zx, ah, s11, a11, i11, s12, a12, i12, params,
                y, e, base, substeps, hs, a, b, bc, lo, hi, u,
            )  # fmt: skip
        tick_outputs(k, every, kind == THEOREM11, vr, u, sliding, d3, lo, hi, dhs[row], recs, stats)
        if k % 64 == 63 and outside(y, bound):
            return k + 1  # diverged (NaN fails the comparison too)
    return k1


def dummies(sc, m: int):
    """Records of the right types for the protocols a run does not use (the compiled loop
    takes all three kinds' records, so that one compiled version serves every run)."""
    out = {}
    for kind in ("theorem7", "theorem11"):
        params = dataclasses.replace(sc.protocol, protocol=kind)
        out[kind] = make_protocol(params, lambda x, v: np.zeros_like(x), (1, m)).kernel_records()
    return out


def protocol_records(sc, proto) -> tuple:
    """``(st7, par7, st11, par11, scalars)`` for :func:`protocol_step`: the run's protocol's
    own records, and dummies of the right types for the others."""
    d = dummies(sc, sc.m)
    kind = sc.protocol.protocol
    st, par = proto.kernel_records()
    st7, par7 = (st, par) if kind == "theorem7" else d["theorem7"]
    st11, par11 = (st, par) if kind == "theorem11" else d["theorem11"]
    return st7, par7, st11, par11, par if kind == "none" else par.scalars


def saturation_bounds(sc) -> tuple[bool, np.ndarray, np.ndarray]:
    """``(clip, lo, hi)`` of eq. (20) as full (n, m) arrays (+-inf without saturation)."""
    sat = sc.plant.saturation
    return (not isinstance(sat, NoSaturation), *sat.bounds((sc.n, sc.m)))


class CompiledLoop:
    """The arguments of :func:`closed_loop` for one run, built once; :meth:`run` drives it
    chunk by chunk."""

    def __init__(self, sc, plant, proto, lve, graph, recs, stats, every: int, start: bool, threads: int = 1):
        n, m = sc.n, sc.m
        self.sc, self.plant, self.proto, self.every, self.start = sc, plant, proto, every, start
        z = np.zeros((n, m))
        self.u = z.copy()  # the applied input of the last tick run
        self.inp = kernels.Inputs(z.copy(), z.copy(), z.copy(), z.copy(), z.copy(), z.copy())
        self.outs = (kernels.Outputs(z.copy(), z.copy()), kernels.Theorem11Outputs(z.copy(), z.copy(), z.copy()))
        self.clip, self.lo, self.hi = saturation_bounds(sc)
        self.coeffs = plant.dynamics.coefficients(n, m)
        self.drift = isinstance(plant.dynamics, VanDerPol)
        self.graph = (graph.pinning, graph.indptr, graph.indices, graph.weights)
        if lve is not None:  # estimated: lve is started, and steps w in place here
            w, step, degree, implicit = lve.kernel_args()
            self.lve = (w, z.copy(), step, degree, implicit)
        else:
            self.lve = (z.copy(), z.copy(), 0.0, np.ones(n), False)
        empty = np.zeros((1, n, m))
        self.recs = tuple(empty if r is None else r for r in recs)
        self.stats = stats.kernel_args() if stats is not None else (False, 0, *[np.zeros(n)] * 8, np.zeros(3), z)
        self.records = protocol_records(sc, proto)
        self.kind = KINDS[sc.protocol.protocol]
        blocks = max(1, min(threads, n))  # follower blocks, one a thread, as even as they come
        self.bounds = np.linspace(0, n, blocks + 1).round().astype(np.int64)
        self.params = flat_params(self.records)
        plant.table_blocks = self.bounds if blocks > 1 else None

    def run(self, ticks: int, bound: float) -> int:
        """Run every tick (or until the divergence check stops); returns the ticks run."""
        plant, k = self.plant, 0
        while k < ticks:
            off, end, e, x0s, v0s, dhs = plant.exogenous(k)
            # one layout whatever the leader's kind, so that one compiled version serves
            x0s, v0s, dhs = (np.ascontiguousarray(a, dtype=np.float64) for a in (x0s, v0s, dhs))
            k1 = min(end, ticks)
            flags = (self.every, float(bound), self.kind, self.start, self.sc.estimated, self.drift, self.clip)
            state = (plant.y, e, 2 * plant.substeps, plant.substeps, plant.hs, self.coeffs, self.lo, self.hi, self.u)
            args = (k, k1, flags, state, (off, x0s, v0s, dhs), self.graph, self.lve, self.inp, self.outs, self.recs,
                    self.stats, self.records)  # fmt: skip
            got = closed_loop(*args) if self.bounds.size == 2 else closed_loop_threads(*args, self.bounds, self.params)
            plant.advance_to(got, self.u)
            self.proto.set_started(True)
            if got < k1:
                return got
            k = k1
        return k
