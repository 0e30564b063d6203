"""Explicit, restorable state for the step objects (STYLE.md point 4).

Every step object lists its array state in ``_arrays``, its scalar state in
``_scalars`` (a private attribute ``_name`` is stored under ``name``) and its nested
step objects in ``_children``; ``snapshot()`` copies all
of it and ``restore()`` puts it back after checking that all of it fits, so a
restarted process can resume and a test can replay.  A snapshot that does not fit
raises :class:`StateError` and leaves the object as it was.
"""

from __future__ import annotations

import numpy as np


class StateError(ValueError):
    """A snapshot that does not fit the object it is restored into."""


class Stateful:
    _arrays: tuple[str, ...] = ()
    _scalars: tuple[str, ...] = ()
    _children: tuple[str, ...] = ()

    def snapshot(self) -> dict:
        snap = {"type": type(self).__name__}
        for name in self._arrays:
            snap[name] = getattr(self, name).copy()
        for name in self._scalars:
            snap[name.lstrip("_")] = getattr(self, name)
        for name in self._children:
            snap[name] = getattr(self, name).snapshot()
        return snap

    def restore(self, snap: dict) -> None:
        plan: list[tuple[object, str, object, bool]] = []
        self._check(snap, plan)  # everything is checked before anything changes
        for obj, name, value, is_array in plan:
            if is_array:
                getattr(obj, name)[...] = value  # in place: other objects may hold views of it
            else:
                setattr(obj, name, value)

    def restore_rows(self, snap: dict, rows) -> None:
        """Put back the agents ``rows`` (a boolean mask or indices over the first axis) of a
        snapshot of this very object, leaving the other agents as they are: a batch in
        which some agents did not step this tick (the impaired virtual network).
        Scalars are left alone."""
        for name in self._arrays:
            getattr(self, name)[rows] = snap[name][rows]
        for name in self._children:
            getattr(self, name).restore_rows(snap[name], rows)

    def _check(self, snap, plan: list) -> None:
        cls = type(self).__name__
        if not isinstance(snap, dict) or snap.get("type") != cls:
            got = snap.get("type") if isinstance(snap, dict) else type(snap).__name__
            raise StateError(f"snapshot of {got!r} cannot be restored into {cls}")
        expected = {"type", *self._arrays, *(name.lstrip("_") for name in self._scalars), *self._children}
        if set(snap) != expected:
            raise StateError(f"{cls} snapshot keys {sorted(map(str, set(snap) ^ expected))} do not match")
        for name in self._arrays:
            current = getattr(self, name)
            try:
                value = np.asarray(snap[name], dtype=float)
            except (TypeError, ValueError):
                raise StateError(f"{cls}.{name}: not an array of numbers") from None
            if value.shape != current.shape:
                raise StateError(f"{cls}.{name}: shape {value.shape}, expected {current.shape}")
            plan.append((self, name, value.copy(), True))
        for name in self._scalars:
            current, value = getattr(self, name), snap[name.lstrip("_")]
            if type(value) is not type(current) or (isinstance(value, int) and value < 0):
                raise StateError(f"{cls}.{name}: {value!r} does not fit {type(current).__name__} {current!r}")
            plan.append((self, name, value, False))
        for name in self._children:
            getattr(self, name)._check(snap[name], plan)
