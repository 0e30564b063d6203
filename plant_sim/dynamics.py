"""Known nominal follower drift f_i(x_i, v_i) of the second-order agents.

Source: "A Novel Disturbance Observer for Multiagent Tracking Control with
Matched and Unmatched Uncertainties", eq. (4) (follower model
x' = v, v' = f(x, v) + u + df) and eq. (38) (Section 4: Van der Pol circuits,
f(x, v) = -2 x + 3 (1 - x**2) v).

All states are arrays shaped (agents, m). Coefficients are Python floats (the
cheap path) or read-only arrays broadcastable to (agents, m): shape (agents, 1)
for per-agent, (agents, m) for per-agent per-component values.

`per_agent_array` is the spec parser shared with `disturbance.py`: a number,
a list of n numbers (per agent) or an n x m nested list.
"""

from __future__ import annotations

import math
import reprlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from controller.binding import core_of

__all__ = [
    "VanDerPol",
    "DoubleIntegrator",
    "make_dynamics",
    "per_agent_array",
]

_short = reprlib.Repr()
_short.maxlist = 6
_short.maxother = 60


def short_repr(value: object) -> str:
    """A bounded repr for error messages (spec values may be long lists)."""
    return _short.repr(value)


def is_number(value: object) -> bool:
    """True for int/float (numpy ones too) but not bool: `true` in a spec is a typo."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def per_agent_array(value: object, n: int, m: int, key: str) -> float | np.ndarray:
    """Parse a number, a list of n numbers or an n x m nested list.

    Returns a float, or a float array shaped (n, 1) or (n, m). Raises ValueError
    naming `key` on a wrong type, a wrong shape or a non-finite entry.
    """
    expected = f"expected a number, a list of {n} numbers or a {n} x {m} array"
    if is_number(value):
        x = float(value)
        if not math.isfinite(x):
            raise ValueError(f"{key}: must be finite, got {value!r}")
        return x
    arr: np.ndarray | None = None
    if isinstance(value, np.ndarray) and value.dtype.kind in "iuf":
        arr = np.array(value, dtype=float)
        if arr.shape == (n,):
            arr = arr.reshape(n, 1)
    elif isinstance(value, (list, tuple)) and len(value) == n:
        if all(is_number(x) for x in value):
            arr = np.array(value, dtype=float).reshape(n, 1)
        elif all(isinstance(row, (list, tuple)) and len(row) == m and all(is_number(x) for x in row) for row in value):
            arr = np.array(value, dtype=float)
    if arr is None or arr.shape not in ((n, 1), (n, m)):
        raise ValueError(f"{key}: {expected}, got {short_repr(value)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{key}: entries must be finite, got {short_repr(value)}")
    return arr


def coefficient(name: str, value: object) -> float | np.ndarray:
    """Validate one model coefficient: finite, scalar kept as a Python float."""
    if is_number(value):
        x = float(value)
        if not math.isfinite(x):
            raise ValueError(f"{name}: must be a finite number, got {value!r}")
        return x
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number or an array, got {short_repr(value)}") from None
    if arr.ndim > 2:
        raise ValueError(f"{name}: expected at most 2 dimensions (agents, m), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite, got {short_repr(value)}")
    if arr.ndim == 0:
        return float(arr)
    arr.setflags(write=False)
    return arr


def subset_rows(value: float | np.ndarray, idx: Sequence[int]) -> float | np.ndarray:
    """Restrict a coefficient to agents `idx`: rows of a 2-D per-agent array.

    Scalars, 1-D (per-component) arrays and single-row arrays broadcast over
    agents and are returned unchanged.
    """
    if isinstance(value, float) or value.ndim < 2 or value.shape[0] == 1:
        return value
    rows = value[np.asarray(list(idx), dtype=int)]
    rows.setflags(write=False)
    return rows


def _listed(value: float | np.ndarray) -> float | list:
    return value if isinstance(value, float) else value.tolist()


class CompiledDrift:
    """``VanDerPol.f`` for one array shape in one call of the controller's C core (the
    drift it knows), into a buffer of its own (overwritten by the next call): the same
    operations in the same order, so the same values bit for bit, without six numpy
    ufunc calls.  ``precision`` is the core's build (``controller.precision``): with
    ``float`` the coefficients are rounded to float32 once, and the drift is computed in
    float on the float32 states the protocol steps on."""

    def __init__(self, a: np.ndarray, b: np.ndarray, bc: np.ndarray, precision: str = "double"):
        build = core_of(precision)
        self.core = build.core
        self.a, self.b, self.bc = (np.ascontiguousarray(c, dtype=build.dtype) for c in (a, b, bc))
        self.out = np.empty(a.shape, build.dtype)

    def __call__(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        if x.shape != self.out.shape or v.shape != self.out.shape:
            raise ValueError(f"drift: expected arrays of shape {self.out.shape}, got {x.shape} and {v.shape}")
        self.core.van_der_pol(x, v, self.a, self.b, self.bc, self.out)  # (38)
        return self.out


@dataclass(frozen=True, slots=True, eq=False)
class VanDerPol:
    """f(x, v) = -a x + b (1 - c x**2) v  (eq. 38 with a = 2, b = 3, c = 1)."""

    a: float | np.ndarray = 2.0
    b: float | np.ndarray = 3.0
    c: float | np.ndarray = 1.0
    _bc: float | np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("a", "b", "c"):
            object.__setattr__(self, name, coefficient(name, getattr(self, name)))
        bc = self.b * self.c
        if isinstance(bc, np.ndarray):
            bc.setflags(write=False)
        object.__setattr__(self, "_bc", bc)

    def f(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Drift f(x, v), same shape as x (hot path: 6 ufunc calls)."""
        # eq. (38): -a x + b (1 - c x^2) v, rewritten as (b - b c x x) v - a x
        return (self.b - self._bc * x * x) * v - self.a * x

    def drift(self, shape, precision: str = "double") -> CompiledDrift:
        """:meth:`f` for arrays of ``shape`` only, compiled (a controller's hot path), in
        the core's build ``precision``."""
        return CompiledDrift(*self.coefficients(*shape), precision)

    def coefficients(self, n: int, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(a, b, b c)`` as full (n, m) arrays, for the plant's compiled RK4."""
        full = [
            np.ascontiguousarray(np.broadcast_to(np.asarray(c, dtype=float), (n, m)))
            for c in (self.a, self.b, self._bc)
        ]
        return full[0], full[1], full[2]

    def subset(self, idx: Sequence[int]) -> VanDerPol:
        """The same model for agents `idx` only (per-agent rows sliced)."""
        return VanDerPol(subset_rows(self.a, idx), subset_rows(self.b, idx), subset_rows(self.c, idx))

    def describe(self) -> dict:
        return {"kind": "van_der_pol", "a": _listed(self.a), "b": _listed(self.b), "c": _listed(self.c)}


@dataclass(frozen=True, slots=True)
class DoubleIntegrator:
    """f(x, v) = 0: the pure double integrator (eq. 4 with f_i = 0)."""

    def f(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.zeros_like(x)

    def drift(self, shape, precision: str = "double"):
        """:meth:`f` (zeros, the sign of a zero kept: not the compiled Van der Pol with a = b = c = 0),
        in the dtype of the states it is given, so any ``precision``."""
        return self.f

    def coefficients(self, n: int, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The Van der Pol family with a = b = c = 0."""
        return np.zeros((n, m)), np.zeros((n, m)), np.zeros((n, m))

    def subset(self, idx: Sequence[int]) -> DoubleIntegrator:
        return self

    def describe(self) -> dict:
        return {"kind": "double_integrator"}


_PREFIX = "plant.dynamics"
_KEYS = {"van_der_pol": ("kind", "a", "b", "c"), "double_integrator": ("kind",)}


def make_dynamics(spec: dict, n: int, m: int) -> VanDerPol | DoubleIntegrator:
    """Build a drift model from a scenario spec.

    `{"kind": "van_der_pol"}` is the paper's eq. (38) (a=2, b=3, c=1); a, b, c
    may each be a number, a list of n numbers (per agent) or an n x m list.
    `{"kind": "double_integrator"}` is f = 0.
    """
    if not isinstance(spec, dict):
        raise ValueError(f"{_PREFIX}: expected a table with a 'kind', got {short_repr(spec)}")
    kind = spec.get("kind")
    if kind not in _KEYS:
        raise ValueError(f"{_PREFIX}.kind: expected one of {sorted(_KEYS)}, got {short_repr(kind)}")
    unknown = sorted(str(k) for k in spec if k not in _KEYS[kind])
    if unknown:
        raise ValueError(
            f"{_PREFIX}: unknown key(s) {', '.join(f'{_PREFIX}.{k}' for k in unknown)} "
            f"for kind {kind!r} (allowed: {', '.join(_KEYS[kind])})"
        )
    if kind == "double_integrator":
        return DoubleIntegrator()
    defaults = {"a": 2.0, "b": 3.0, "c": 1.0}  # eq. (38)
    coeffs = {
        name: per_agent_array(spec.get(name, default), n, m, f"{_PREFIX}.{name}") for name, default in defaults.items()
    }
    return VanDerPol(**coeffs)
