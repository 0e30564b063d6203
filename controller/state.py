"""Explicit, restorable state for the step objects (STYLE.md point 4).

Every step object lists its array state in ``_arrays``, its scalar state in
``_scalars`` and its nested step objects in ``_children``; ``snapshot()`` copies all
of it and ``restore()`` puts it back after checking that it fits, so a restarted
process can resume and a test can replay.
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
            snap[name] = getattr(self, name)
        for name in self._children:
            snap[name] = getattr(self, name).snapshot()
        return snap

    def restore(self, snap: dict) -> None:
        if not isinstance(snap, dict) or snap.get("type") != type(self).__name__:
            got = snap.get("type") if isinstance(snap, dict) else type(snap).__name__
            raise StateError(f"snapshot of {got!r} cannot be restored into {type(self).__name__}")
        expected = {"type", *self._arrays, *self._scalars, *self._children}
        if set(snap) != expected:
            raise StateError(f"{type(self).__name__} snapshot keys {sorted(set(snap) ^ expected)} do not match")
        for name in self._arrays:
            current = getattr(self, name)
            value = np.asarray(snap[name], dtype=float)
            if value.shape != current.shape:
                raise StateError(f"{type(self).__name__}.{name}: shape {value.shape}, expected {current.shape}")
            current[...] = value  # in place: other objects may hold views of it
        for name in self._scalars:
            setattr(self, name, snap[name])
        for name in self._children:
            getattr(self, name).restore(snap[name])
