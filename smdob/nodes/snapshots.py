"""Snapshots a process saves while it runs, so that a restarted one resumes from them.

The plant saves its agents' physical state (:mod:`smdob.nodes.plant`); a controller
process saves its step objects (:func:`controller_snapshot`): the protocol's observers and
auxiliary states, the leader-velocity estimate, the last measurement and command, and the
tick.  Both are written every 0.1 s of run, atomically (a temporary file renamed over the
last one), by a thread of their own (:class:`SnapshotWriter`).

A controller snapshot names the run, the followers and the scenario (a digest of its
text) it was taken from; :func:`load_controller_snapshot` refuses any other in one line
(:class:`SnapshotError`), before anything is restored.
"""

from __future__ import annotations

import json
import os
import pathlib
import sys
import threading

import msgpack
import numpy as np

# The interpreter's own sha256, as random takes its sha512: hashlib loads OpenSSL on import,
# 2.5 ms of a restarted controller's start (python -X importtime).  Python 3.12 names the
# module _sha2; any other build has hashlib's.
try:
    from _sha256 import sha256
except ImportError:  # pragma: no cover
    try:
        from _sha2 import sha256
    except ImportError:
        from hashlib import sha256

FORMAT = "smdob-controller-snapshot"
VERSION = 1


class SnapshotError(ValueError):
    """A snapshot that is not this process's to resume from (another run, follower or
    scenario), or not a snapshot at all."""


def write_atomically(path: pathlib.Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


class SnapshotWriter:
    """Writes the newest snapshot in a thread of its own: the file write and rename cost
    about 0.45 ms on these disks, ten times a second, which in the loop was a late tick
    each time at 1 kHz.  The loop only packs the bytes (a few us); a snapshot not yet
    written when the next comes is replaced by it.  :meth:`close` writes what is pending."""

    def __init__(self, path):
        self.path = pathlib.Path(path)
        self._pending: bytes | None = None
        self._cond = threading.Condition()
        self._closed = False
        self.failed = False
        self._thread = threading.Thread(target=self._run, name="snapshot-writer", daemon=True)
        self._thread.start()

    def put(self, data: bytes) -> None:
        with self._cond:
            self._pending = data
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._closed:
                    self._cond.wait()
                data, self._pending = self._pending, None
                closed = self._closed
            if data is not None:
                try:
                    write_atomically(self.path, data)
                except OSError as exc:  # said once, in one line; the run goes on without snapshots
                    if not self.failed:
                        print(f"smdob: snapshot {self.path}: {exc}; no more snapshots", file=sys.stderr, flush=True)
                    self.failed = True
            if closed and data is None:
                return

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join()


def scenario_digest(raw: dict) -> str:
    """A short digest of a scenario's text (its ``raw`` table, keys sorted): two processes
    run the same scenario exactly when their digests agree."""
    text = json.dumps(raw, sort_keys=True, separators=(",", ":"), default=str)
    return sha256(text.encode("utf-8")).hexdigest()[:16]


def _encode(obj):
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj, dtype=np.float64)
        return {"__nd__": [list(a.shape), a.tobytes()]}
    raise TypeError(f"cannot store {type(obj).__name__} in a snapshot")


def _decode(obj):
    if "__nd__" in obj:
        shape, data = obj["__nd__"]
        return np.frombuffer(data, dtype=np.float64).reshape(shape).copy()
    return obj


def controller_snapshot(run: str, agents: list[int], digest: str, tick: int, state: dict) -> bytes:
    """The bytes of a controller snapshot: who took it (``run``, ``agents`` numbered from 1,
    the scenario ``digest``), the plant tick of the last measurement stepped on, and the
    step objects' ``state`` (nested dicts of arrays and scalars, as ``Stateful.snapshot``)."""
    head = {"format": FORMAT, "version": VERSION, "run": run, "agents": agents, "scenario": digest, "tick": tick}
    return msgpack.packb({**head, "state": state}, default=_encode, use_bin_type=True)


def load_controller_snapshot(path, run: str, agents: list[int], digest: str) -> dict:
    """The snapshot at ``path``, checked to be this run's, these followers' and this
    scenario's; :class:`SnapshotError` (one line) otherwise."""
    try:
        snap = msgpack.unpackb(pathlib.Path(path).read_bytes(), object_hook=_decode, raw=False)
    except (
        OSError,
        ValueError,
        TypeError,
        KeyError,
        msgpack.ExtraData,
        msgpack.FormatError,
        msgpack.StackError,
    ) as exc:
        raise SnapshotError(f"--resume {path}: not a controller snapshot ({exc})") from None
    if not isinstance(snap, dict) or snap.get("format") != FORMAT or "state" not in snap:
        raise SnapshotError(f"--resume {path}: not a controller snapshot")
    if snap.get("version") != VERSION:
        version = snap.get("version")
        raise SnapshotError(f"--resume {path}: snapshot version {version!r}, this controller reads {VERSION}")
    theirs = (snap.get("run"), snap.get("agents"), snap.get("scenario"))
    if theirs != (run, agents, digest):
        ours = (run, agents, digest)
        names = ("run", "followers", "scenario")
        diff = "; ".join(f"{n} {t!r} (this process: {o!r})" for n, t, o in zip(names, theirs, ours) if t != o)
        raise SnapshotError(f"--resume {path}: a snapshot of another process, refused: {diff}")
    return snap
