"""Per-agent values drawn from seeded distributions, wherever ``[plant]`` takes a list of
one value per follower: ``x0``, ``v0``, the dynamics' coefficients and the disturbances'
``amp``, ``omega`` and ``phase``.

    x0 = { uniform = [-1.0, 1.0], seed = 2 }          # n values
    amp = { normal = [1.0, 0.2], seed = 3 }            # mean, standard deviation
    v0 = { uniform = [-0.5, 0.5], seed = 4, components = 2 }   # n x 2

The draw is numpy's ``default_rng(seed)``, so a file gives the same values on every
machine and in every process; the table is replaced by the list before the usual checks.
"""

from __future__ import annotations

import numpy as np

from .fields import ScenarioError, count, number, table

DISTRIBUTIONS = ("uniform", "normal")
PER_AGENT = {"dynamics": ("a", "b", "c"), "unmatched": ("amp", "omega", "phase"), "matched": ("amp", "omega", "phase")}


def is_draw(value) -> bool:
    return isinstance(value, dict) and any(k in value for k in DISTRIBUTIONS)


def draw(key: str, spec: dict, n: int) -> list:
    """The n values (or n x ``components``) that ``spec`` draws."""
    table(key, spec, {*DISTRIBUTIONS, "seed", "components"})
    kinds = [k for k in DISTRIBUTIONS if k in spec]
    if len(kinds) != 1:
        raise ScenarioError(f"{key}: expected one of {', '.join(DISTRIBUTIONS)}, got {', '.join(kinds)}")
    kind = kinds[0]
    args = spec[kind]
    if not isinstance(args, list) or len(args) != 2:
        raise ScenarioError(
            f"{key}.{kind}: expected [{'low, high' if kind == 'uniform' else 'mean, std'}], got {args!r}"
        )
    a, b = (float(number(f"{key}.{kind}[{i}]", x)) for i, x in enumerate(args))
    if kind == "uniform" and a > b:
        raise ScenarioError(f"{key}.uniform: low {a} is above high {b}")
    if kind == "normal" and b < 0:
        raise ScenarioError(f"{key}.normal: the standard deviation must be >= 0, got {b}")
    if "seed" not in spec:
        raise ScenarioError(f"{key}.seed: missing (a draw needs its seed, so that the file says what runs)")
    seed = count(f"{key}.seed", spec["seed"], 0)
    m = number(f"{key}.components", spec.get("components", 1), integer=True, positive=True)
    rng = np.random.default_rng(seed)
    size = (n,) if m == 1 else (n, m)
    values = rng.uniform(a, b, size) if kind == "uniform" else rng.normal(a, b, size)
    return values.tolist()


def expand_draws(p: dict, n: int) -> dict:
    """A copy of the ``[plant]`` table ``p`` with every draw replaced by its values."""
    out = dict(p)
    for key in ("x0", "v0"):
        if is_draw(out.get(key)):
            out[key] = draw(f"plant.{key}", out[key], n)
    dyn = out.get("dynamics")
    if isinstance(dyn, dict):
        out["dynamics"] = {k: draw(f"plant.dynamics.{k}", v, n) if is_draw(v) else v for k, v in dyn.items()}
    for section in ("unmatched", "matched"):
        terms = out.get(section)
        if isinstance(terms, list):
            out[section] = [
                {k: draw(f"plant.{section}[{i}].{k}", v, n) if is_draw(v) and k in PER_AGENT[section] else v
                 for k, v in t.items()} if isinstance(t, dict) else t
                for i, t in enumerate(terms)
            ]  # fmt: skip
    return out
