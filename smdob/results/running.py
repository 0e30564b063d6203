"""The summary's figures accumulated tick by tick at the full rate, for a run whose
trajectories are recorded at a stride (``smdob sim --record-every``): what
:func:`smdob.results.metrics.summarize` computes from full-rate arrays, from running sums
instead, so that thinning the recording never changes a figure of ``summary.json``.

Per follower it keeps, over the tail: the sum of squares, count and peak of the tracking
error, the velocity error's sum of squares, the unmatched estimate's error (Theorem 11),
and the clipped and known commands; over the whole run, the clipped and known commands.
Only the summation order differs from the array path (sums of per-tick rows instead of
numpy's pairwise sums), so the figures agree to rounding (tested).
"""

from __future__ import annotations

import numpy as np
from numba import njit


class RunningStats:
    def __init__(self, sc, n: int):
        self.sc, self.ticks = sc, sc.ticks
        self.tail0 = max(0, sc.ticks - int(round(sc.tail_s * sc.rate_hz)))
        z = np.zeros(n)
        self.ex2, self.ex_n, self.ex_max, self.ev2 = z.copy(), z.copy(), np.full(n, -np.inf), z.copy()
        self.est2, self.est_n = z.copy(), z.copy()
        self.clip_tail, self.known_tail = z.copy(), z.copy()
        self.totals = np.zeros(3)  # clipped, known commands over the run; the peak |x|, |v|
        shape = (n, sc.m)
        self._lo, self._hi = sc.plant.saturation.bounds(shape)  # u in [-u_min, u_max] (eq. 20)
        self._none = np.zeros(shape)

    @property
    def peak(self) -> float:
        """The largest |x| or |v| at any tick (NaN once anything was not finite)."""
        return float(self.totals[2])

    @property
    def clipped(self) -> int:
        return int(self.totals[0])

    @property
    def known(self) -> int:
        return int(self.totals[1])

    def state(self, k: int, x: np.ndarray, v: np.ndarray, x0: np.ndarray, v0: np.ndarray) -> None:
        """The plant's state at tick k (0..ticks), with the leader's."""
        state_sums(x, v, x0, v0, k >= self.tail0, self.ex2, self.ex_n, self.ex_max, self.ev2, self.totals)

    def tick(self, k: int, vr: np.ndarray, dh_hat: np.ndarray | None, dh: np.ndarray) -> None:
        """Tick k's command, and the unmatched estimate and disturbance: clipping, estimation error."""
        tail = k >= self.tail0
        est = tail and dh_hat is not None
        tick_sums(
            vr,
            self._lo,
            self._hi,
            dh_hat if est else self._none,
            dh,
            tail,
            est,
            self.clip_tail,
            self.known_tail,
            self.est2,
            self.est_n,
            self.totals,
        )

    def tail(self, m: int, theorem11: bool) -> dict:
        """``summarize``'s tail figures and its ``followers`` table."""
        n_all = self.ex_n.sum()
        with np.errstate(invalid="ignore", divide="ignore"):
            rms = np.sqrt(self.ex2 / self.ex_n)
            dh = np.sqrt(self.est2 / self.est_n) if theorem11 else None
            sat = self.clip_tail / self.known_tail
        out = {
            "tracking_rms_tail": float(np.sqrt(self.ex2.sum() / n_all)) if n_all else float("nan"),
            "tracking_max_tail": float(self.ex_max.max()),
            "velocity_rms_tail": float(np.sqrt(self.ev2.sum() / n_all)) if n_all else float("nan"),
            "unmatched_estimation_rms_tail": (
                float(np.sqrt(self.est2.sum() / self.est_n.sum())) if theorem11 and self.est_n.sum() else None
            ),
        }
        rows = [
            {
                "agent": i + 1,
                "tracking_rms_tail": float(rms[i]),
                "tracking_max_tail": float(self.ex_max[i]),
                "unmatched_estimation_rms_tail": None if dh is None else float(dh[i]),
                "saturation_fraction_tail": float(sat[i]),
            }
            for i in range(rms.size)
        ]
        return out, rows

    def saturation_fraction(self) -> float | None:
        return self.clipped / self.known if self.known else None


@njit(cache=True)
def state_sums(x, v, x0, v0, tail, ex2, ex_n, ex_max, ev2, totals):
    """One tick's state into the sums (``totals[2]``: the peak, NaN once not finite)."""
    n, m = x.shape
    peak = totals[2]
    for i in range(n):
        for j in range(m):
            a, b = abs(x[i, j]), abs(v[i, j])
            if not (np.isfinite(a) and np.isfinite(b)):
                peak = np.nan
            elif a > peak or b > peak:
                peak = max(a, b)
            if tail:
                e, ev = x[i, j] - x0[j], v[i, j] - v0[j]
                if np.isfinite(e):
                    ex2[i] += e * e
                    ex_n[i] += 1.0
                if abs(e) > ex_max[i] or np.isnan(e):
                    ex_max[i] = abs(e)
                if np.isfinite(ev):
                    ev2[i] += ev * ev
    totals[2] = peak


@njit(cache=True)
def tick_sums(vr, lo, hi, dh_hat, dh, tail, est, clip_tail, known_tail, est2, est_n, totals):
    """One tick's command (clipped outside ``[lo, hi]``, eq. 20) and estimate into the sums."""
    n, m = vr.shape
    for i in range(n):
        for j in range(m):
            u = vr[i, j]
            if np.isfinite(u):
                c = 1.0 if (u > hi[i, j] or u < lo[i, j]) else 0.0
                totals[0] += c
                totals[1] += 1.0
                if tail:
                    clip_tail[i] += c
                    known_tail[i] += 1.0
            if est:
                e = dh_hat[i, j] - dh[i, j]
                if np.isfinite(e):
                    est2[i] += e * e
                    est_n[i] += 1.0
