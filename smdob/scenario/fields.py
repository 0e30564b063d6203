"""Checkers for the values of a scenario table: each returns the checked value or raises
:class:`ScenarioError` whose message starts with the dotted key at fault."""

from __future__ import annotations

import math

import numpy as np


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message names the key."""


def number(key: str, value, *, positive=False, integer=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{key}: expected a number, got {value!r}")
    if integer and not isinstance(value, int):
        raise ScenarioError(f"{key}: expected an integer, got {value!r}")
    if not math.isfinite(value):
        raise ScenarioError(f"{key}: expected a finite number, got {value}")
    if positive and not value > 0:
        raise ScenarioError(f"{key}: must be > 0, got {value}")
    return value


def count(key: str, value, low: int = 1) -> int:
    """An integer ``>= low`` (a count, an index from 1, a seed)."""
    number(key, value, integer=True)
    if value < low:
        raise ScenarioError(f"{key}: must be >= {low}, got {value}")
    return int(value)


def table(key: str, value, allowed: set[str] | None = None) -> dict:
    """``value`` as a table whose keys are all in ``allowed`` (when given)."""
    if not isinstance(value, dict):
        raise ScenarioError(f"{key}: expected a table, got {value!r}")
    if allowed is not None:
        unknown = sorted(set(value) - allowed)
        if unknown:
            where = f"{key}." if key else ""
            raise ScenarioError(f"{where}{unknown[0]}: unknown key (allowed: {', '.join(sorted(allowed))})")
    return value


def matrix(key: str, value, rows: int | None = None, cols: int | None = None) -> np.ndarray:
    if not isinstance(value, list) or not value or not all(isinstance(r, list) for r in value):
        raise ScenarioError(f"{key}: expected a list of rows (a matrix), got {value!r}")
    widths = {len(r) for r in value}
    if len(widths) != 1:
        raise ScenarioError(f"{key}: rows have different lengths {sorted(widths)}")
    for i, r in enumerate(value):
        for j, x in enumerate(r):
            number(f"{key}[{i}][{j}]", x)
    arr = np.array(value, dtype=float)
    if rows is not None and arr.shape[0] != rows or cols is not None and arr.shape[1] != cols:
        raise ScenarioError(f"{key}: expected shape {rows} x {cols}, got {arr.shape[0]} x {arr.shape[1]}")
    return arr


def vector(key: str, value, n: int | None = None) -> np.ndarray:
    if not isinstance(value, list) or not value:
        raise ScenarioError(f"{key}: expected a list of numbers, got {value!r}")
    for i, x in enumerate(value):
        number(f"{key}[{i}]", x)
    if n is not None and len(value) != n:
        raise ScenarioError(f"{key}: expected {n} values (one per follower), got {len(value)}")
    return np.array(value, dtype=float)


def initial_state(key: str, value, n: int) -> np.ndarray:
    """Initial positions or velocities: n numbers (m = 1) or an n x m matrix."""
    if isinstance(value, list) and value and all(isinstance(r, list) for r in value):
        return matrix(key, value, rows=n)
    return vector(key, value, n)[:, None]


def string(key: str, value) -> str:
    if not isinstance(value, str):
        raise ScenarioError(f"{key}: expected a string, got {value!r}")
    return value


def choice(key: str, value, options) -> str:
    """``value``, one of ``options`` (strings), or a one-line error that lists them."""
    if value not in options:
        raise ScenarioError(f"{key}: expected one of {', '.join(options)}, got {value!r}")
    return value
