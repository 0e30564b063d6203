"""The fast virtual network's brackets: every follower's, from index arrays into the recorded
history (the samples the schedule says it holds)."""

from __future__ import annotations

import numba


@numba.njit(cache=True)
def brackets(
    rec_x,
    rec_v,
    rec_x0,
    rec_v0,
    estimate_by_seq,
    w_own,
    own_sample,
    leader_sample,
    pinned,
    nbr_sample,
    nbr_row,
    nbr_agent,
    nbr_w,
    pin_w,
    est_sample,
    nbr_w_est,
    pin_w_est,
    estimated,
    own_x,
    own_v,
    lead_v,
    ex,
    evc,
    ew,
):  # pragma: no cover - compiled
    """Every follower's brackets of eqs. (7)/(29) and (9)/(31), and of the Cao-Ren
    estimator, from the samples it holds: ``rec_x[own_sample[i], i]`` its own state,
    ``rec_x[nbr_sample[e], nbr_agent[e]]`` the neighbour state of link e (row
    ``nbr_row[e]``), ``rec_x0[leader_sample[i]]`` the leader's,
    ``estimate_by_seq[est_sample[e], nbr_agent[e]]`` a neighbour's estimate, ``w_own``
    the follower's own estimate; weights ``nbr_w``/``pin_w`` (state) and
    ``nbr_w_est``/``pin_w_est`` (estimate).  Writes ``own_x``, ``own_v``, ``lead_v`` (the
    samples used) and the brackets ``ex``, ``evc``, ``ew``.  The arithmetic, in order, of
    :meth:`controller.Graph.row_disagreement`, so the two agree bit for bit."""
    n, m = own_x.shape
    for i in range(n):
        for j in range(m):
            xi, vi = rec_x[own_sample[i], i, j], rec_v[own_sample[i], i, j]
            own_x[i, j], own_v[i, j] = xi, vi
            lead_v[i, j] = rec_v0[leader_sample[i], j] if leader_sample[i] >= 0 else 0.0
            if pinned[i]:
                ex[i, j] = pin_w[i] * (xi - rec_x0[leader_sample[i], j])
                evc[i, j] = pin_w[i] * (vi - rec_v0[leader_sample[i], j])
                ew[i, j] = pin_w_est[i] * (w_own[i, j] - rec_v0[leader_sample[i], j]) if estimated else 0.0
            else:
                ex[i, j], evc[i, j], ew[i, j] = 0.0, 0.0, 0.0
    for e in range(nbr_sample.shape[0]):
        i, a = nbr_row[e], nbr_agent[e]
        for j in range(m):
            ex[i, j] += nbr_w[e] * (own_x[i, j] - rec_x[nbr_sample[e], a, j])
            evc[i, j] += nbr_w[e] * (own_v[i, j] - rec_v[nbr_sample[e], a, j])
            if estimated:
                ew[i, j] += nbr_w_est[e] * (w_own[i, j] - estimate_by_seq[est_sample[e], a, j])
