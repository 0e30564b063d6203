"""Unknown nonsymmetric actuator saturation of the followers.

Source: "A Novel Disturbance Observer for Multiagent Tracking Control with
Matched and Unmatched Uncertainties", eq. (20) and Section 4
(u_min = 5, u_max = 10, i.e. u in [-5, 10]).

eq. (20), per component k:
    u_k = u_max   if vr_k >= u_max
    u_k = vr_k    if -u_min < vr_k < u_max
    u_k = -u_min  if vr_k <= -u_min
with u_min >= 0 and u_max >= 0. The paper prints the middle case as
"u_min < vr < u_max", which leaves (-u_min, u_min] undefined; the bounds it
states (-u_min below, u_max above) make -u_min the reading. So eq. (20) is
clip(vr, -u_min, u_max). Only the plant knows the bounds; the controller does
not (Remark 13).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .dynamics import coefficient, is_number, short_repr, subset_rows

__all__ = ["saturate", "Saturation", "NoSaturation", "make_saturation"]


def saturate(vr: np.ndarray, u_min, u_max, out: np.ndarray | None = None) -> np.ndarray:
    """eq. (20): clip vr to [-u_min, u_max] componentwise (NaN propagates)."""
    out = np.maximum(vr, -u_min, out=out)
    return np.minimum(out, u_max, out=out)


@dataclass(frozen=True, slots=True, eq=False)
class Saturation:
    """Actuator u = sat(vr) of eq. (20); u_min, u_max floats or arrays (n, m)-broadcastable."""

    u_min: float | np.ndarray
    u_max: float | np.ndarray
    _lo: float | np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("u_min", "u_max"):
            value = coefficient(name, getattr(self, name))
            if np.any(np.asarray(value) < 0):
                raise ValueError(f"{name}: must be >= 0 (eq. 20: u in [-u_min, u_max]), got {short_repr(value)}")
            object.__setattr__(self, name, value)
        lo = -self.u_min
        if isinstance(lo, np.ndarray):
            lo.setflags(write=False)
        object.__setattr__(self, "_lo", lo)

    def apply(self, vr: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """eq. (20): u = clip(vr, -u_min, u_max)."""
        out = np.maximum(vr, self._lo, out=out)
        return np.minimum(out, self.u_max, out=out)

    def clipped(self, vr: np.ndarray) -> np.ndarray:
        """True where eq. (20) changed the command: vr > u_max or vr < -u_min."""
        return (vr > self.u_max) | (vr < self._lo)

    def bounds(self, shape) -> tuple[np.ndarray, np.ndarray]:
        """``(-u_min, u_max)`` as full arrays of ``shape``, for compiled loops."""
        return tuple(
            np.ascontiguousarray(np.broadcast_to(np.asarray(b, dtype=float), shape)) for b in (self._lo, self.u_max)
        )

    def subset(self, idx: Sequence[int]) -> Saturation:
        return Saturation(subset_rows(self.u_min, idx), subset_rows(self.u_max, idx))

    def describe(self) -> dict:
        def listed(v):
            return v if isinstance(v, float) else v.tolist()

        return {"kind": "saturation", "u_min": listed(self.u_min), "u_max": listed(self.u_max)}


@dataclass(frozen=True, slots=True)
class NoSaturation:
    """An ideal actuator: u = vr."""

    def apply(self, vr: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        if out is None:
            return np.array(vr, dtype=float)
        out[...] = vr
        return out

    def clipped(self, vr: np.ndarray) -> np.ndarray:
        return np.zeros(np.shape(vr), dtype=bool)

    def bounds(self, shape) -> tuple[np.ndarray, np.ndarray]:
        """No bounds: ``(-inf, +inf)`` as full arrays of ``shape``."""
        return np.full(shape, -np.inf), np.full(shape, np.inf)

    def subset(self, idx: Sequence[int]) -> NoSaturation:
        return self

    def describe(self) -> dict:
        return {"kind": "none"}


def make_saturation(spec: object, key: str = "plant.saturation") -> Saturation | NoSaturation:
    """`False` -> NoSaturation; `[u_min, u_max]` -> Saturation (u in [-u_min, u_max])."""
    expected = "expected false or [u_min, u_max] (two finite numbers >= 0, u in [-u_min, u_max])"
    if spec is False:
        return NoSaturation()
    if not (isinstance(spec, (list, tuple)) and len(spec) == 2 and all(is_number(x) for x in spec)):
        raise ValueError(f"{key}: {expected}, got {short_repr(spec)}")
    u_min, u_max = (float(x) for x in spec)
    if not (math.isfinite(u_min) and math.isfinite(u_max)):
        raise ValueError(f"{key}: {expected}, got {short_repr(spec)}")
    if u_min < 0:
        raise ValueError(
            f"{key}: u_min = {u_min} must be >= 0; it is the magnitude of the lower bound "
            f"(the paper's [5, 10] means u in [-5, 10])"
        )
    if u_max < 0:
        raise ValueError(f"{key}: u_max = {u_max} must be >= 0")
    return Saturation(u_min, u_max)
