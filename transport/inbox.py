"""A node's subscriptions: the newest validated messages per key, with arrival times.

Two ways to receive, the same reads:

- ``poll`` (real time): each subscription is a zenoh ``RingChannel(1)``; the node's
  loop calls :meth:`Inbox.poll` once a tick, which takes the newest sample of each key
  without blocking and decodes it.  No Python runs in zenoh's threads, which is what
  keeps six processes at 1 kHz on two cores.  The arrival time is the RECEIVE stamp
  zenoh records on the sample (publishers ask for it), so network time and waiting
  time stay apart.
- ``callback`` (lockstep): each sample is decoded in zenoh's thread on arrival and the
  newest ``keep`` per key are kept, so the loop can wait for the one of a given tick.

Either way a payload that fails validation is counted by reason and dropped, and a
sequence number that does not advance (a duplicate, a reordering) is dropped too,
unless the message comes from a new lifetime of its sender (``origin``): then the
sender restarted and its sequence starts over.

Impairment (issue 4, poll mode): a key given a :class:`transport.impairment.Channel`
with :meth:`Inbox.impair` is read through a FIFO (zenoh's FIFO handler blocks instead
of dropping, so no sample is lost unseen), and every valid message passes the channel:
it is lost, or held in a delay line until the wall-clock time the channel gives (its
zenoh arrival plus the drawn delay), and then taken as if it had just arrived.
All times are wall-clock nanoseconds (``time.time_ns``), the clock zenoh's stamps use.
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from collections import Counter, deque

import zenoh

from .messages import DecodeError, decode


def arrival_ns(sample) -> int:
    """The RECEIVE stamp zenoh put on ``sample`` (ns since the epoch; publishers ask for one),
    or now when it has none."""
    stack = sample.timestamp_stack
    if stack is not None:
        for rec in stack.records:
            if rec.point == zenoh.InterceptionPoint.RECEIVE:
                return rec.timestamp().get_time_as_ntp64().as_nanos()
    return time.time_ns()


class Inbox:
    def __init__(self, session, mode: str = "poll", keep: int = 8):
        if mode not in ("poll", "callback"):
            raise ValueError(f"mode: 'poll' or 'callback', got {mode!r}")
        self._session, self.mode, self._keep = session, mode, keep
        self.cond = threading.Condition(threading.RLock())
        self.rejected: Counter = Counter()
        self.received: Counter = Counter()
        self._slots: dict[str, deque] = {}
        self._specs: dict[str, tuple] = {}
        self._subs: dict[str, object] = {}
        self._waiting = None  # the predicate a wait_for is blocked on, if any
        self._impair: dict[str, object] = {}
        self._line: list = []  # the delay line: (release_s, order, key, message)
        self._order = itertools.count()
        self.injected: Counter = Counter()
        self.origins: dict[str, set] = {}  # per key, the sender lifetimes whose messages were taken

    def impair(self, key: str, channel) -> None:
        """Pass ``key``'s messages through ``channel`` (before subscribing; poll mode only)."""
        if self.mode != "poll":
            raise ValueError("impairment needs poll mode (lockstep waits for every message)")
        if key in self._slots:
            raise ValueError(f"impair {key} before subscribing to it")
        self._impair[key] = channel

    def impaired_channels(self) -> list:
        """The channels of the impaired keys (see :meth:`impair`), in the order they were given."""
        return list(self._impair.values())

    @property
    def keys(self) -> list[str]:
        return list(self._slots)

    def subscribe(self, key: str, kind: str, agent: int, shapes: dict | None = None) -> None:
        if key in self._slots:
            raise ValueError(f"already subscribed to {key}")
        self._slots[key] = deque(maxlen=self._keep)
        self._specs[key] = (kind, agent, shapes)
        if self.mode == "poll" and key in self._impair:
            self._subs[key] = self._session.declare_subscriber(key, zenoh.handlers.FifoChannel(4096))
        elif self.mode == "poll":
            self._subs[key] = self._session.declare_subscriber(key, zenoh.handlers.RingChannel(1))
        else:

            def on_sample(sample, key=key):
                self._accept(key, sample.payload.to_bytes(), arrival_ns(sample))

            self._subs[key] = self._session.declare_subscriber(key, on_sample)

    def _decode(self, key: str, payload: bytes):
        kind, agent, shapes = self._specs[key]
        try:
            return decode(payload, kind=kind, agent=agent, shapes=shapes)
        except DecodeError as exc:
            with self.cond:
                self.rejected[exc.reason] += 1
        except Exception:  # never let a payload kill the loop or zenoh's thread
            with self.cond:
                self.rejected["internal"] += 1
        return None

    def _accept(self, key: str, payload: bytes, arrival: int) -> bool:
        msg = self._decode(key, payload)
        return msg is not None and self._store(key, msg, arrival)

    def _store(self, key: str, msg, arrival: int) -> bool:
        with self.cond:
            slot = self._slots[key]
            if slot and msg.origin == slot[-1][0].origin and msg.seq <= slot[-1][0].seq:
                self.rejected["seq_not_advancing"] += 1
                return False
            if slot and msg.origin != slot[-1][0].origin:
                slot.clear()  # the sender restarted: its sequence starts over
            slot.append((msg, arrival))
            self.received[key] += 1
            self.origins.setdefault(key, set()).add(msg.origin)
            # wake the waiting loop only when what it waits for is complete: one wake-up a
            # tick instead of one a message (lockstep)
            if self._waiting is not None and self._waiting():
                self.cond.notify_all()
        return True

    def poll(self) -> int:
        """Take the newest sample of every key (poll mode); returns how many were accepted."""
        accepted = 0
        for key, sub in self._subs.items():
            channel = self._impair.get(key)
            if channel is None:
                sample = sub.try_recv()
                if sample is not None:
                    accepted += self._accept(key, sample.payload.to_bytes(), arrival_ns(sample))
                continue
            while (sample := sub.try_recv()) is not None:  # every sample through the channel
                msg = self._decode(key, sample.payload.to_bytes())
                if msg is None:
                    continue
                copies = channel.send(arrival_ns(sample) / 1e9, msg.seq)
                self.injected["lost" if not copies else "delayed"] += 1
                self.injected["duplicated"] += len(copies) > 1
                for release in copies:
                    heapq.heappush(self._line, (release, next(self._order), key, msg))
        now = time.time_ns() / 1e9
        while self._line and self._line[0][0] <= now:
            release, _, key, msg = heapq.heappop(self._line)
            accepted += self._store(key, msg, int(release * 1e9))
        return accepted

    def latest(self, key: str):
        """``(message, arrival_ns)`` of the newest message on ``key``, or None."""
        with self.cond:
            slot = self._slots[key]
            return slot[-1] if slot else None

    def find(self, key: str, tick: int, field: str | None = None):
        """``(message, arrival_ns)`` of the newest kept message on ``key`` whose tick (or
        integer scalar ``field``) equals ``tick``, or None."""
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
            self._waiting = predicate
            try:
                return self.cond.wait_for(predicate, timeout)
            finally:
                self._waiting = None

    def close(self) -> None:
        for sub in self._subs.values():
            sub.undeclare()
        self._subs.clear()
