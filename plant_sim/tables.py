"""The sinusoid tables of the plant's disturbances (eq. 19's dh and dd), compiled with numba.

Only the processes that integrate the plant load this module (:mod:`plant_sim.disturbance`
imports it at its first table): a controller process never imports numba.
"""

from __future__ import annotations

import math

from numba import njit

ANCHOR = 1024  # grid points between exact evaluations in sinusoid_grid


@njit(cache=True)
def sinusoid_table(ts, amp, omega, phase, out):
    """``out[r] = sum_k amp_k sin(omega_k ts[r] + phase_k)`` (eq. 19's dh or dd at the
    times ``ts``), ``out`` ``(T, n, m)``, possibly a strided view, written in place."""
    terms, n, m = amp.shape
    for r in range(ts.shape[0]):
        t = ts[r]
        for i in range(n):
            for j in range(m):
                acc = 0.0
                for q in range(terms):
                    acc += amp[q, i, j] * math.sin(t * omega[q, i, j] + phase[q, i, j])
                out[r, i, j] = acc


@njit(cache=True)
def sinusoid_grid(q0, stride, scale, amp, omega, phase, rot, out):
    """:func:`sinusoid_table` on the uniform grid ``t = q / scale``, written for
    ``q = q0 + r stride``, ``r < len(out)``,
    by rotating each term's phasor ``(sin, cos)`` one grid step at a time (four products),
    re-anchored with ``math.sin``/``math.cos`` at every multiple of :data:`ANCHOR` grid
    points.  Between anchors the error grows by about an ulp a step: below 1e-12 of the
    amplitude.  The anchors are absolute grid points, so the values do not depend on where
    a table starts (a chunk starting between anchors rotates from the one before).
    ``rot`` is scratch, ``(4, K, n, m)``: sin, cos, and the step's sin, cos.  Grid point by
    grid point, each point's agents together: ``out``'s rows are written in order, 2.5x
    faster here than one agent's grid at a time."""
    terms, n, m = amp.shape
    s, c, sd, cd = rot[0], rot[1], rot[2], rot[3]
    first = q0 - q0 % ANCHOR
    for q in range(first, q0 + stride * (out.shape[0] - 1) + 1):
        anchored = q % ANCHOR == 0
        t = q / scale
        r = (q - q0) // stride if q >= q0 and (q - q0) % stride == 0 else -1
        for i in range(n):
            for j in range(m):
                acc = 0.0
                for k in range(terms):
                    if anchored:
                        w, p = omega[k, i, j], phase[k, i, j]
                        s[k, i, j], c[k, i, j] = math.sin(t * w + p), math.cos(t * w + p)
                        if q == first:
                            sd[k, i, j], cd[k, i, j] = math.sin(w / scale), math.cos(w / scale)
                    acc += amp[k, i, j] * s[k, i, j]
                    sk, ck = s[k, i, j], c[k, i, j]
                    s[k, i, j] = sk * cd[k, i, j] + ck * sd[k, i, j]  # sin(a + d)
                    c[k, i, j] = ck * cd[k, i, j] - sk * sd[k, i, j]  # cos(a + d)
                if r >= 0:
                    out[r, i, j] = acc
