"""The plant: every follower (eq. 19) and the leader (eq. 3), advanced one control period at a time.

Time is the integer tick ``k`` and ``t = k / rate_hz``, never accumulated.  The
exogenous signals (disturbances, leader trajectory) depend on time alone, so they are
tabulated a chunk of ticks at a time, vectorised, and the inner loop only indexes.
The command is zero-order held over the period and saturated by the actuator model
of eq. (20) before it enters the dynamics.
"""

from __future__ import annotations

import numpy as np

from controller.state import Stateful

from .disturbance import SumOfSinusoids
from .saturation import NoSaturation, Saturation

# The exogenous tables (both disturbances at every RK4 stage time of a chunk of ticks) hold
# at most this many values: 2048 ticks for the paper's four followers, 25 for 10 000 (whose
# 2048-tick tables took 2.6 GB).
TABLE_BUDGET = 4_000_000


class Plant(Stateful):
    """Followers ``x' = v + dh(t)``, ``v' = f(x, v) + sat(vr) + dd(t)`` (eq. 19) and an analytic leader.

    ``substeps`` RK4 steps are taken per control period.  After ``step(vr)``,
    ``u`` is the applied (saturated) command.
    """

    _arrays = ("y",)
    _scalars = ("tick",)

    def __init__(
        self,
        dynamics,
        unmatched: SumOfSinusoids,
        matched: SumOfSinusoids,
        saturation: Saturation | NoSaturation,
        leader,
        x0,
        v0,
        rate_hz: float,
        substeps: int = 1,
        chunk_ticks: int | None = None,
        sensors=None,
        actuators=None,
    ):
        x0 = np.array(x0, dtype=float)
        v0 = np.array(v0, dtype=float)
        if x0.ndim != 2 or x0.shape != v0.shape:
            raise ValueError(f"plant: x0 {x0.shape} and v0 {v0.shape} must both be (agents, m)")
        n, m = x0.shape
        for name, d in (("plant.unmatched", unmatched), ("plant.matched", matched)):
            if (d.n, d.m) != (n, m):
                raise ValueError(f"{name}: disturbance is {d.n} x {d.m}, the plant is {n} x {m}")
        if leader.m != m:
            raise ValueError(f"leader: trajectory has m = {leader.m}, followers have m = {m}")
        if not (isinstance(substeps, int) and substeps >= 1):
            raise ValueError(f"plant.substeps: expected an integer >= 1, got {substeps!r}")
        self.n, self.m = n, m
        self.rate_hz = float(rate_hz)
        self.h = 1.0 / self.rate_hz
        self.substeps = substeps
        self.hs = self.h / substeps
        self.dynamics = dynamics
        self._coeffs = dynamics.coefficients(n, m)
        from .integrator import rk4_period  # numba: only a process that integrates a plant loads it

        self._rk4 = rk4_period
        self.unmatched = unmatched
        self.matched = matched
        self.saturation = saturation
        self.leader = leader
        self.y = np.stack((x0, v0))  # (x, v) stacked, (2, n, m)
        self.tick = 0
        self.u = np.zeros((n, m))
        if chunk_ticks is None:  # 2048 ticks, or fewer so that a table holds TABLE_BUDGET values
            chunk_ticks = max(1, min(2048, TABLE_BUDGET // (4 * substeps * n * m)))
        self._chunk = int(chunk_ticks)
        self._table_tick = None
        self._e = None
        self._lead = None  # (start, x0, v0): the leader's tables, read ahead of the disturbances'
        # the hardware model around eq. (19)-(20) (plant_sim.hardware, not the paper's):
        # None reads the state exactly and applies sat(vr) at once
        self.sensors = None if sensors is None else sensors.start(self.y, self._chunk)
        self.actuators = None if actuators is None else actuators.start((n, m), self.rate_hz)

    @property
    def x(self) -> np.ndarray:
        return self.y[0]

    @property
    def v(self) -> np.ndarray:
        return self.y[1]

    @property
    def t(self) -> float:
        return self.tick / self.rate_hz

    def _table(self, tick: int) -> int:
        """Offset of ``tick`` in the exogenous tables, refilling them when it falls outside."""
        start = self._table_tick
        if start is None or not (start <= tick < start + self._chunk):
            two_s = 2 * self.substeps
            size = self._chunk * two_s + 1  # the points of _grid(tick): RK4's stage times
            if self._e is None or self._e.shape[0] != size:
                self._e = np.empty((size, 2, self.n, self.m))  # (dh, dd) of eq. (19), reused
            scale = two_s * self.rate_hz  # t = q / scale, the grid the rotation steps along
            self.unmatched.grid_into(tick * two_s, scale, self._e[:, 0])
            self.matched.grid_into(tick * two_s, scale, self._e[:, 1])
            _, self._x0, self._v0 = self._leader_tables(tick)
            self._lead = None
            self._dh_tick = self._e[::two_s, 0]
            self._table_tick = start = tick
        return tick - start

    def _grid(self, tick: int) -> np.ndarray:
        """The half-substep grid (RK4's stage times) of the tables that start at ``tick``."""
        two_s = 2 * self.substeps
        q = np.arange(tick * two_s, (tick + self._chunk) * two_s + 1, dtype=np.float64)
        return q / (two_s * self.rate_hz)

    def _leader_tables(self, tick: int) -> tuple:
        """``(start, x0, v0)``: the leader at the control ticks of the tables that start at
        ``tick``, kept (:attr:`_lead`) for whoever fills the rest; the ones kept already if
        they start there."""
        if self._lead is None or self._lead[0] != tick:
            tk = self._grid(tick)[:: 2 * self.substeps]  # control ticks
            self._lead = (tick, self.leader.positions(tk), self.leader.velocities(tk))
        return self._lead

    def exogenous(self, tick: int) -> tuple[int, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The tables that hold ``tick``: ``(offset, end, e, x0, v0, dh)``, ``offset`` its row
        and ``end`` the first tick past them; ``e`` the disturbances on RK4's stage grid
        (row ``2 substeps (tick - start)`` is the tick's), ``x0``, ``v0`` the leader and
        ``dh`` the unmatched disturbance at each tick.  For a compiled loop over ticks."""
        off = self._table(tick)
        return off, tick - off + self._chunk, self._e, self._x0, self._v0, self._dh_tick

    def advance_to(self, tick: int, u: np.ndarray) -> None:
        """A compiled loop stepped :attr:`y` up to ``tick`` in place, the last input applied
        being ``u``: take over its tick and input."""
        self.tick, self.u = int(tick), np.array(u, dtype=float)

    def leader_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Leader position and velocity ``(x0, v0)`` at the current tick, each (m,).  From
        the tables if they hold the tick; otherwise from the leader's tables alone, filled
        on the grid the disturbances' will have and kept for them (the same call, the same
        values), leaving those to whoever steps.  At 1000 followers a chunk of them costs
        0.05-0.1 s: the in-process run's first read filled chunk 0 on one thread before the
        loop splits the tables across threads, and its last read (the tick after the run)
        filled a chunk nothing used."""
        tick, start = self.tick, self._table_tick
        if start is not None and start <= tick < start + self._chunk:
            return self._x0[tick - start], self._v0[tick - start]
        lead = self._lead
        if lead is None or not (lead[0] <= tick < lead[0] + self._chunk):
            lead = self._leader_tables(tick)
        return lead[1][tick - lead[0]], lead[2][tick - lead[0]]

    def unmatched_now(self) -> np.ndarray:
        """The unmatched disturbance ``dh`` at the current tick, (n, m)."""
        off = self._table(self.tick)  # first: it fills the tables this reads
        return self._dh_tick[off]

    def measured(self) -> tuple[np.ndarray, np.ndarray]:
        """What the followers' sensors read at the current tick, ``(x_m, v_m)`` each (n, m):
        the state itself without a sensor model, else :meth:`plant_sim.hardware.Sensors.measure`."""
        if self.sensors is None:
            return self.x, self.v
        ym = self.sensors.measure(self.tick, self.y)
        return ym[0], ym[1]

    def restart_sensors(self) -> None:
        """The state was set from a snapshot: the sensors' delay line starts from it."""
        if self.sensors is not None:
            self.sensors.restart(self.tick, self.y)

    def applied(self, vr: np.ndarray, commit: bool = False) -> np.ndarray:
        """The input :meth:`step` applies for ``vr`` now: eq. (20)'s saturation, then the
        drive (not the paper's); ``commit=False`` leaves the drive's state as it is."""
        u = self.saturation.apply(np.asarray(vr, dtype=np.float64))  # (20)
        return u if self.actuators is None else self.actuators.apply(u, commit=commit)

    def step(self, vr: np.ndarray) -> None:
        """Apply the command ``vr`` for one control period (zero-order hold) and advance."""
        off = self._table(self.tick)
        vr = np.asarray(vr, dtype=np.float64)
        if vr.shape != (self.n, self.m):
            raise ValueError(f"plant: command shape {vr.shape}, expected {(self.n, self.m)}")
        u = np.ascontiguousarray(self.applied(vr, commit=True))  # (20), then the drive
        if self.sensors is not None:
            self.sensors.remember(self.tick, self.y)  # a tick nobody read stays in the delay line
        self.u = u
        a, b, bc = self._coeffs
        self._rk4(self.y, self._e, 2 * self.substeps * off, self.substeps, self.hs, u, a, b, bc)
        self.tick += 1
