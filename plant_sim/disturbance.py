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
        from .tables import sinusoid_table  # numba, where a plant is integrated

        sinusoid_table(ts, self.amp, self.omega, self.phase, out)

    def grid_into(self, q0: int, scale: float, out: np.ndarray) -> None:
        """d(t) at ``t = (q0 + r) / scale`` for every row r of ``out`` (``(T, n, m)``), by
        :func:`sinusoid_grid`'s rotation: the plant's tables, where one ``sin`` per value cost
        more than the rest of a 1000-follower tick's loop."""
        if out.shape[1:] != (self.n, self.m):
            raise ValueError(f"grid_into: out has shape {out.shape}, expected (T, {self.n}, {self.m})")
        from .tables import sinusoid_grid  # numba, where a plant is integrated

        rot = np.empty((4, *self.amp.shape))
        sinusoid_grid(int(q0), 1, float(scale), self.amp, self.omega, self.phase, rot, out)

    def at_ticks(self, count: int, every: int, rate_hz: float, substeps: int = 1, first: int = 0) -> np.ndarray:
        """d at the ticks ``0, every, 2 every, ...`` (``count`` of them; from the ``first``-th
        on) as the plant's tables hold it (:meth:`grid_into` on RK4's stage grid of
        ``2 substeps`` points a period), ``(count - first, n, m)``: what the plant
        integrated, bit for bit, for the records."""
        two_s, every = 2 * int(substeps), int(every)
        out = np.empty((max(0, count - first), self.n, self.m))
        if out.shape[0]:
            from .tables import sinusoid_grid  # numba, where a plant is integrated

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
