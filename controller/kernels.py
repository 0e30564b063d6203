"""Array loops around the scalar laws: one compiled kernel per step object.

Each kernel walks the ``(agents, m)`` elements and applies the laws of
:mod:`controller.laws` to each, updating the state arrays in place.  Elements are
independent, so a batch computes exactly, bit for bit, what one agent alone would.
The callers check shapes before calling: compiled loops do not bounds-check.

The kernels take named records (``NamedTuple``\\ s, which numba compiles as tuples and
reads by field name): :class:`ObserverParams` and :class:`ObserverState` for one
observer, :class:`ProtocolScalars` for a protocol's ``eta, k, h``, and per protocol a
state record, a parameter record, :class:`Inputs` and an output record.  The step
objects build their state and parameter records once, at construction, over their own
arrays (which are only ever updated in place), and call each kernel through
:func:`entry_point`, typed once; see there for why.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import aot, laws, schemes
from .cache import drop_stale
from .jit import AHEAD_OF_TIME, njit, typeof
from .laws import sgn
from .schemes import (
    cao_ren_implicit,
    eso_explicit,
    eso_implicit,
    smdob_explicit,
    smdob_implicit,
    smdob_substeps,
    smeso_explicit,
    smeso_implicit,
    smeso_substeps,
)

drop_stale(__file__, [__file__, laws.__file__, schemes.__file__])  # before any kernel loads its cache


class ObserverParams(NamedTuple):
    """One observer's constants: the ESO of eq. (12)/(24), the SMDOB of eq. (13)/(26)/(32).

    ``flip = 1`` gives eq. (12)'s ``xi = y - s_hat``, ``flip = -1`` eq. (24) as printed.
    ``scheme`` is the discretisation (:data:`EULER`, :data:`SUBSTEPS`, :data:`IMPLICIT`;
    :mod:`controller.schemes`), ``substeps`` the number of steps a period for ``SUBSTEPS``.
    """

    rho: float
    lam1: float
    th1: float
    lam2: float
    th2: float
    c1: float
    c2: float
    h: float
    flip: float
    scheme: int = 0
    substeps: int = 1


EULER, SUBSTEPS, IMPLICIT = 0, 1, 2
SCHEME_CODES = {"euler": EULER, "substeps": SUBSTEPS, "implicit": IMPLICIT}


class ObserverState(NamedTuple):
    """One ESO + SMDOB pair's state arrays, each ``(agents, m)``."""

    s_hat: np.ndarray
    a_hat: np.ndarray
    integral: np.ndarray


class ProtocolScalars(NamedTuple):
    """A protocol's gains ``eta`` (eqs. 8, 29) and ``k`` (eqs. 16, 33) and its period ``h``."""

    eta: float
    k: float
    h: float


class Inputs(NamedTuple):
    """One step's inputs, each ``(agents, m)``: the states, the consensus brackets of
    eqs. (7)/(29) and (9)/(31), the leader-velocity feedforward and ``model(x, v)``."""

    x: np.ndarray
    v: np.ndarray
    ex: np.ndarray
    evc: np.ndarray
    v_ff: np.ndarray
    fx: np.ndarray


class Outputs(NamedTuple):
    """What a step writes: the command (``vr`` or ``u``) and the sliding variable
    (``ev``, or ``alpha = ev + dh_hat`` of eq. 30)."""

    command: np.ndarray
    sliding: np.ndarray


class Theorem7State(NamedTuple):
    zv: np.ndarray                  # auxiliary state of eq. (10)
    obs: ObserverState              # ESO + SMDOB on sv, eqs. (12), (13)


class Theorem7Params(NamedTuple):
    scalars: ProtocolScalars
    obs: ObserverParams


class Theorem11State(NamedTuple):
    zx: np.ndarray                  # auxiliary state of eq. (22)
    alpha_hat: np.ndarray           # auxiliary state of eq. (32)
    obs_x: ObserverState            # ESO + SMDOB on sx, eqs. (24), (26)
    obs_alpha: ObserverState        # ESO + SMDOB on zeta, eq. (32)


class Theorem11Params(NamedTuple):
    scalars: ProtocolScalars
    obs_x: ObserverParams
    obs_alpha: ObserverParams


class Theorem11Outputs(NamedTuple):
    command: np.ndarray             # vr of eq. (33)
    sliding: np.ndarray             # alpha of eq. (30)
    dh_hat: np.ndarray              # unmatched estimate of eq. (26)


def entry_point(kernel, *args):
    """``kernel`` compiled (or loaded from the disk cache) for the numba types of ``args``,
    as its bare entry point.

    A numba dispatcher types every argument on every call to pick the compiled version.
    For arrays and plain tuples that is a table look-up, but a ``NamedTuple``'s type key
    spells out its class and field names, about 0.7-1 us per record, nested ones
    included: through the dispatcher, a one-agent Theorem 11 step took 15 us instead of
    7.8 us even with its records built once.  The entry point skips that typing and only
    unboxes the arguments, so every call must pass arguments of the types it was compiled
    for: the records built at construction, the outputs of :func:`~controller.shapes.as_input`
    (float64, C-contiguous, 2-d; a read-only one unboxes the same, and the kernels do not
    write their inputs) and fresh ``np.empty`` outputs.  The step objects bind on their
    first call (:class:`Bound`), so the compiled code is the one the dispatcher itself
    would pick for those arguments, and the disk cache serves it.
    """
    if not hasattr(kernel, "compile"):  # interpreted (controller.jit): the function itself, or its
        return aot.entry(kernel, args) if AHEAD_OF_TIME else kernel  # built ahead of time (controller.aot)
    return kernel.compile(tuple(typeof(a) for a in args))


class Bound:
    """A kernel for one step object: typed on its first call, called through
    :func:`entry_point` from then on (the argument types must not change)."""

    __slots__ = ("kernel", "entry")

    def __init__(self, kernel):
        self.kernel = kernel
        self.entry = None

    def __call__(self, *args):
        entry = self.entry
        if entry is None:
            entry = self.entry = entry_point(self.kernel, *args)
        entry(*args)


@njit(cache=True, inline="always")
def smeso_element(y, s_hat, a_hat, integral, p):
    """One period of ESO + SMDOB on one element; returns ``(d_hat, s_hat, a_hat, integral)`` next."""
    if p.scheme == IMPLICIT:
        return smeso_implicit(y, s_hat, a_hat, integral, p)           # (12), (13), backward Euler
    if p.scheme == SUBSTEPS:
        return smeso_substeps(y, s_hat, a_hat, integral, p, p.substeps)  # (12), (13), h / n
    return smeso_explicit(y, s_hat, a_hat, integral, p, p.h)           # (12), (13), explicit Euler


@njit(cache=True)
def eso_step(y, s_hat, a_hat, p):
    """FiniteTimeESO: advance ``s_hat``, ``a_hat`` on ``y`` (eq. 12/24) by its scheme."""
    n, m = y.shape
    steps = p.substeps if p.scheme == SUBSTEPS else 1
    h = p.h / steps                                                          # h / 1 is h, exactly
    for i in range(n):
        for j in range(m):
            if p.scheme == IMPLICIT:
                s_hat[i, j], a_hat[i, j] = eso_implicit(y[i, j], s_hat[i, j], a_hat[i, j], p)  # (12)
                continue
            for _ in range(steps):                                           # the held sample
                s_hat[i, j], a_hat[i, j] = eso_explicit(y[i, j], s_hat[i, j], a_hat[i, j], p, h)  # (12)


@njit(cache=True)
def smdob_step(y, a_hat, integral, p, out):
    """SlidingModeDO: ``out = d_hat`` (eqs. 13/26/32) and advance the integral of sign(sbar)."""
    n, m = y.shape
    for i in range(n):
        for j in range(m):
            if p.scheme == IMPLICIT:
                out[i, j], integral[i, j] = smdob_implicit(y[i, j], a_hat[i, j], integral[i, j], p)  # (13)
            elif p.scheme == SUBSTEPS:
                out[i, j], integral[i, j] = smdob_substeps(y[i, j], a_hat[i, j], integral[i, j], p, p.substeps)
            else:
                out[i, j], integral[i, j] = smdob_explicit(y[i, j], a_hat[i, j], integral[i, j], p, p.h)  # (13)


@njit(cache=True)
def smeso_step(y, obs, p, out):
    """Smeso: ``out = d_hat`` from the held state ``obs``, then advance ESO and integral."""
    n, m = y.shape
    for i in range(n):
        for j in range(m):
            out[i, j], obs.s_hat[i, j], obs.a_hat[i, j], obs.integral[i, j] = smeso_element(
                y[i, j], obs.s_hat[i, j], obs.a_hat[i, j], obs.integral[i, j], p)  # (12), (13)


@njit(cache=True, inline="always")
def none_rows(inp, sc, out, lo, hi):
    """:func:`none_step` on rows ``lo .. hi - 1`` (the others untouched)."""
    m = inp.v.shape[1]
    for i in range(lo, hi):
        for j in range(m):
            ev = inp.v[i, j] - (-sc.eta * inp.ex[i, j] + inp.v_ff[i, j])    # (7), (8)
            big_h = inp.fx[i, j] + sc.eta * inp.evc[i, j]                    # (31)
            out.command[i, j] = -big_h - sc.k * ev                           # baseline: (33), no estimates
            out.sliding[i, j] = ev


@njit(cache=True)
def none_step(inp, sc, out):
    """Consensus tracking with no observer: ``vr = -H - k ev``."""
    none_rows(inp, sc, out, 0, inp.v.shape[0])


@njit(cache=True, inline="always")
def theorem7_rows(inp, st, par, start, out, lo, hi):
    """:func:`theorem7_step` on rows ``lo .. hi - 1`` (the others untouched)."""
    sc, ob, p = par.scalars, st.obs, par.obs
    m = inp.v.shape[1]
    for i in range(lo, hi):
        for j in range(m):
            ev = inp.v[i, j] - (-sc.eta * inp.ex[i, j] + inp.v_ff[i, j])    # (7), (8)
            big_f = inp.fx[i, j] + sc.eta * inp.evc[i, j]                    # (9)
            if start:  # sv(0) = 0 (docs/paper.md section 5); a bridged restart keeps its sv
                st.zv[i, j] += ev                              # zv held 0, or sv (Protocol.bridge)
            sv = st.zv[i, j] - ev                                            # (11)
            df_hat, ob.s_hat[i, j], ob.a_hat[i, j], ob.integral[i, j] = smeso_element(
                sv, ob.s_hat[i, j], ob.a_hat[i, j], ob.integral[i, j], p)   # (12), (13)
            u = -big_f - df_hat - sc.k * st.zv[i, j]                         # (16)
            st.zv[i, j] += sc.h * (big_f + u + df_hat)                       # (10), explicit Euler
            out.command[i, j] = u
            out.sliding[i, j] = ev


@njit(cache=True)
def theorem7_step(inp, st, par, start, out):
    """Theorem 7, eqs. (7)-(16); ``start`` applies the measured initialisation."""
    theorem7_rows(inp, st, par, start, out, 0, inp.v.shape[0])


@njit(cache=True, inline="always")
def theorem11_rows(inp, st, par, start, out, lo, hi):
    """:func:`theorem11_step` on rows ``lo .. hi - 1`` (the others untouched)."""
    sc, o1, p1, o2, p2 = par.scalars, st.obs_x, par.obs_x, st.obs_alpha, par.obs_alpha
    m = inp.x.shape[1]
    for i in range(lo, hi):
        for j in range(m):
            if start:  # sx(0) = 0 (docs/paper.md section 5); a bridged restart keeps its sx
                st.zx[i, j] += inp.x[i, j]                     # zx held 0, or sx (Protocol.bridge)
            sx = st.zx[i, j] - inp.x[i, j]                                   # (23)
            dh_hat, o1.s_hat[i, j], o1.a_hat[i, j], o1.integral[i, j] = smeso_element(
                sx, o1.s_hat[i, j], o1.a_hat[i, j], o1.integral[i, j], p1)  # (24), (26)
            ev = inp.v[i, j] - (-sc.eta * inp.ex[i, j] + inp.v_ff[i, j])    # (29), ev of (30)
            alpha = ev + dh_hat                                              # (30)
            big_h = inp.fx[i, j] + sc.eta * inp.evc[i, j]                    # (31)
            if start:  # zeta(0) = 0 (docs/paper.md section 5); a bridged restart keeps its zeta
                st.alpha_hat[i, j] += alpha                    # alpha_hat held 0, or zeta (bridge)
            zeta = st.alpha_hat[i, j] - alpha                                # (32)
            dbig_h, o2.s_hat[i, j], o2.a_hat[i, j], o2.integral[i, j] = smeso_element(
                zeta, o2.s_hat[i, j], o2.a_hat[i, j], o2.integral[i, j], p2)  # second ESO, (32)
            vr = -big_h - dbig_h - sc.k * st.alpha_hat[i, j]                 # (33)
            st.zx[i, j] += sc.h * (inp.v[i, j] + dh_hat)                     # (22), explicit Euler
            st.alpha_hat[i, j] += sc.h * (big_h + vr + dbig_h)               # (32), explicit Euler
            out.command[i, j] = vr
            out.sliding[i, j] = alpha
            out.dh_hat[i, j] = dh_hat


@njit(cache=True)
def theorem11_step(inp, st, par, start, out):
    """Theorem 11, eqs. (22)-(33); ``start`` applies the measured initialisation."""
    theorem11_rows(inp, st, par, start, out, 0, inp.x.shape[0])


@njit(cache=True, inline="always")
def cao_ren_rows(w, d, step, degree, implicit, lo, hi):
    """:func:`cao_ren_step` on rows ``lo .. hi - 1`` (the others untouched)."""
    m = w.shape[1]
    for i in range(lo, hi):
        for j in range(m):
            if implicit:
                w[i, j] = cao_ren_implicit(w[i, j], d[i, j], step, degree[i])  # Cao-Ren, backward Euler
            else:
                w[i, j] -= step * sgn(d[i, j])                               # Cao-Ren, explicit Euler


@njit(cache=True)
def cao_ren_step(w, d, step, degree, implicit):
    """Leader-velocity estimator: ``w -= h beta sign(d)`` (Cao and Ren 2012), explicit Euler,
    or (``implicit``) with ``sign`` taken at the new step, ``degree[i] = sum_j a_ij + b_i``."""
    cao_ren_rows(w, d, step, degree, implicit, 0, w.shape[0])


@njit(cache=True, inline="always")
def disagreement_rows(z, z0, pin, indptr, indices, weights, out, lo, hi):
    """:func:`disagreement_step` on rows ``lo .. hi - 1`` (the others untouched)."""
    m = z.shape[1]
    for i in range(lo, hi):
        e0, e1 = indptr[i], indptr[i + 1]
        for j in range(m):
            zi = z[i, j]
            acc = pin[i] * (zi - z0[j])                                      # b_i (z_i - z0), eqs. (7), (9)
            for e in range(e0, e1):
                acc += weights[e] * (zi - z[indices[e], j])                  # sum_j a_ij (z_i - z_j)
            out[i, j] = acc


@njit(cache=True)
def disagreement_step(z, z0, pin, indptr, indices, weights, out):
    """``out_i = b_i (z_i - z0) + sum_j a_ij (z_i - z_j)`` over row i's stored ``a_ij``
    (CSR: ``indices[indptr[i]:indptr[i + 1]]``, ascending j), O(edges) per call."""
    disagreement_rows(z, z0, pin, indptr, indices, weights, out, 0, z.shape[0])


@njit(cache=True)
def row_brackets(x, v, w, nx, nv, nw, x0, v0, wx, ww, pin, pinned, estimated, ex, evc, ew):
    """One follower's three brackets from the samples it received, in one call: ``ex`` of
    eqs. (7)/(29) on ``x``, ``evc`` of (9)/(31) on ``v``, and (``estimated``) the Cao-Ren
    estimator's on its own estimate ``w``.  Row r of ``nx``/``nv``/``nw`` is its r-th
    in-neighbour's sample, ``wx``/``ww`` their weights, ``pin`` = (b_i for the states,
    b_i for the estimate).  The operations, in order, of ``Graph.row_disagreement``
    (pinned: ``b (z_i - z0)``, else 0; then ``+= a_ij (z_i - z_j)`` per in-neighbour in
    ascending order), so the two agree bit for bit."""
    m = x.shape[0]
    d = nx.shape[0]
    for j in range(m):
        if pinned:
            a = pin[0] * (x[j] - x0[j])                                      # b_i (x_i - x0), (7), (29)
            b = pin[0] * (v[j] - v0[j])                                      # b_i (v_i - v0), (9), (31)
            c = pin[1] * (w[j] - v0[j]) if estimated else 0.0                # b_i (w_i - v0), Cao-Ren
        else:
            a, b, c = 0.0, 0.0, 0.0
        for r in range(d):
            a += wx[r] * (x[j] - nx[r, j])                                   # sum_j a_ij (x_i - x_j)
            b += wx[r] * (v[j] - nv[r, j])                                   # sum_j a_ij (v_i - v_j)
            if estimated:
                c += ww[r] * (w[j] - nw[r, j])                               # sum_j a_ij (w_i - w_j)
        ex[0, j] = a
        evc[0, j] = b
        ew[0, j] = c


@njit(cache=True)
def pack_brackets(xs, vs, ws, x0, v0, w_own, own, ptr, nbr, nbr_w, wx, ww, pin, pinned, estimated,
                  x, v, ex, evc, ew):
    """The brackets of several followers at once from the samples they received, each
    sample once: row r's own state is ``xs[own[r]]``, ``vs[own[r]]``, its in-neighbours'
    are the slots ``nbr[ptr[r]:ptr[r + 1]]`` of ``xs``/``vs`` (ascending j) and their
    estimates the slots ``nbr_w[...]`` of ``ws``, with weights ``wx``/``ww`` per edge and
    ``pin[r]`` = (b_i for the states, b_i for the estimate); ``w_own[r]`` is row r's own
    estimate, and a neighbour hosted in the same batch has ``nbr_w = -1 - its row``: its
    estimate is read from ``w_own``.  Writes ``x``, ``v`` (the own states) and ``ex``,
    ``evc``, ``ew``: per row, the operations of :func:`row_brackets` in the same order, so
    the two agree bit for bit."""
    k, m = x.shape
    for r in range(k):
        o, lo, hi = own[r], ptr[r], ptr[r + 1]
        for j in range(m):
            xi, vi = xs[o, j], vs[o, j]
            x[r, j], v[r, j] = xi, vi
            wi = w_own[r, j]
            if pinned[r]:
                a = pin[r, 0] * (xi - x0[j])                                 # b_i (x_i - x0), (7), (29)
                b = pin[r, 0] * (vi - v0[j])                                 # b_i (v_i - v0), (9), (31)
                c = pin[r, 1] * (wi - v0[j]) if estimated else 0.0           # b_i (w_i - v0), Cao-Ren
            else:
                a, b, c = 0.0, 0.0, 0.0
            for e in range(lo, hi):
                s = nbr[e]
                a += wx[e] * (xi - xs[s, j])                                 # sum_j a_ij (x_i - x_j)
                b += wx[e] * (vi - vs[s, j])                                 # sum_j a_ij (v_i - v_j)
                if estimated:
                    q = nbr_w[e]
                    wj = ws[q, j] if q >= 0 else w_own[-1 - q, j]
                    c += ww[e] * (wi - wj)                                   # sum_j a_ij (w_i - w_j)
            ex[r, j] = a
            evc[r, j] = b
            ew[r, j] = c
