"""Leader trajectories x0(t), v0(t), u0(t) of the (virtual) leader agent 0.

Source: "A Novel Disturbance Observer for Multiagent Tracking Control with
Matched and Unmatched Uncertainties", eq. (3) (x0' = v0, v0' = u0) and
Assumption 3 (|u0| <= u0_bar, u0 unknown to the followers).

The paper does not state the leader trajectory of its Section 4; this project
defaults to x0 = sin t (`{"kind": "sinusoid"}`), a scenario setting.
Every leader here is given in closed form, so x0, v0 = x0' and u0 = v0'
satisfy eq. (3) exactly, and `accel_bound()` is the exact
max_k sup_t |u0_k(t)| (the infinity-norm form of Assumption 3, which is what a
componentwise sign-based v0 estimator needs: beta > accel_bound()).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

import numpy as np

from .dynamics import is_number, short_repr

__all__ = ["SinusoidLeader", "ConstantLeader", "SmoothPiecewiseLeader", "make_leader"]

_SMOOTHSTEP_ACC_MAX = 10.0 / math.sqrt(3.0)  # max |S''(s)| on [0, 1], at s = (1 -+ 1/sqrt 3)/2


def _vector(value: object, key: str, m: int | None = None) -> np.ndarray:
    """A number or a list of numbers as a finite 1-D float array (length 1 or m)."""
    if is_number(value):
        arr = np.array([float(value)])
    elif isinstance(value, (list, tuple, np.ndarray)) and len(value) > 0 and all(is_number(x) for x in value):
        arr = np.array(value, dtype=float)
    else:
        want = f"a list of {m} numbers" if m is not None else "a list of numbers"
        raise ValueError(f"{key}: expected a number or {want}, got {short_repr(value)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{key}: must be finite, got {short_repr(value)}")
    if m is not None and arr.size not in (1, m):
        raise ValueError(f"{key}: expected a number or a list of {m} numbers, got {short_repr(value)}")
    return arr


def _broadcast(named: dict[str, object], m: int | None, prefix: str = "") -> tuple[int, list[np.ndarray]]:
    """Validate and broadcast scalars / length-m lists to a common length m."""
    arrays = {name: _vector(value, prefix + name, m) for name, value in named.items()}
    if m is None:
        m = max(arr.size for arr in arrays.values())
        for name, arr in arrays.items():
            if arr.size not in (1, m):
                raise ValueError(f"{prefix}{name}: length {arr.size} does not broadcast to m = {m}")
    if m < 1:
        raise ValueError(f"{prefix}m: must be >= 1, got {m}")
    out = []
    for arr in arrays.values():
        full = np.array(np.broadcast_to(arr, (m,)))
        full.setflags(write=False)
        out.append(full)
    return m, out


def _times(ts) -> np.ndarray:
    return np.asarray(ts, dtype=float).reshape(-1)


@dataclass(frozen=True, slots=True, eq=False)
class SinusoidLeader:
    """x0(t) = offset + amplitude sin(omega t + phase), per component."""

    amplitude: object = 1.0
    omega: object = 1.0
    phase: object = 0.0
    offset: object = 0.0
    m: int | None = None

    def __post_init__(self) -> None:
        names = ("amplitude", "omega", "phase", "offset")
        m, arrays = _broadcast({n: getattr(self, n) for n in names}, self.m)
        object.__setattr__(self, "m", m)
        for name, arr in zip(names, arrays):
            object.__setattr__(self, name, arr)

    def position(self, t: float) -> np.ndarray:
        return self.offset + self.amplitude * np.sin(self.omega * t + self.phase)

    def velocity(self, t: float) -> np.ndarray:
        # eq. (3): v0 = x0'
        return self.amplitude * self.omega * np.cos(self.omega * t + self.phase)

    def acceleration(self, t: float) -> np.ndarray:
        # eq. (3): u0 = v0'
        return -self.amplitude * self.omega**2 * np.sin(self.omega * t + self.phase)

    def positions(self, ts) -> np.ndarray:
        return self.offset + self.amplitude * np.sin(np.multiply.outer(_times(ts), self.omega) + self.phase)

    def velocities(self, ts) -> np.ndarray:
        arg = np.multiply.outer(_times(ts), self.omega) + self.phase
        return self.amplitude * self.omega * np.cos(arg)

    def accelerations(self, ts) -> np.ndarray:
        arg = np.multiply.outer(_times(ts), self.omega) + self.phase
        return -self.amplitude * self.omega**2 * np.sin(arg)

    def accel_bound(self) -> float:
        return float(np.max(np.abs(self.amplitude) * self.omega**2))

    def describe(self) -> dict:
        return {
            "kind": "sinusoid",
            "amplitude": self.amplitude.tolist(),
            "omega": self.omega.tolist(),
            "phase": self.phase.tolist(),
            "offset": self.offset.tolist(),
        }


class ConstantLeader:
    """x0(t) = position, v0 = u0 = 0."""

    __slots__ = ("_position", "m")

    def __init__(self, position: object = 0.0, m: int | None = None) -> None:
        self.m, (self._position,) = _broadcast({"position": position}, m)

    def position(self, t: float) -> np.ndarray:
        return self._position.copy()

    def velocity(self, t: float) -> np.ndarray:
        return np.zeros(self.m)

    def acceleration(self, t: float) -> np.ndarray:
        return np.zeros(self.m)

    def positions(self, ts) -> np.ndarray:
        return np.tile(self._position, (_times(ts).size, 1))

    def velocities(self, ts) -> np.ndarray:
        return np.zeros((_times(ts).size, self.m))

    def accelerations(self, ts) -> np.ndarray:
        return np.zeros((_times(ts).size, self.m))

    def accel_bound(self) -> float:
        return 0.0

    def describe(self) -> dict:
        return {"kind": "constant", "position": self._position.tolist()}


class SmoothPiecewiseLeader:
    """Rest-to-rest moves between waypoints (t_k, p_k) with the quintic smoothstep.

    Between t_k and t_k+1: x0 = p_k + (p_k+1 - p_k) S(s), s = (t - t_k)/(t_k+1 - t_k),
    S(s) = 10 s^3 - 15 s^4 + 6 s^5, S'(0) = S'(1) = S''(0) = S''(1) = 0, so x0, v0
    and u0 are continuous; before t_0 it holds p_0, after t_K it holds p_K.
    """

    __slots__ = ("times", "points", "m", "_dp", "_dt", "_tlist")

    def __init__(self, times: object, positions: object, m: int | None = None) -> None:
        times = _vector(times, "times")
        if not (isinstance(positions, (list, tuple, np.ndarray)) and len(positions) == times.size):
            raise ValueError(f"positions: expected {times.size} entries (one per time), got {short_repr(positions)}")
        steps = np.diff(times)
        if np.any(steps <= 0):
            k = int(np.argmax(steps <= 0)) + 1
            raise ValueError(
                f"times: must be strictly increasing, times[{k}] = {times[k]} <= times[{k - 1}] = {times[k - 1]}"
            )
        self.m, points = _broadcast({f"positions[{k}]": p for k, p in enumerate(positions)}, m)
        self.times = times  # (K+1,) knots
        self.points = np.array(points)  # (K+1, m) waypoints
        self._dp = np.diff(self.points, axis=0)  # (K, m) segment displacements
        self._dt = steps  # (K,) segment durations
        self._tlist = times.tolist()
        for arr in (self.times, self.points, self._dp, self._dt):
            arr.setflags(write=False)

    # --- segment lookup: k in [0, K-1], s clipped to [0, 1] outside the knots
    def _segment(self, t: float) -> tuple[int, float]:
        k = min(max(bisect_right(self._tlist, t) - 1, 0), self._dt.size - 1)
        s = min(max((t - self._tlist[k]) / self._dt[k], 0.0), 1.0)
        return k, s

    def _segments(self, ts) -> tuple[np.ndarray, np.ndarray]:
        ts = _times(ts)
        k = np.clip(np.searchsorted(self.times, ts, side="right") - 1, 0, self._dt.size - 1)
        s = np.clip((ts - self.times[k]) / self._dt[k], 0.0, 1.0)
        return k, s

    def position(self, t: float) -> np.ndarray:
        if self._dt.size == 0:
            return self.points[0].copy()
        k, s = self._segment(t)
        big_s = s**3 * (10.0 - 15.0 * s + 6.0 * s * s)
        # (1 - S) p_k + S p_k+1 rather than p_k + S dp: exactly p_K after the last knot
        return (1.0 - big_s) * self.points[k] + big_s * self.points[k + 1]

    def velocity(self, t: float) -> np.ndarray:
        if self._dt.size == 0:
            return np.zeros(self.m)
        k, s = self._segment(t)
        # eq. (3): v0 = x0' = dp S'(s) / dt, S' = 30 s^2 (1 - s)^2
        return self._dp[k] * (30.0 * s * s * (1.0 - s) ** 2 / self._dt[k])

    def acceleration(self, t: float) -> np.ndarray:
        if self._dt.size == 0:
            return np.zeros(self.m)
        k, s = self._segment(t)
        # eq. (3): u0 = v0' = dp S''(s) / dt^2, S'' = 60 s (1 - s)(1 - 2 s)
        return self._dp[k] * (60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / self._dt[k] ** 2)

    def positions(self, ts) -> np.ndarray:
        if self._dt.size == 0:
            return np.tile(self.points[0], (_times(ts).size, 1))
        k, s = self._segments(ts)
        big_s = (s**3 * (10.0 - 15.0 * s + 6.0 * s * s))[:, None]
        return (1.0 - big_s) * self.points[k] + big_s * self.points[k + 1]

    def velocities(self, ts) -> np.ndarray:
        if self._dt.size == 0:
            return np.zeros((_times(ts).size, self.m))
        k, s = self._segments(ts)
        return self._dp[k] * (30.0 * s * s * (1.0 - s) ** 2 / self._dt[k])[:, None]

    def accelerations(self, ts) -> np.ndarray:
        if self._dt.size == 0:
            return np.zeros((_times(ts).size, self.m))
        k, s = self._segments(ts)
        return self._dp[k] * (60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / self._dt[k] ** 2)[:, None]

    def accel_bound(self) -> float:
        if self._dt.size == 0:
            return 0.0
        # |dp| times the factor, in the order accelerations() multiplies: |dp| / dt^2 first
        # underflowed to 0 for a subnormal step (5e-324) that the accelerations still carry
        return float(np.max(np.abs(self._dp) * (_SMOOTHSTEP_ACC_MAX / self._dt[:, None] ** 2)))

    def describe(self) -> dict:
        return {"kind": "piecewise", "times": self.times.tolist(), "positions": self.points.tolist()}


_KEYS = {
    "sinusoid": ("kind", "amplitude", "omega", "phase", "offset"),
    "constant": ("kind", "position"),
    "piecewise": ("kind", "times", "positions"),
}


def make_leader(spec: dict, m: int) -> SinusoidLeader | ConstantLeader | SmoothPiecewiseLeader:
    """Build the leader from a scenario spec; errors name the key ("leader.omega")."""
    if not isinstance(spec, dict):
        raise ValueError(f"leader: expected a table with a 'kind', got {short_repr(spec)}")
    kind = spec.get("kind")
    if kind not in _KEYS:
        raise ValueError(f"leader.kind: expected one of {sorted(_KEYS)}, got {short_repr(kind)}")
    unknown = sorted(str(k) for k in spec if k not in _KEYS[kind])
    if unknown:
        raise ValueError(
            f"leader: unknown key(s) {', '.join('leader.' + k for k in unknown)} "
            f"for kind {kind!r} (allowed: {', '.join(_KEYS[kind])})"
        )
    for name in _KEYS[kind][1:]:
        if kind != "sinusoid" and name not in spec:
            raise ValueError(f"leader.{name}: missing (required for kind {kind!r})")
    if kind == "sinusoid":
        values = {"amplitude": 1.0, "omega": 1.0, "phase": 0.0, "offset": 0.0}
        values.update({k: spec[k] for k in values if k in spec})
        _, arrays = _broadcast(values, m, "leader.")
        return SinusoidLeader(*arrays, m=m)
    if kind == "constant":
        _, (p,) = _broadcast({"position": spec["position"]}, m, "leader.")
        return ConstantLeader(p, m=m)
    times = _vector(spec["times"], "leader.times")
    if np.any(np.diff(times) <= 0):
        raise ValueError(f"leader.times: must be strictly increasing, got {short_repr(spec['times'])}")
    positions = spec["positions"]
    if not (isinstance(positions, (list, tuple)) and len(positions) == times.size):
        raise ValueError(
            f"leader.positions: expected {times.size} entries (one per leader.times), got {short_repr(positions)}"
        )
    _, points = _broadcast({f"positions[{k}]": p for k, p in enumerate(positions)}, m, "leader.")
    return SmoothPiecewiseLeader(times, points, m=m)
