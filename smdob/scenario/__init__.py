"""Scenario files: TOML in, typed and validated parts out; errors name the dotted key."""

from .build import LeaderVelocityWarning, apply_set, build, build_plant, load, load_text, parse_value
from .fields import ScenarioError
from .parts import (
    BRIDGE_STEPS,
    BRIDGES,
    CATCH_UP_S,
    CHANNELS,
    CONTROLLER_DEFAULTS,
    STALE_POLICIES,
    CommandGuard,
    MetricsPart,
    NetworkPart,
    PlantPart,
    Scenario,
    StalePolicy,
)

__all__ = [
    "BRIDGE_STEPS",
    "BRIDGES",
    "CATCH_UP_S",
    "CHANNELS",
    "CONTROLLER_DEFAULTS",
    "STALE_POLICIES",
    "CommandGuard",
    "LeaderVelocityWarning",
    "MetricsPart",
    "NetworkPart",
    "PlantPart",
    "Scenario",
    "ScenarioError",
    "StalePolicy",
    "apply_set",
    "build",
    "build_plant",
    "load",
    "load_text",
    "parse_value",
]
