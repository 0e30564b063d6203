"""A node's subscriptions: the newest validated messages per key, with arrival times.

Two ways to receive, the same reads:

- ``poll`` (real time): each subscription is a zenoh ``RingChannel(1)``; the node's
  loop calls :meth:`Inbox.poll` once a tick, which takes the newest sample of each key
  without blocking and decodes it.  No Python runs in zenoh's threads, which is what
  keeps six processes at 1 kHz on two cores.  The arrival time is the RECEIVE stamp
  zenoh records on the sample (publishers ask for it), so network time and waiting
  time stay apart.  A loop the samples clock blocks in zenoh on one key instead
  (:meth:`Inbox.wait_sample`), woken by its sample, and then polls the rest.
- ``callback`` (lockstep): the loop waits for the message of a given tick
  (:meth:`Inbox.wait_for`) and the newest ``keep`` per key are kept.  Each subscription
  is a zenoh ``RingChannel``; the loop drains it without blocking whenever it looks at a
  key (:meth:`Inbox.find`, :meth:`Inbox.latest`), and while the message it waits for has
  not come it blocks in zenoh on the channel of the key it misses, so a sample wakes it
  straight from zenoh's receiving thread.  No Python runs in zenoh's threads here either:
  a Python callback runs in a thread of its own per subscription, which must be woken
  and take the GIL for every sample, and in lockstep every sample is on the critical
  path (measured on the paper run: without those threads, 15-20 % more ticks/s).  The
  channel holds ``RING`` samples a key (a lockstep loop reads every key each tick, so a
  few at most).  A stop or a timeout ends a blocked wait by a session-local wake-up
  sample (:meth:`Inbox.interrupt`, and a watchdog thread that looks every 50 ms).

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
import math
import threading
import time
from collections import Counter, deque

import zenoh

from .messages import DecodeError, decode

RING = 256  # callback mode: samples a key's channel holds before the oldest is dropped
WATCH_S = 0.05  # callback mode: how often a blocked wait's stop and deadline are checked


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
        # callback mode: the key the last empty find looked for, the wait blocked in zenoh
        # ((key, deadline, stop) or None), the one already woken, the wake-up sample's mark
        self._missed: str | None = None
        self._blocked = None
        self._woken = None
        self._wake_mark = b"wake-%d" % id(self)
        self._watchdog: threading.Thread | None = None
        self._closed = False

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
    def impaired_keys(self) -> set[str]:
        """The keys read through a channel (:meth:`impair`)."""
        return set(self._impair)

    @property
    def keys(self) -> list[str]:
        return list(self._slots)

    def subscribe(
        self,
        key: str,
        kind: str,
        agent: int,
        shapes: dict | None = None,
        agents: tuple[int, ...] | None = None,
        needs: tuple[str, ...] = (),
    ) -> None:
        """``agents``: the followers a block on ``key`` must list; ``needs``: the optional
        arrays its messages must hold (:func:`transport.messages.decode`)."""
        if key in self._slots:
            raise ValueError(f"already subscribed to {key}")
        self._slots[key] = deque(maxlen=self._keep)
        self._specs[key] = (kind, agent, shapes, agents, needs)
        if self.mode == "poll" and key in self._impair:
            self._subs[key] = self._session.declare_subscriber(key, zenoh.handlers.FifoChannel(4096))
        elif self.mode == "poll":
            self._subs[key] = self._session.declare_subscriber(key, zenoh.handlers.RingChannel(1))
        else:
            self._subs[key] = self._session.declare_subscriber(key, zenoh.handlers.RingChannel(RING))

    def _decode(self, key: str, payload: bytes):
        kind, agent, shapes, agents, needs = self._specs[key]
        try:
            return decode(payload, kind=kind, agent=agent, shapes=shapes, agents=agents, needs=needs)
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
        """Take the newest sample of every key (poll mode), or every sample that has come
        (callback mode); returns how many were accepted."""
        if self.mode == "callback":
            return sum(self._drain(key) for key in self._subs)
        accepted = 0
        for key, sub in self._subs.items():
            channel = self._impair.get(key)
            if channel is None:
                sample = sub.try_recv()
                if sample is not None:
                    accepted += self._take(key, sample)  # (a wake-up sample of wait_sample is no message)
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
        if self.mode == "callback":
            self._drain(key)
        with self.cond:
            slot = self._slots[key]
            return slot[-1] if slot else None

    def find(self, key: str, tick: int, field: str | None = None):
        """``(message, arrival_ns)`` of the newest kept message on ``key`` whose tick (or
        integer scalar ``field``) equals ``tick``, or None."""
        if self.mode == "callback":
            self._drain(key)
        with self.cond:
            for item in reversed(self._slots[key]):
                have = item[0].tick if field is None else int(item[0].scalars[field])
                if have == tick:
                    return item
                if have < tick:
                    break
        self._missed = key
        return None

    def wait_for(self, predicate, timeout: float, stop: threading.Event | None = None) -> bool:
        """Wait until ``predicate()`` holds; False on timeout or when ``stop`` is set.

        Callback mode: ``predicate`` is meant to be a conjunction of :meth:`find` calls
        (``all(inbox.find(key, k) for key in keys)``).  While it is false the wait blocks
        on the key of the find that came up empty last; any other predicate is polled
        every 0.5 ms.  Each sample is taken as it comes, so a predicate is evaluated once
        per arrival on a key it misses, never in zenoh's threads."""
        if self.mode == "callback":
            return self._pull_wait(predicate, timeout, stop)
        with self.cond:
            self._waiting = predicate
            try:
                return self.cond.wait_for(predicate, timeout)
            finally:
                self._waiting = None

    def wait_sample(self, key: str, timeout: float | None, stop: threading.Event | None = None) -> bool:
        """Poll mode: block in zenoh until a sample comes on ``key``, and take it (as
        :meth:`poll` would); True when it was accepted.  A sample that came since the last
        look is taken at once.  The wait ends, False, on :meth:`interrupt` (a stop, a peer
        gone), and within 2 ``WATCH_S`` after ``timeout`` (None: none) or ``stop``.  Both end
        it with a session-local wake-up sample, which on a ``RingChannel(1)`` would displace a
        real one that came in the same microseconds: a real-time loop therefore waits with
        no timeout, and is interrupted only when nothing more comes (a stop, the sender's
        liveliness token gone).  Not for an impaired key, whose samples pass a delay line."""
        if self.mode != "poll" or key in self._impair:
            raise ValueError(f"wait_sample: {key} is not a plain poll-mode subscription")
        return self._block_on(key, math.inf if timeout is None else time.monotonic() + timeout, stop)

    def _drain(self, key: str) -> int:
        """Take every sample that has come on ``key`` (callback mode); how many were accepted."""
        sub, accepted = self._subs[key], 0
        while (sample := sub.try_recv()) is not None:
            accepted += self._take(key, sample)
        return accepted

    def _take(self, key: str, sample) -> bool:
        payload = sample.payload.to_bytes()
        if not payload and self._is_wake(sample):
            return False
        return self._accept(key, payload, arrival_ns(sample))

    def _is_wake(self, sample) -> bool:
        attachment = sample.attachment
        return attachment is not None and attachment.to_bytes() == self._wake_mark

    def _pull_wait(self, predicate, timeout: float, stop) -> bool:
        deadline = time.monotonic() + timeout
        while stop is None or not stop.is_set():
            self._missed = None
            if predicate():
                return True
            if time.monotonic() >= deadline:
                return False
            key = self._missed
            if key is None:  # not a conjunction of finds: look at everything, now and then
                self.poll()
                if predicate():
                    return True
                time.sleep(min(0.0005, max(0.0, deadline - time.monotonic())))
                continue
            self._block_on(key, deadline, stop)
        return False

    def _block_on(self, key: str, deadline: float, stop) -> bool:
        """Block in zenoh until a sample comes on ``key`` (or a wake-up sample), and take it;
        whether a message was accepted."""
        if self._watchdog is None:
            self._watchdog = threading.Thread(target=self._watch, name="inbox-watchdog", daemon=True)
            self._watchdog.start()
        blocked = (key, deadline, stop)
        self._blocked = blocked
        try:
            if stop is not None and stop.is_set():  # set after the caller looked: do not block
                return False
            sample = self._subs[key].recv()
        finally:
            self._blocked = None
        return self._take(key, sample)

    def interrupt(self) -> None:
        """End a wait blocked in zenoh now (a stop; safe to call from a signal handler)."""
        blocked = self._blocked
        if blocked is not None:
            self._wake(blocked)

    def _wake(self, blocked) -> None:
        if blocked is self._woken:
            return  # one wake-up sample per blocked wait
        self._woken = blocked
        try:
            self._session.put(
                blocked[0], b"", attachment=self._wake_mark, allowed_destination=zenoh.Locality.SESSION_LOCAL
            )
        except Exception:  # the session is closing
            pass

    def _watch(self) -> None:
        """Every 50 ms: wake a blocked wait whose stop is set or whose deadline has passed."""
        while not self._closed:
            time.sleep(WATCH_S)
            blocked = self._blocked
            if blocked is None:
                continue
            _, deadline, stop = blocked
            if (stop is not None and stop.is_set()) or time.monotonic() >= deadline:
                self._wake(blocked)

    def close(self) -> None:
        self._closed = True
        for sub in self._subs.values():
            sub.undeclare()
        self._subs.clear()
