"""Scenario files in, a validated :class:`Scenario` out.

TOML (or the same table as JSON, as ``smdob run`` hands it to its processes), read with
the standard library and validated key by key.  Every error is a :class:`ScenarioError`
whose message starts with the dotted key at fault, so the command line can print it on
one line and exit with status 2.  ``--set KEY=VALUE`` overrides take dotted keys and TOML
values (a bare word is taken as a string, so ``--set controller.protocol=none`` works
unquoted).
"""

from __future__ import annotations

import copy
import json
import re
import warnings
from pathlib import Path

from controller import EsoParams, Graph, LeaderVelocityParams, ProtocolParams, SmdobParams
from plant_sim.disturbance import make_disturbance
from plant_sim.dynamics import make_dynamics
from plant_sim.leader import make_leader
from plant_sim.plant import Plant
from plant_sim.saturation import make_saturation

from ..wiring import edge_names
from .draws import expand_draws
from .fields import ScenarioError, choice, initial_state, number, string, table
from .graphs import Edges, graph_arrays
from .parts import (
    BRIDGES,
    CATCH_UPS,
    CLOCKS,
    CONTROLLER_DEFAULTS,
    STALE_POLICIES,
    CommandGuard,
    MetricsPart,
    PlantPart,
    Scenario,
    StalePolicy,
)


class LeaderVelocityWarning(UserWarning):
    """The leader-velocity gain does not exceed the leader's acceleration bound."""


# Allowed keys per table
SCHEMA = {
    "": {
        "name",
        "description",
        "duration_s",
        "seed",
        "graph",
        "plant",
        "leader",
        "controller",
        "metrics",
        "network",
        "sensors",
        "actuators",
        "clocks",
    },
    "network": {"seed", "default", "sensor", "neighbour", "command", "leader", "edge"},
    "graph": {"adjacency", "edges", "generate", "agents", "pinning"},
    "plant": {
        "dynamics",
        "x0",
        "v0",
        "saturation",
        "unmatched",
        "matched",
        "substeps",
        "command_timeout_s",
        "safe_command",
        "max_command",
    },
    "controller": {
        *CONTROLLER_DEFAULTS,
        "rate_bound_x",
        "rate_bound_alpha",
        "stale_timeout_s",
        "stale_policy",
        "clock",
        "catch_up",
        "bridge",
    },
    "metrics": {"tail_s", "divergence_bound"},
}


def build(raw: dict) -> Scenario:
    """Validate a scenario table and build its parts; raise ScenarioError naming the key."""
    raw = copy.deepcopy(raw)
    table("", raw, SCHEMA[""])
    for section in ("graph", "plant", "leader"):
        if section not in raw:
            raise ScenarioError(f"{section}: missing table")
    name = string("name", raw.get("name", "scenario"))
    if "duration_s" not in raw:
        raise ScenarioError("duration_s: missing")
    duration = float(number("duration_s", raw["duration_s"], positive=True))
    graph = _graph(table("graph", raw["graph"], SCHEMA["graph"]))
    n = graph.n
    p = expand_draws(table("plant", raw["plant"], SCHEMA["plant"]), n)
    for key in ("x0", "v0"):
        if key not in p:
            raise ScenarioError(f"plant.{key}: missing")
    x0 = initial_state("plant.x0", p["x0"], n)
    m = x0.shape[1]
    v0 = initial_state("plant.v0", p["v0"], n)
    if v0.shape != x0.shape:
        raise ScenarioError(f"plant.v0: shape {v0.shape[0]} x {v0.shape[1]} differs from plant.x0's {n} x {m}")
    substeps = _substeps(p)
    guard = _guard(p)
    try:
        plant = _plant(p, n, m, substeps, raw)
        leader = make_leader(table("leader", raw["leader"]), m)
    except ScenarioError:
        raise
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    c = dict(CONTROLLER_DEFAULTS)
    c.update(table("controller", raw.get("controller", {}), SCHEMA["controller"]))
    stale = _stale(c, "clocks" in raw)
    protocol, leader_velocity = _controller(c)
    if leader_velocity.mode == "estimated" and not leader_velocity.beta > leader.accel_bound():
        warnings.warn(
            f"controller.leader_velocity_gain = {leader_velocity.beta:g} is not above the "
            f"leader's peak acceleration {leader.accel_bound():.4g}: the neighbours-only "
            "estimate of v0 need not converge (Cao and Ren need beta > sup |u0|)",
            LeaderVelocityWarning,
            stacklevel=2,
        )
    metrics = _metrics(table("metrics", raw.get("metrics", {}), SCHEMA["metrics"]), duration)
    estimated = leader_velocity.mode == "estimated"
    network = None
    if "network" in raw:  # the channel models' module (3 ms of a node's start) only for [network]
        from .network import network_part

        network = network_part(table("network", raw["network"], SCHEMA["network"]), edge_names(graph, estimated))
    return Scenario(
        raw=raw,
        name=name,
        duration_s=duration,
        graph=graph,
        n=n,
        m=m,
        x0=x0,
        v0=v0,
        plant=plant,
        guard=guard,
        leader=leader,
        protocol=protocol,
        leader_velocity=leader_velocity,
        metrics=metrics,
        network=network,
        stale=stale,
        clocks=_clocks(raw, n, protocol.rate_hz),
    )


def _graph(g: dict) -> Graph:
    n, arrays, pinning = graph_arrays(g)
    try:
        if isinstance(arrays, Edges):
            return Graph.from_edges(n, arrays.rows, arrays.cols, arrays.weights, pinning)
        return Graph(arrays, pinning)
    except ValueError as exc:
        raise ScenarioError(f"graph: {exc}") from None


def _guard(p: dict) -> CommandGuard:
    d = CommandGuard()
    return CommandGuard(
        command_timeout_s=float(
            number("plant.command_timeout_s", p.get("command_timeout_s", d.command_timeout_s), positive=True)
        ),
        safe_command=float(number("plant.safe_command", p.get("safe_command", d.safe_command))),
        max_command=float(number("plant.max_command", p.get("max_command", d.max_command), positive=True)),
    )


def _substeps(p: dict) -> int:
    substeps = p.get("substeps", 1)
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ScenarioError(f"plant.substeps: expected an integer >= 1, got {substeps!r}")
    return substeps


def _plant(p: dict, n: int, m: int, substeps: int, raw: dict) -> PlantPart:
    dyn = p.get("dynamics", {"kind": "van_der_pol"})
    if isinstance(dyn, str):
        dyn = {"kind": dyn}
    hardware = {}
    if "sensors" in raw or "actuators" in raw:  # the hardware model: absent, the plant is ideal
        from .hardware import actuator_model, sensor_model

        if "sensors" in raw:
            hardware["sensors"] = sensor_model(raw["sensors"], n, m)
        if "actuators" in raw:
            hardware["actuators"] = actuator_model(raw["actuators"], n, m)
    return PlantPart(
        **hardware,
        dynamics=make_dynamics(dyn, n, m),
        unmatched=make_disturbance(p.get("unmatched", False), n, m, "plant.unmatched"),
        matched=make_disturbance(p.get("matched", False), n, m, "plant.matched"),
        saturation=make_saturation(p.get("saturation", False), "plant.saturation"),
        substeps=substeps,
    )


def _stale(c: dict, clocks: bool) -> StalePolicy:
    """Takes the stale-data keys out of the controller table ``c``; with a ``[clocks]``
    table (``clocks``) every controller keeps its own clock, its timer loop."""
    d = StalePolicy()
    timeout = float(number("controller.stale_timeout_s", c.pop("stale_timeout_s", d.timeout_s), positive=True))
    policy = choice("controller.stale_policy", c.pop("stale_policy", d.policy), STALE_POLICIES)
    clock = choice("controller.clock", c.pop("clock", "timer" if clocks else d.clock), CLOCKS)
    if clocks and clock != "timer":
        raise ScenarioError(
            f"controller.clock: {clock!r} steps the plant's ticks, so a [clocks] table has no say; "
            '[clocks] needs the controllers\' own loops, controller.clock = "timer" (its default there)'
        )
    catch_up = choice("controller.catch_up", c.pop("catch_up", d.catch_up), CATCH_UPS)
    bridge = choice("controller.bridge", c.pop("bridge", d.bridge), BRIDGES)
    return StalePolicy(timeout, policy, clock, catch_up, bridge)


def _clocks(raw: dict, n: int, rate_hz: float) -> object:
    """``[clocks]``'s model (:class:`plant_sim.hardware.ClockModel`), None without the table."""
    if "clocks" not in raw:
        return None
    from .hardware import clock_model

    return clock_model(raw["clocks"], n, rate_hz)


def _metrics(metrics: dict, duration: float) -> MetricsPart:
    d = MetricsPart()
    if "tail_s" in metrics:
        tail = float(number("metrics.tail_s", metrics["tail_s"], positive=True))
        if tail > duration:
            raise ScenarioError(f"metrics.tail_s: {tail} is longer than duration_s = {duration}")
    else:
        tail = min(d.tail_s, duration)
    bound = float(
        number("metrics.divergence_bound", metrics.get("divergence_bound", d.divergence_bound), positive=True)
    )
    return MetricsPart(tail, bound)


def _controller(c: dict) -> tuple[ProtocolParams, LeaderVelocityParams]:
    try:
        return _controller_params(c)
    except ScenarioError:
        raise
    except ValueError as exc:
        msg = str(exc)
        raise ScenarioError(msg if msg.startswith("controller.") else f"controller.{msg}") from None


def _controller_params(c: dict) -> tuple[ProtocolParams, LeaderVelocityParams]:
    for key in ("protocol", "init", "scheme", "eso_sign", "leader_velocity", "precision"):
        string(f"controller.{key}", c[key])
    for key in (
        "rate_hz",
        "eta",
        "k",
        "rho1",
        "lam1",
        "rho2",
        "rho3",
        "rho4",
        "lam3",
        "rho5",
        "rho6",
        "leader_velocity_gain",
    ):
        number(f"controller.{key}", c[key])
    bounds = {}
    for key in ("rate_bound_x", "rate_bound_alpha"):
        if key in c:
            bounds[key] = float(number(f"controller.{key}", c[key]))
    protocol = ProtocolParams(
        protocol=c["protocol"],
        rate_hz=float(c["rate_hz"]),
        eta=float(c["eta"]),
        k=float(c["k"]),
        eso_x=_eso(c, "rho1", "lam1"),
        smdob_x=_smdob(c, "rho2", "rho3", "rate_bound_x", bounds),
        eso_alpha=_eso(c, "rho4", "lam3"),
        smdob_alpha=_smdob(c, "rho5", "rho6", "rate_bound_alpha", bounds),
        init=c["init"],
        scheme=c["scheme"],
        eso_sign=c["eso_sign"],
        observer_substeps=c["observer_substeps"],  # ProtocolParams checks it, naming the key
        precision=c["precision"],
    )
    return protocol, LeaderVelocityParams(c["leader_velocity"], float(c["leader_velocity_gain"]))


def _eso(c: dict, rho: str, lam: str) -> EsoParams:
    """The ESO gains of ``[controller]`` keys ``rho``, ``lam``; errors name those keys."""
    return EsoParams(float(c[rho]), float(c[lam]), (f"controller.{rho}", f"controller.{lam}"))


def _smdob(c: dict, c1: str, c2: str, bound: str, bounds: dict) -> SmdobParams:
    """The SMDOB gains of keys ``c1``, ``c2`` with the optional Lemma 2 rate bound ``bound``."""
    return SmdobParams(float(c[c1]), float(c[c2]), (f"controller.{c1}", f"controller.{c2}"), bounds.get(bound),
                       f"controller.{bound}")  # fmt: skip


def build_plant(sc: Scenario) -> Plant:
    """The scenario's plant at its initial state, stepping at the control rate."""
    p = sc.plant
    return Plant(
        p.dynamics,
        p.unmatched,
        p.matched,
        p.saturation,
        sc.leader,
        sc.x0,
        sc.v0,
        sc.rate_hz,
        p.substeps,
        sensors=p.sensors,
        actuators=p.actuators,
    )


def parse_value(text: str):
    """A ``--set`` value: TOML if it parses, else the bare text as a string."""
    import tomllib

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
    parts = [p.strip('"') for p in re.findall(r'"[^"]*"|[^.]+', key)]  # a."b.c".d: quoted parts keep dots
    node = raw
    for i, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ScenarioError(f"{'.'.join(parts[: i + 1])}: is not a table, cannot set {key}")
        node = child
    node[parts[-1]] = parse_value(text.strip())


def load(path: str | Path, overrides: list[str] = ()) -> Scenario:
    """Read, override and validate a scenario file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read: {exc}") from None
    return load_text(text, path.suffix, overrides, str(path))


def load_text(text: str, suffix: str, overrides: list[str] = (), name: str = "scenario") -> Scenario:
    """A scenario from a file's text (``suffix`` ``.json`` or TOML otherwise): what a sweep
    sends a worker on another machine, which need not have the file."""
    if suffix == ".json":  # the run's scenario.json, which every process of a run loads
        try:
            raw = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ScenarioError(f"{name}: not valid JSON: {exc}") from None
    else:
        import tomllib  # here, not at the top: a process's start does without its 10 ms import

        try:
            raw = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(f"{name}: not valid TOML: {exc}") from None
    for assignment in overrides:
        apply_set(raw, assignment)
    return build(raw)
