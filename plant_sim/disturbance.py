"""Matched and unmatched disturbances as sums of sinusoids.

Source: "A Novel Disturbance Observer for Multiagent Tracking Control with
Matched and Unmatched Uncertainties", eq. (19) (x' = v + dh, v' = f + sat(vr) + df)
and Section 4 (after eq. 38): dh = [sin 0.2t, cos 0.3t, 2 sin 0.1t, 2 cos 0.1t],
dd = [0.9 sin t, 1.5 cos 2t, 1.8 sin 3t, 2.1 cos 2t].

Per agent i and component j:  d_ij(t) = sum_k amp_kij sin(omega_kij t + phase_kij).
Coefficient arrays are shaped (K, n, m); K = 0 is the zero disturbance.
`rate_bound()` bounds |d'|, which is the constant C of Lemma 2 (eq. 5):
the super-twisting gains must dominate the derivative of the perturbation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from controller.jit import njit, prange

from .dynamics import per_agent_array, short_repr

__all__ = ["SumOfSinusoids", "make_disturbance", "PAPER_UNMATCHED", "PAPER_MATCHED"]

_HALF_PI = math.pi / 2  # cos(w t) = sin(w t + pi/2)

# Section 4 scenario, 4 agents, m = 1, each a single term.
PAPER_UNMATCHED: list[dict] = [
    {"amp": [1.0, 1.0, 2.0, 2.0], "omega": [0.2, 0.3, 0.1, 0.1], "phase": [0.0, _HALF_PI, 0.0, _HALF_PI]}
]
PAPER_MATCHED: list[dict] = [
    {"amp": [0.9, 1.5, 1.8, 2.1], "omega": [1.0, 2.0, 3.0, 2.0], "phase": [0.0, _HALF_PI, 0.0, _HALF_PI]}
]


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
    ``rot`` is scratch, ``(4, K, n, m)``: sin, cos, and the step's sin, cos."""
    sinusoid_grid_rows(q0, stride, scale, amp, omega, phase, rot, out, 0, amp.shape[1])


@njit(cache=True, parallel=True)
def sinusoid_grid_threads(q0, stride, scale, amp, omega, phase, rot, out, bounds):
    """:func:`sinusoid_grid` with agent block ``bounds[c] .. bounds[c + 1] - 1`` on thread
    ``c``: each agent's phasors are its own, so the values are the same, bit for bit."""
    for c in prange(bounds.size - 1):
        sinusoid_grid_rows(q0, stride, scale, amp, omega, phase, rot, out, bounds[c], bounds[c + 1])


@njit(cache=True)
def sinusoid_grid_rows(q0, stride, scale, amp, omega, phase, rot, out, i0, i1):
    """:func:`sinusoid_grid` for agents ``i0 .. i1 - 1`` (grid point by grid point, each
    point's agents together: ``out``'s rows are written in order, 2.5x faster here than
    one agent's grid at a time)."""
    terms, m = amp.shape[0], amp.shape[2]
    s, c, sd, cd = rot[0], rot[1], rot[2], rot[3]
    first = q0 - q0 % ANCHOR
    for q in range(first, q0 + stride * (out.shape[0] - 1) + 1):
        anchored = q % ANCHOR == 0
        t = q / scale
        r = (q - q0) // stride if q >= q0 and (q - q0) % stride == 0 else -1
        for i in range(i0, i1):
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


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, slots=True, eq=False)
class SumOfSinusoids:
    """d(t) = sum_k amp_k sin(omega_k t + phase_k), arrays shaped (K, n, m)."""

    amp: np.ndarray
    omega: np.ndarray
    phase: np.ndarray
    _aw: np.ndarray = field(init=False, repr=False)  # amp * omega, for d'

    def __post_init__(self) -> None:
        arrays = {}
        for name in ("amp", "omega", "phase"):
            try:
                arr = np.array(getattr(self, name), dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"{name}: expected a (K, n, m) array, got {short_repr(getattr(self, name))}") from None
            if arr.ndim != 3:
                raise ValueError(f"{name}: expected a (K, n, m) array, got shape {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name}: must be finite")
            arrays[name] = arr
        shapes = {name: arr.shape for name, arr in arrays.items()}
        if len(set(shapes.values())) != 1:
            raise ValueError(f"amp, omega, phase: shapes differ: {shapes}")
        if np.any(arrays["omega"] < 0):
            raise ValueError("omega: frequencies must be >= 0")
        for name, arr in arrays.items():
            object.__setattr__(self, name, _frozen(arr))
        object.__setattr__(self, "_aw", _frozen(arrays["amp"] * arrays["omega"]))

    @classmethod
    def zero(cls, n: int, m: int) -> SumOfSinusoids:
        empty = np.zeros((0, n, m))
        return cls(empty, empty, empty)

    @property
    def terms(self) -> int:
        return self.amp.shape[0]

    @property
    def n(self) -> int:
        return self.amp.shape[1]

    @property
    def m(self) -> int:
        return self.amp.shape[2]

    def value(self, t: float) -> np.ndarray:
        """d(t), shape (n, m)."""
        return (self.amp * np.sin(self.omega * t + self.phase)).sum(axis=0)

    def values(self, ts: np.ndarray) -> np.ndarray:
        """d(t) for every t in the 1-D array ts, shape (len(ts), n, m)."""
        ts = np.asarray(ts, dtype=float).reshape(-1)
        out = np.empty((ts.size, self.n, self.m))
        self.values_into(ts, out)
        return out

    def values_into(self, ts: np.ndarray, out: np.ndarray) -> None:
        """:meth:`values` written into ``out`` (``(len(ts), n, m)``, a view is fine), compiled:
        the plant's tables at 1000 followers took 0.3 us an agent-step through numpy's
        temporaries, this a fifth of that."""
        if out.shape != (ts.shape[0], self.n, self.m):
            raise ValueError(f"values_into: out has shape {out.shape}, expected {(ts.shape[0], self.n, self.m)}")
        sinusoid_table(ts, self.amp, self.omega, self.phase, out)

    def grid_into(self, q0: int, scale: float, out: np.ndarray, blocks: np.ndarray | None = None) -> None:
        """d(t) at ``t = (q0 + r) / scale`` for every row r of ``out`` (``(T, n, m)``), by
        :func:`sinusoid_grid`'s rotation: the plant's tables, where one ``sin`` per value cost
        more than the rest of a 1000-follower tick's loop.  ``blocks`` (agent block bounds,
        int64) splits the agents across threads, :func:`sinusoid_grid_threads`."""
        if out.shape[1:] != (self.n, self.m):
            raise ValueError(f"grid_into: out has shape {out.shape}, expected (T, {self.n}, {self.m})")
        rot = np.empty((4, *self.amp.shape))
        if blocks is None or blocks.size <= 2:
            sinusoid_grid(int(q0), 1, float(scale), self.amp, self.omega, self.phase, rot, out)
        else:
            sinusoid_grid_threads(int(q0), 1, float(scale), self.amp, self.omega, self.phase, rot, out, blocks)

    def at_ticks(self, count: int, every: int, rate_hz: float, substeps: int = 1, first: int = 0) -> np.ndarray:
        """d at the ticks ``0, every, 2 every, ...`` (``count`` of them; from the ``first``-th
        on) as the plant's tables hold it (:meth:`grid_into` on RK4's stage grid of
        ``2 substeps`` points a period), ``(count - first, n, m)``: what the plant
        integrated, bit for bit, for the records."""
        two_s, every = 2 * int(substeps), int(every)
        out = np.empty((max(0, count - first), self.n, self.m))
        if out.shape[0]:
            rot = np.empty((4, *self.amp.shape))
            q0 = int(first) * two_s * every  # rotated from the anchor before it: the same values
            sinusoid_grid(q0, two_s * every, float(two_s * rate_hz), self.amp, self.omega, self.phase, rot, out)
        return out

    def derivative(self, t: float) -> np.ndarray:
        """d'(t) = sum_k amp_k omega_k cos(omega_k t + phase_k), shape (n, m)."""
        return (self._aw * np.cos(self.omega * t + self.phase)).sum(axis=0)

    def derivatives(self, ts: np.ndarray) -> np.ndarray:
        """d'(t) for every t in ts, shape (len(ts), n, m)."""
        ts = np.asarray(ts, dtype=float).reshape(-1, 1, 1, 1)
        return (self._aw * np.cos(ts * self.omega + self.phase)).sum(axis=1)

    def bound(self) -> np.ndarray:
        """sup_t |d(t)| <= sum_k |amp_k|, shape (n, m)."""
        return np.abs(self.amp).sum(axis=0)

    def rate_bound(self) -> np.ndarray:
        """sup_t |d'(t)| <= sum_k |amp_k omega_k|, shape (n, m): Lemma 2's C (eq. 5)."""
        return np.abs(self._aw).sum(axis=0)

    def subset(self, idx: Sequence[int]) -> SumOfSinusoids:
        """The same disturbance for agents `idx` only."""
        rows = np.asarray(list(idx), dtype=int)
        return SumOfSinusoids(self.amp[:, rows], self.omega[:, rows], self.phase[:, rows])

    def describe(self) -> dict:
        return {
            "kind": "sum_of_sinusoids",
            "amp": self.amp.tolist(),
            "omega": self.omega.tolist(),
            "phase": self.phase.tolist(),
        }


_TERM_KEYS = ("amp", "omega", "phase")


def make_disturbance(spec: object, n: int, m: int, key: str) -> SumOfSinusoids:
    """Build a disturbance from a scenario spec.

    `spec` is `False` (zero) or a list of terms `{"amp", "omega", "phase"}`,
    each value a number, a list of n numbers (per agent, broadcast over m) or an
    n x m nested list; `phase` defaults to 0. Errors name `key[i].field`.
    """
    if spec is False:
        return SumOfSinusoids.zero(n, m)
    if not isinstance(spec, (list, tuple)):
        raise ValueError(f"{key}: expected false or a list of terms {{amp, omega, phase}}, got {short_repr(spec)}")
    tables = {name: np.zeros((len(spec), n, m)) for name in _TERM_KEYS}
    for i, term in enumerate(spec):
        where = f"{key}[{i}]"
        if not isinstance(term, dict):
            raise ValueError(f"{where}: expected a table {{amp, omega, phase}}, got {short_repr(term)}")
        unknown = sorted(str(k) for k in term if k not in _TERM_KEYS)
        if unknown:
            raise ValueError(
                f"{where}: unknown key(s) {', '.join(f'{where}.{k}' for k in unknown)} "
                f"(allowed: {', '.join(_TERM_KEYS)})"
            )
        for name in ("amp", "omega"):
            if name not in term:
                raise ValueError(f"{where}.{name}: missing")
        for name in _TERM_KEYS:
            value = per_agent_array(term.get(name, 0.0), n, m, f"{where}.{name}")
            if name == "omega" and np.any(np.asarray(value) < 0):
                raise ValueError(f"{where}.omega: frequencies must be >= 0, got {short_repr(term[name])}")
            tables[name][i] = value  # broadcasts a float or (n, 1) over (n, m)
    return SumOfSinusoids(tables["amp"], tables["omega"], tables["phase"])
