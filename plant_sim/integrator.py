"""Classical RK4 for the follower dynamics with a zero-order-held command.

The followers obey eq. (19): ``x' = v + dh(t)``, ``v' = f(x, v) + u + dd(t)`` with
``u`` held constant over the control period (zero-order hold).  The disturbances
depend on time alone, so the caller passes their values at the three RK4 stage
times of each substep (start, middle, end) from a precomputed table instead of
evaluating sinusoids in the inner loop.
"""
from __future__ import annotations

import numpy as np


def rk4_substep(f, x, v, hs, dh0, dh1, dh2, ud0, ud1, ud2):
    """One RK4 step of length ``hs`` of eq. (19) from ``(x, v)``; returns the new ``(x, v)``.

    ``dh0/dh1/dh2`` are the unmatched disturbance at the start, middle and end of the
    step; ``ud0/ud1/ud2`` the command plus the matched disturbance at the same times.
    """
    half = 0.5 * hs
    k1x = v + dh0                       # (19), stage 1
    k1v = f(x, v) + ud0
    x2 = x + half * k1x
    v2 = v + half * k1v
    k2x = v2 + dh1                      # stage 2
    k2v = f(x2, v2) + ud1
    x3 = x + half * k2x
    v3 = v + half * k2v
    k3x = v3 + dh1                      # stage 3
    k3v = f(x3, v3) + ud1
    x4 = x + hs * k3x
    v4 = v + hs * k3v
    k4x = v4 + dh2                      # stage 4
    k4v = f(x4, v4) + ud2
    sixth = hs / 6.0
    x_new = x + sixth * (k1x + 2.0 * (k2x + k3x) + k4x)
    v_new = v + sixth * (k1v + 2.0 * (k2v + k3v) + k4v)
    return x_new, v_new
