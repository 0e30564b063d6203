"""Scenario files: TOML (or the same table as JSON, as ``smdob run`` hands it to its
processes), read with the standard library, validated key by key.

Every error is a :class:`ScenarioError` whose message starts with the dotted key at
fault, so the command line can print it on one line and exit with status 2.
``--set KEY=VALUE`` overrides take dotted keys and TOML values (a bare word is
taken as a string, so ``--set controller.protocol=none`` works unquoted).
"""
from __future__ import annotations

import copy
import json
import math
import re
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controller import EsoParams, Graph, LeaderVelocityParams, ProtocolParams, SmdobParams
from plant_sim.disturbance import make_disturbance
from plant_sim.dynamics import make_dynamics
from plant_sim.leader import make_leader
from plant_sim.saturation import make_saturation


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message names the key."""


class LeaderVelocityWarning(UserWarning):
    """The leader-velocity gain does not exceed the leader's acceleration bound."""


STALE_POLICIES = ("drop", "hold")
DEFAULT_STALE_TIMEOUT_S = 0.1   # controller.stale_timeout_s: past it a sample is stale
DEFAULT_TAIL_S = 10.0   # metrics.tail_s when the scenario does not set it (clamped to the duration)


# Allowed keys per table; a value of None means "any value, checked later".
SCHEMA = {
    "": {"name", "description", "duration_s", "seed", "graph", "plant", "leader", "controller", "metrics",
         "network"},
    "network": {"seed", "default", "sensor", "neighbour", "command", "leader", "edge"},
    "graph": {"adjacency", "pinning"},
    "plant": {"dynamics", "x0", "v0", "saturation", "unmatched", "matched", "substeps",
              "command_timeout_s", "safe_command", "max_command"},
    "controller": {"protocol", "rate_hz", "eta", "k", "rho1", "lam1", "rho2", "rho3", "rho4", "lam3",
                   "rho5", "rho6", "init", "scheme", "eso_sign", "leader_velocity",
                   "leader_velocity_gain", "rate_bound_x", "rate_bound_alpha", "stale_timeout_s",
                   "stale_policy"},
    "metrics": {"tail_s", "divergence_bound"},
}

CONTROLLER_DEFAULTS = {
    "protocol": "theorem11", "rate_hz": 1000.0, "eta": 1.0, "k": 2.0,
    # Table 1 of the paper
    "rho1": 2.0, "lam1": 0.6, "rho2": 5.0, "rho3": 5.0,
    "rho4": 2.0, "lam3": 0.8, "rho5": 9.0, "rho6": 10.0,
    "init": "measured", "scheme": "euler", "eso_sign": "corrected",
    "leader_velocity": "estimated", "leader_velocity_gain": 2.0,
}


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
    plant: dict          # dynamics, unmatched, matched, saturation, substeps
    plant_net: dict      # the plant process: command_timeout_s, safe_command
    leader: object
    protocol: ProtocolParams
    leader_velocity: LeaderVelocityParams
    tail_s: float
    divergence_bound: float
    network: dict | None = None   # seed, one ChannelModel per channel and per overridden edge
    stale: dict = field(default_factory=lambda: {"timeout_s": DEFAULT_STALE_TIMEOUT_S, "policy": "drop"})

    @property
    def rate_hz(self) -> float:
        return self.protocol.rate_hz

    @property
    def ticks(self) -> int:
        return int(round(self.duration_s * self.rate_hz))


def _number(key: str, value, *, positive=False, integer=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{key}: expected a number, got {value!r}")
    if integer and not isinstance(value, int):
        raise ScenarioError(f"{key}: expected an integer, got {value!r}")
    if not math.isfinite(value):
        raise ScenarioError(f"{key}: expected a finite number, got {value}")
    if positive and not value > 0:
        raise ScenarioError(f"{key}: must be > 0, got {value}")
    return value


def _table(key: str, value) -> dict:
    if not isinstance(value, dict):
        raise ScenarioError(f"{key}: expected a table, got {value!r}")
    allowed = SCHEMA.get(key)
    if allowed is not None:
        unknown = sorted(set(value) - allowed)
        if unknown:
            where = f"{key}." if key else ""
            raise ScenarioError(f"{where}{unknown[0]}: unknown key (allowed: {', '.join(sorted(allowed))})")
    return value


def _matrix(key: str, value, rows: int | None = None, cols: int | None = None) -> np.ndarray:
    if not isinstance(value, list) or not value or not all(isinstance(r, list) for r in value):
        raise ScenarioError(f"{key}: expected a list of rows (a matrix), got {value!r}")
    widths = {len(r) for r in value}
    if len(widths) != 1:
        raise ScenarioError(f"{key}: rows have different lengths {sorted(widths)}")
    for i, r in enumerate(value):
        for j, x in enumerate(r):
            _number(f"{key}[{i}][{j}]", x)
    arr = np.array(value, dtype=float)
    if rows is not None and arr.shape[0] != rows or cols is not None and arr.shape[1] != cols:
        raise ScenarioError(f"{key}: expected shape {rows} x {cols}, got {arr.shape[0]} x {arr.shape[1]}")
    return arr


def _vector(key: str, value, n: int | None = None) -> np.ndarray:
    if not isinstance(value, list) or not value:
        raise ScenarioError(f"{key}: expected a list of numbers, got {value!r}")
    for i, x in enumerate(value):
        _number(f"{key}[{i}]", x)
    if n is not None and len(value) != n:
        raise ScenarioError(f"{key}: expected {n} values (one per follower), got {len(value)}")
    return np.array(value, dtype=float)


def _state(key: str, value, n: int) -> np.ndarray:
    """Initial positions or velocities: n numbers (m = 1) or an n x m matrix."""
    if isinstance(value, list) and value and all(isinstance(r, list) for r in value):
        return _matrix(key, value, rows=n)
    return _vector(key, value, n)[:, None]


def _choice(key: str, value, choices) -> str:
    if value not in choices:
        raise ScenarioError(f"{key}: expected one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


def build(raw: dict) -> Scenario:
    """Validate a scenario table and build its parts; raise ScenarioError naming the key."""
    raw = copy.deepcopy(raw)
    _table("", raw)
    for section in ("graph", "plant", "leader"):
        if section not in raw:
            raise ScenarioError(f"{section}: missing table")
    name = raw.get("name", "scenario")
    if not isinstance(name, str):
        raise ScenarioError(f"name: expected a string, got {name!r}")
    if "duration_s" not in raw:
        raise ScenarioError("duration_s: missing")
    duration = float(_number("duration_s", raw["duration_s"], positive=True))

    g = _table("graph", raw["graph"])
    for key in ("adjacency", "pinning"):
        if key not in g:
            raise ScenarioError(f"graph.{key}: missing")
    adjacency = _matrix("graph.adjacency", g["adjacency"])
    n = adjacency.shape[0]
    if adjacency.shape[1] != n:
        raise ScenarioError(f"graph.adjacency: expected a square matrix, got {n} x {adjacency.shape[1]}")
    pinning = _vector("graph.pinning", g["pinning"], n)
    try:
        graph = Graph(adjacency, pinning)
    except ValueError as exc:
        raise ScenarioError(f"graph: {exc}") from None

    p = _table("plant", raw["plant"])
    for key in ("x0", "v0"):
        if key not in p:
            raise ScenarioError(f"plant.{key}: missing")
    x0 = _state("plant.x0", p["x0"], n)
    m = x0.shape[1]
    v0 = _state("plant.v0", p["v0"], n)
    if v0.shape != x0.shape:
        raise ScenarioError(f"plant.v0: shape {v0.shape[0]} x {v0.shape[1]} differs from plant.x0's {n} x {m}")
    substeps = p.get("substeps", 1)
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ScenarioError(f"plant.substeps: expected an integer >= 1, got {substeps!r}")
    plant_net = {
        "command_timeout_s": float(_number("plant.command_timeout_s", p.get("command_timeout_s", 0.05),
                                           positive=True)),
        "safe_command": float(_number("plant.safe_command", p.get("safe_command", 0.0))),
        # the plant process refuses a command beyond this (a corrupted or hostile one): safe, counted
        "max_command": float(_number("plant.max_command", p.get("max_command", 1e6), positive=True)),
    }
    dyn = p.get("dynamics", {"kind": "van_der_pol"})
    if isinstance(dyn, str):
        dyn = {"kind": dyn}
    try:
        plant = {
            "dynamics": make_dynamics(dyn, n, m),
            "unmatched": make_disturbance(p.get("unmatched", False), n, m, "plant.unmatched"),
            "matched": make_disturbance(p.get("matched", False), n, m, "plant.matched"),
            "saturation": make_saturation(p.get("saturation", False), "plant.saturation"),
            "substeps": substeps,
        }
        leader = make_leader(_table("leader", raw["leader"]), m)
    except ScenarioError:
        raise
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None

    c = dict(CONTROLLER_DEFAULTS)
    c.update(_table("controller", raw.get("controller", {})))
    stale = {"timeout_s": float(_number("controller.stale_timeout_s",
                                        c.pop("stale_timeout_s", DEFAULT_STALE_TIMEOUT_S), positive=True)),
             "policy": c.pop("stale_policy", "drop")}
    if stale["policy"] not in STALE_POLICIES:
        raise ScenarioError(f"controller.stale_policy: expected one of {', '.join(STALE_POLICIES)}, "
                            f"got {stale['policy']!r}")
    try:
        protocol, leader_velocity = _controller(c)
    except ScenarioError:
        raise
    except ValueError as exc:
        msg = str(exc)
        raise ScenarioError(msg if msg.startswith("controller.") else f"controller.{msg}") from None

    if leader_velocity.mode == "estimated" and not leader_velocity.beta > leader.accel_bound():
        warnings.warn(f"controller.leader_velocity_gain = {leader_velocity.beta:g} is not above the "
                      f"leader's peak acceleration {leader.accel_bound():.4g}: the neighbours-only "
                      "estimate of v0 need not converge (Cao and Ren need beta > sup |u0|)",
                      LeaderVelocityWarning, stacklevel=2)

    metrics = _table("metrics", raw.get("metrics", {}))
    if "tail_s" in metrics:
        tail = float(_number("metrics.tail_s", metrics["tail_s"], positive=True))
        if tail > duration:
            raise ScenarioError(f"metrics.tail_s: {tail} is longer than duration_s = {duration}")
    else:
        tail = min(DEFAULT_TAIL_S, duration)
    bound = float(_number("metrics.divergence_bound", metrics.get("divergence_bound", 1e3), positive=True))
    network = _network(_table("network", raw["network"]), edge_names(graph, leader_velocity.mode)) \
        if "network" in raw else None
    return Scenario(raw=raw, name=name, duration_s=duration, graph=graph, n=n, m=m, x0=x0, v0=v0,
                    plant=plant, plant_net=plant_net, leader=leader, protocol=protocol, leader_velocity=leader_velocity,
                    tail_s=tail, divergence_bound=bound, network=network, stale=stale)


def edge_names(graph: Graph, leader_velocity: str) -> list[str]:
    """The links of a run, ``channel:from->to`` with agents numbered from 1 and the leader 0:
    ``sensor:i->i``, ``neighbour:j->i`` (state and, estimated mode, estimate), ``leader:0->i``
    and ``command:i->plant``.  ``[network.edge."NAME"]`` overrides one of them."""
    names = []
    for i in range(graph.n):
        names.append(f"sensor:{i + 1}->{i + 1}")
        names += [f"neighbour:{j + 1}->{i + 1}" for j in graph.in_neighbours(i)]
        if graph.pinned(i) or leader_velocity == "broadcast":
            names.append(f"leader:0->{i + 1}")
        names.append(f"command:{i + 1}->plant")
    return names


CHANNEL_KEYS = {"delay_ms", "jitter_ms", "jitter", "loss", "burst", "duplicate", "reorder"}
BURST_KEYS = {"p", "r", "loss_good", "loss_bad"}


def _channel_model(key: str, spec: dict):
    from transport.impairment import ChannelModel, GilbertElliott

    unknown = sorted(set(spec) - CHANNEL_KEYS)
    if unknown:
        raise ScenarioError(f"{key}.{unknown[0]}: unknown key (allowed: {', '.join(sorted(CHANNEL_KEYS))})")
    kwargs = {}
    for name, scale in (("delay_ms", 1e-3), ("jitter_ms", 1e-3)):
        if name in spec:
            kwargs[name.replace("_ms", "_s")] = _number(f"{key}.{name}", spec[name]) * scale
    for name in ("jitter", "loss", "duplicate", "reorder"):
        if name in spec:
            kwargs[name] = spec[name]
    burst = spec.get("burst", False)
    try:
        if burst is not False:
            if not isinstance(burst, dict):
                raise ScenarioError(f"{key}.burst: expected false or a table with p, r, loss_good, loss_bad")
            bad = sorted(set(burst) - BURST_KEYS)
            if bad:
                raise ScenarioError(f"{key}.burst.{bad[0]}: unknown key (allowed: {', '.join(sorted(BURST_KEYS))})")
            kwargs["burst"] = GilbertElliott(**burst)
        return ChannelModel(**kwargs)
    except ScenarioError:
        raise
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{key}: {exc}") from None


def _network(spec: dict, edges: list[str]) -> dict:
    """``[network]``: ``seed``, a ``default`` channel, per-channel overrides of it, and
    per-edge overrides of those (``[network.edge."neighbour:2->1"]``)."""
    seed = spec.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"network.seed: expected an integer >= 0, got {seed!r}")
    base = spec.get("default", {})
    if not isinstance(base, dict):
        raise ScenarioError("network.default: expected a table")
    channels, raw_channels = {}, {}
    for name in ("sensor", "neighbour", "command", "leader"):
        over = spec.get(name, {})
        if not isinstance(over, dict):
            raise ScenarioError(f"network.{name}: expected a table")
        channels[name] = _channel_model(f"network.{name}" if name in spec else "network.default",
                                        {**base, **over})
        raw_channels[name] = {**base, **over}
    per_edge = spec.get("edge", {})
    if not isinstance(per_edge, dict):
        raise ScenarioError("network.edge: expected a table of edges")
    overrides = {}
    for edge, over in per_edge.items():
        key = f'network.edge."{edge}"'
        if edge not in edges:
            raise ScenarioError(f"{key}: no such edge in this graph (edges: {', '.join(edges)})")
        if not isinstance(over, dict):
            raise ScenarioError(f"{key}: expected a table")
        overrides[edge] = _channel_model(key, {**raw_channels[edge.split(":")[0]], **over})
    return {"seed": seed, "channels": channels, "edges": overrides}


def _controller(c: dict) -> tuple[ProtocolParams, LeaderVelocityParams]:
    for key in ("protocol", "init", "scheme", "eso_sign", "leader_velocity"):
        if not isinstance(c[key], str):
            raise ScenarioError(f"controller.{key}: expected a string, got {c[key]!r}")
    for key in ("rate_hz", "eta", "k", "rho1", "lam1", "rho2", "rho3", "rho4", "lam3", "rho5", "rho6",
                "leader_velocity_gain"):
        _number(f"controller.{key}", c[key])
    bounds = {}
    for key in ("rate_bound_x", "rate_bound_alpha"):
        if key in c:
            bounds[key] = float(_number(f"controller.{key}", c[key]))
    protocol = ProtocolParams(
        protocol=c["protocol"], rate_hz=float(c["rate_hz"]), eta=float(c["eta"]), k=float(c["k"]),
        eso_x=EsoParams(float(c["rho1"]), float(c["lam1"]), ("controller.rho1", "controller.lam1")),
        smdob_x=SmdobParams(float(c["rho2"]), float(c["rho3"]), ("controller.rho2", "controller.rho3"),
                            bounds.get("rate_bound_x"), "controller.rate_bound_x"),
        eso_alpha=EsoParams(float(c["rho4"]), float(c["lam3"]), ("controller.rho4", "controller.lam3")),
        smdob_alpha=SmdobParams(float(c["rho5"]), float(c["rho6"]), ("controller.rho5", "controller.rho6"),
                                bounds.get("rate_bound_alpha"), "controller.rate_bound_alpha"),
        init=c["init"], scheme=c["scheme"], eso_sign=c["eso_sign"],
    )
    leader_velocity = LeaderVelocityParams(c["leader_velocity"], float(c["leader_velocity_gain"]))
    return protocol, leader_velocity


def parse_value(text: str):
    """A ``--set`` value: TOML if it parses, else the bare text as a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_set(raw: dict, assignment: str) -> None:
    """Apply one ``KEY=VALUE`` override in place."""
    key, sep, text = assignment.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ScenarioError(f"--set {assignment!r}: expected KEY=VALUE with a dotted key")
    parts = [p.strip('"') for p in re.findall(r'"[^"]*"|[^.]+', key)]   # a."b.c".d: quoted parts keep dots
    node = raw
    for i, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ScenarioError(f"{'.'.join(parts[:i + 1])}: is not a table, cannot set {key}")
        node = child
    node[parts[-1]] = parse_value(text.strip())


def load(path: str | Path, overrides: list[str] = ()) -> Scenario:
    """Read, override and validate a scenario file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
        raw = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{path}: not valid JSON: {exc}") from None
    for assignment in overrides:
        apply_set(raw, assignment)
    return build(raw)
