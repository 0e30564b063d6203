"""A node's subscriptions: the newest few validated messages per key, with arrival times.

Each subscription's callback decodes and validates the payload at once (zenoh's
thread), counts what fails by reason and drops it, drops sequence numbers that do
not advance (duplicates, reordering), and keeps the newest ``keep`` messages with the
monotonic time they arrived.  The node's loop reads them without blocking
(``latest``), or, in lockstep, waits for the one of a given tick (``wait_for``).
"""
from __future__ import annotations

import threading
import time
from collections import Counter, deque

from .messages import DecodeError, decode


class Inbox:
    def __init__(self, session, keep: int = 8):
        self._session = session
        self._keep = keep
        self.cond = threading.Condition(threading.RLock())
        self.rejected: Counter = Counter()
        self.received: Counter = Counter()
        self._slots: dict[str, deque] = {}
        self._subs = []

    @property
    def keys(self) -> list[str]:
        return list(self._slots)

    def subscribe(self, key: str, kind: str, agent: int, shapes: dict | None = None) -> None:
        if key in self._slots:
            raise ValueError(f"already subscribed to {key}")
        slot: deque = deque(maxlen=self._keep)
        self._slots[key] = slot
        cond, rejected, received = self.cond, self.rejected, self.received

        def on_sample(sample):
            arrival = time.monotonic_ns()
            try:
                msg = decode(sample.payload.to_bytes(), kind=kind, agent=agent, shapes=shapes)
            except DecodeError as exc:
                with cond:
                    rejected[exc.reason] += 1
                return
            except Exception:                    # never let a payload kill zenoh's thread
                with cond:
                    rejected["internal"] += 1
                return
            with cond:
                if slot and msg.seq <= slot[-1][0].seq:
                    rejected["seq_not_advancing"] += 1
                    return
                slot.append((msg, arrival))
                received[key] += 1
                cond.notify_all()

        self._subs.append(self._session.declare_subscriber(key, on_sample))

    def latest(self, key: str):
        """``(message, arrival_ns)`` of the newest message on ``key``, or None."""
        with self.cond:
            slot = self._slots[key]
            return slot[-1] if slot else None

    def find(self, key: str, tick: int, field: str | None = None):
        """``(message, arrival_ns)`` of the newest kept message on ``key`` whose tick (or
        integer scalar ``field``) equals ``tick``, or None.  Holds ``cond`` itself (re-entrant
        use inside ``wait_for`` predicates is fine: the condition's lock is an RLock)."""
        with self.cond:
            for item in reversed(self._slots[key]):
                have = item[0].tick if field is None else int(item[0].scalars[field])
                if have == tick:
                    return item
                if have < tick:
                    return None
        return None

    def wait_for(self, predicate, timeout: float) -> bool:
        with self.cond:
            return self.cond.wait_for(predicate, timeout)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._subs.clear()
