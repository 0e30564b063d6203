"""``[sensors]``, ``[actuators]`` and ``[clocks]``: the followers' hardware (:mod:`plant_sim.hardware`, the
project's model, not the paper's).  Every value but ``delay``, ``seed`` and ``kind`` may be a
number, a list of one per follower, an n x m list, or a seeded draw
(``{ uniform = [a, b], seed = 1 }``, :mod:`.draws`).

    [sensors]
    kind = "gaussian"                  # or "uniform": noise on [-sigma, sigma]
    noise = { x = 1e-4, v = 1e-2 }     # standard deviation (half-width for uniform), >= 0
    quantum = { x = 1e-4 }             # the reading rounded to a multiple, > 0
    bias = { v = 1e-3 }
    delay = 1                          # samples, >= 0
    seed = 7                           # of the noise

    [actuators]
    dead_band = 0.01                   # >= 0
    rate_limit = 2000.0                # units of u per second, > 0
    lag_s = 0.01                       # first-order lag's time constant, >= 0

    [clocks]                           # each controller's own clock (controller.clock = "timer")
    ppm = { uniform = [-50.0, 50.0], seed = 3 }   # drift, > -1e6 (> 0: slow, its period stretched)
    offset_s = 0.0                     # its first instant after the plant's tick 0, >= 0
    jitter_s = 1e-4                    # each instant late by up to this, in [0, the period)
    seed = 5                           # of the jitter
"""

from __future__ import annotations

import numpy as np

from plant_sim.dynamics import per_agent_array
from plant_sim.hardware import NOISE_KINDS, ActuatorModel, ClockModel, SensorModel

from .draws import draw, is_draw
from .fields import ScenarioError, choice, count, table

SENSOR_KEYS = {"kind", "noise", "quantum", "bias", "delay", "seed"}
ACTUATOR_KEYS = {"lag_s", "rate_limit", "dead_band"}
CLOCK_KEYS = {"ppm", "offset_s", "jitter_s", "seed"}
SIGNALS = {"x", "v"}


def _value(key: str, value, n: int, m: int, low: float | None = None, strict: bool = False):
    """A per-agent value (float or array) that is finite and ``>= low`` (``> low`` if strict)."""
    if is_draw(value):
        value = draw(key, value, n)
    try:
        v = per_agent_array(value, n, m, key)
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    if low is not None:
        bad = np.asarray(v) <= low if strict else np.asarray(v) < low
        if np.any(bad):
            worst = float(np.asarray(v)[bad].flat[0])
            raise ScenarioError(f"{key}: must be {'>' if strict else '>='} {low:g}, got {worst!r}")
    return v


def _signals(key: str, spec, n: int, m: int, low: float | None, strict: bool = False) -> dict:
    table(key, spec, SIGNALS)
    return {s: _value(f"{key}.{s}", spec[s], n, m, low, strict) for s in sorted(spec)}


def expand_hardware_draws(raw: dict, n: int) -> None:
    """Replace every draw of ``raw``'s [sensors], [actuators] and [clocks] by its values, in place."""
    for section, keys in (("sensors", ("noise", "quantum", "bias")), ("actuators", None), ("clocks", None)):
        spec = raw.get(section)
        if not isinstance(spec, dict):
            continue
        if keys is None:
            raw[section] = {k: draw(f"{section}.{k}", v, n) if is_draw(v) else v for k, v in spec.items()}
            continue
        for key in keys:
            sub = spec.get(key)
            if isinstance(sub, dict):
                spec[key] = {s: draw(f"{section}.{key}.{s}", v, n) if is_draw(v) else v for s, v in sub.items()}


def sensor_model(spec: dict, n: int, m: int) -> SensorModel:
    table("sensors", spec, SENSOR_KEYS)
    kind = choice("sensors.kind", spec.get("kind", "gaussian"), NOISE_KINDS)
    return SensorModel(
        kind=kind,
        noise=_signals("sensors.noise", spec.get("noise", {}), n, m, 0.0),
        quantum=_signals("sensors.quantum", spec.get("quantum", {}), n, m, 0.0, strict=True),
        bias=_signals("sensors.bias", spec.get("bias", {}), n, m, None),
        delay=count("sensors.delay", spec.get("delay", 0), 0),
        seed=count("sensors.seed", spec.get("seed", 0), 0),
    )


def actuator_model(spec: dict, n: int, m: int) -> ActuatorModel:
    table("actuators", spec, ACTUATOR_KEYS)
    rate = spec.get("rate_limit")
    return ActuatorModel(
        lag_s=_value("actuators.lag_s", spec.get("lag_s", 0.0), n, m, 0.0),
        rate_limit=None if rate is None else _value("actuators.rate_limit", rate, n, m, 0.0, strict=True),
        dead_band=_value("actuators.dead_band", spec.get("dead_band", 0.0), n, m, 0.0),
    )


def _per_follower(key: str, value, n: int, low: float, strict: bool = False) -> np.ndarray:
    """A value of one number per follower, as an (n,) array."""
    v = _value(key, value, n, 1, low, strict)
    return np.broadcast_to(np.asarray(v, dtype=float).reshape(-1), (n,)).copy()


def clock_model(spec: dict, n: int, rate_hz: float) -> ClockModel:
    table("clocks", spec, CLOCK_KEYS)
    jitter = _per_follower("clocks.jitter_s", spec.get("jitter_s", 0.0), n, 0.0)
    if np.any(jitter >= 1.0 / rate_hz):
        worst = float(jitter[jitter >= 1.0 / rate_hz][0])
        raise ScenarioError(
            f"clocks.jitter_s: must be below the period {1.0 / rate_hz:g} s (controller.rate_hz = {rate_hz:g}), "
            f"so that the instants keep their order; got {worst!r}"
        )
    return ClockModel(
        ppm=_per_follower("clocks.ppm", spec.get("ppm", 0.0), n, -1e6, strict=True),
        offset_s=_per_follower("clocks.offset_s", spec.get("offset_s", 0.0), n, 0.0),
        jitter_s=jitter,
        seed=count("clocks.seed", spec.get("seed", 0), 0),
    )
