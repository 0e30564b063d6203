"""The typed parts of a validated scenario, each with its defaults written once.

Table 1's gains and the protocol's defaults live in :class:`controller.ProtocolParams`;
the controller table's defaults below are read off it, so they cannot drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from controller import Graph, LeaderVelocityEstimator, LeaderVelocityParams, ProtocolParams

if TYPE_CHECKING:  # built by .network, for a scenario with [network] only
    from transport.impairment import ChannelModel

STALE_POLICIES = ("drop", "hold")
CLOCKS = ("measurement", "timer")  # controller.clock: what a real-time controller steps by
CATCH_UPS = ("interpolate", "newest")  # controller.catch_up: the samples of the periods it missed
BRIDGES = ("catch_up", "anchor")  # controller.bridge: how a restarted controller crosses its gap
# a real-time controller steps at most this much of the plant's time after a stall (a
# compiled step is about 30 us: the few-hundred-millisecond stalls of these machines cost a
# few ms to catch up)
CATCH_UP_S = 1.0
BRIDGE_STEPS = 50  # and crosses a resumed gap in at most this many steps (Pack._resume)
CHANNELS = ("sensor", "neighbour", "command", "leader")


def _controller_defaults() -> dict:
    """``[controller]`` keys and their defaults: Table 1 of the paper, from ProtocolParams."""
    p, lv = ProtocolParams(), LeaderVelocityParams()
    return {
        "protocol": p.protocol,
        "rate_hz": p.rate_hz,
        "eta": p.eta,
        "k": p.k,
        "rho1": p.eso_x.rho,
        "lam1": p.eso_x.lam,
        "rho2": p.smdob_x.c1,
        "rho3": p.smdob_x.c2,
        "rho4": p.eso_alpha.rho,
        "lam3": p.eso_alpha.lam,
        "rho5": p.smdob_alpha.c1,
        "rho6": p.smdob_alpha.c2,
        "init": p.init,
        "scheme": p.scheme,
        "observer_substeps": p.observer_substeps,
        "eso_sign": p.eso_sign,
        "precision": p.precision,
        "leader_velocity": lv.mode,
        "leader_velocity_gain": lv.beta,
    }


CONTROLLER_DEFAULTS = _controller_defaults()


@dataclass(frozen=True)
class PlantPart:
    """``[plant]``: the followers' physics, as :class:`plant_sim.plant.Plant` takes them."""

    dynamics: object  # plant_sim.dynamics: VanDerPol, DoubleIntegrator, ...
    unmatched: object  # plant_sim.disturbance.SumOfSinusoids, dh of eq. (19)
    matched: object  # df of eq. (19)
    saturation: object  # plant_sim.saturation: Saturation (eq. 20) or NoSaturation
    substeps: int = 1
    # [sensors], [actuators]: plant_sim.hardware's models (not the paper's); None: ideal
    sensors: object = None
    actuators: object = None


@dataclass(frozen=True)
class CommandGuard:
    """What the plant process does with late or implausible commands (``[plant]`` keys)."""

    command_timeout_s: float = 0.05  # the watchdog: no new command for this long -> safe command
    safe_command: float = 0.0
    max_command: float = 1e6  # beyond it a command is refused (corrupted or hostile): safe, counted


@dataclass(frozen=True)
class StalePolicy:
    """``controller.stale_timeout_s``, ``controller.stale_policy``, ``controller.clock``,
    ``controller.catch_up`` and ``controller.bridge``: how a real-time controller treats the
    time of its samples."""

    timeout_s: float = 0.1  # past it a sample is stale
    policy: str = "drop"  # drop (re-weight the row) or hold (use it as it is)
    # measurement: a real-time controller steps the plant's periods, woken by its measurement;
    # timer: a period of its own fixed-rate loop, on whatever sample is newest
    clock: str = "measurement"
    # the periods stepped after a stall, whose samples never came: on the samples linearly
    # interpolated between the last step's and the newest (interpolate), or on the newest
    catch_up: str = "interpolate"
    # a controller resumed from its snapshot: the periods since the snapshot's stepped as a
    # stall's are (catch_up, up to the 1 s cap), or its auxiliary states re-anchored on the
    # first new measurement and one period stepped (anchor)
    bridge: str = "catch_up"


@dataclass(frozen=True)
class MetricsPart:
    """``[metrics]``: the tail the summary measures and where a run counts as diverged."""

    tail_s: float = 10.0  # clamped to the duration when the file does not set it
    divergence_bound: float = 1e3


@dataclass(frozen=True)
class NetworkPart:
    """``[network]``: a seed, one channel model per channel, and per-edge overrides."""

    seed: int
    channels: dict[str, ChannelModel]
    edges: dict[str, ChannelModel] = field(default_factory=dict)

    def model(self, channel: str, edge: str) -> ChannelModel:
        """The model of one link: its edge's override, else its channel's."""
        return self.edges.get(edge, self.channels[channel])


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: the raw table (for records) and the built parts."""

    raw: dict
    name: str
    duration_s: float
    graph: Graph
    n: int
    m: int
    x0: np.ndarray
    v0: np.ndarray
    plant: PlantPart
    guard: CommandGuard
    leader: object
    protocol: ProtocolParams
    leader_velocity: LeaderVelocityParams
    metrics: MetricsPart
    network: NetworkPart | None = None
    stale: StalePolicy = StalePolicy()
    # [clocks]: plant_sim.hardware.ClockModel, each controller's own clock; None: the plant's
    clocks: object = None

    @property
    def rate_hz(self) -> float:
        return self.protocol.rate_hz

    @property
    def ticks(self) -> int:
        return int(round(self.duration_s * self.rate_hz))

    @property
    def tail_s(self) -> float:
        return self.metrics.tail_s

    @property
    def divergence_bound(self) -> float:
        return self.metrics.divergence_bound

    @property
    def estimated(self) -> bool:
        """Whether followers estimate v0 from their neighbours (else it is broadcast)."""
        return self.leader_velocity.mode == "estimated"

    def leader_velocity_estimator(self, rows=None) -> LeaderVelocityEstimator | None:
        """The estimator of followers ``rows`` (0-based; all when None), with the scenario's
        scheme and their rows' degrees, or None when v0 is broadcast."""
        if not self.estimated:
            return None
        degree = self.graph.degree if rows is None else self.graph.degree[list(rows)]
        shape = (degree.shape[0], self.m)
        p = self.protocol
        return LeaderVelocityEstimator(self.leader_velocity, self.rate_hz, shape, p.scheme, degree, p.precision)
