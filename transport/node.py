"""What every networked process shares: its zenoh session, liveliness, readiness, publishers,
a stop flag set by SIGTERM/SIGINT, and the report it leaves at exit.

Start-up handshake, so that no early sample is lost: each process declares its
subscriptions, then its ``alive/<name>`` token; once it has seen the alive tokens of
every process it expects, it declares ``ready/<name>``.  The plant starts ticking only
when every other process is ready: by then each has seen every other's alive token,
which each declared after its subscriptions.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import numpy as np
import zenoh

from . import keys
from .inbox import Inbox
from .messages import Message, encode
from .session import open_session


class Node:
    """``names``: the liveliness names this process answers for (one per hosted follower
    for a controller process, ``plant``, ``recorder``)."""

    def __init__(self, names, run: str, listen=(), connect=(), config_file=None, mode: str = "poll"):
        self.names = [names] if isinstance(names, str) else list(names)
        # this process's lifetime, in every message: 31 random bits (os.urandom, as the secrets
        # module would, without its 9 ms import), plus one
        self.origin = (int.from_bytes(os.urandom(4), "little") & 0x7FFFFFFF) + 1
        self.name, self.run = "+".join(self.names), keys.check_run(run)
        self.stop = threading.Event()
        self.session = open_session(listen, connect, config_file)
        self.inbox = Inbox(self.session, mode)
        # every receiver stamps the sample's arrival in zenoh itself (no Python callback needed)
        self._instrument = zenoh.TimestampInstrumentationBuilder().set_receive(True).build()
        self._pubs: dict[str, zenoh.Publisher] = {}
        # lockstep (callback mode): what publish() encoded, put at the next wait (see publish)
        self._deferred: list[tuple[zenoh.Publisher, bytes]] | None = [] if mode == "callback" else None
        self._seq: dict[str, int] = {}
        self._tokens = []
        self._seen: dict[str, set] = {"alive": set(), "ready": set()}
        self._seen_cond = threading.Condition()
        self._live_subs = []
        self.wake_on_loss: set[str] = set()  # peers whose alive token gone ends a wait in zenoh (Inbox.interrupt)
        for phase in ("alive", "ready"):
            self._live_subs.append(
                self.session.liveliness().declare_subscriber(
                    f"{keys.prefix(run)}/{phase}/*", self._on_token(phase), history=True
                )
            )

    def _on_token(self, phase):
        def on_sample(sample):
            who = str(sample.key_expr).rsplit("/", 1)[-1]
            with self._seen_cond:
                if sample.kind == zenoh.SampleKind.PUT:
                    self._seen[phase].add(who)
                else:
                    self._seen[phase].discard(who)
                self._seen_cond.notify_all()
            if phase == "alive" and sample.kind != zenoh.SampleKind.PUT and who in self.wake_on_loss:
                self.inbox.interrupt()  # a session-local put: nothing comes from that peer now

        return on_sample

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def peer_alive(self, name: str) -> bool:
        """Whether ``name``'s alive token is up now: a set lookup without a lock or a copy
        (zenoh's thread replaces the set's members, never the set), cheap enough for a tick."""
        return name in self._seen["alive"]

    def install_signal_handlers(self) -> None:
        def handler(signum, frame):
            self.stop.set()
            self.inbox.interrupt()  # a wait blocked in zenoh (lockstep) ends now

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)

    def publisher(self, key: str) -> None:
        # BLOCK: zenoh itself drops nothing unseen.  Not express: an express put writes to
        # the socket in the caller's thread (31 us here); a queued one costs 1-2 us.  Not
        # express in lockstep either, where every hop is on the critical path: there a
        # process sends a burst a tick (the plant five states to each controller), which
        # zenoh batches into one write per link when queued; express (one write per
        # message per link, each waking the receiver) measured 15-20 % fewer ticks/s.
        self._pubs[key] = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        self._seq[key] = 0

    def publish(
        self, key: str, kind: str, agent: int, tick: int, t: float, arrays: dict, scalars: dict | None = None
    ) -> int:
        """Publish one message on ``key``; returns its publish stamp (wall-clock ns).

        Lockstep (callback mode): the message is encoded now and put at the process's next
        :meth:`wait_until` (or :meth:`flush`, :meth:`write_report`, :meth:`close`), with
        the others of its tick.  A tick's puts then follow each other within microseconds
        and zenoh sends them in one batch per link, where spread over the tick's work
        (the plant's five states over 140 us) they went in several, each waking every
        receiver's threads; and no put wakes zenoh's sending thread in the middle of the
        work.  The stamp stays the time of this call, so the wait until the put counts
        as network time."""
        seq = self._seq[key]
        self._seq[key] = seq + 1
        stamp = time.time_ns()
        payload = encode(Message(kind, agent, seq, tick, t, stamp, arrays, scalars or {}, self.origin))
        if self._deferred is not None:
            self._deferred.append((self._pubs[key], payload))
        else:
            self._pubs[key].put(payload, timestamp_instrumentation=self._instrument)
        return stamp

    def defer_puts(self) -> None:
        """From now on :meth:`publish` encodes and queues; :meth:`flush` puts (real-time loops
        call it once their tick's messages are all published).  Lockstep always defers.

        Measured at 500 Hz, paper scenario, two runs each way: the worst process's misses
        went from 28-31 % to 23 %, the plant's from 22-25 % to 18 %, the work per tick p50
        down 50-200 us: a tick's puts back to back wake zenoh's sending thread once."""
        if self._deferred is None:
            self._deferred = []

    def flush(self) -> None:
        """Put what :meth:`publish` deferred (lockstep), in the order it was published."""
        if self._deferred:
            deferred, self._deferred = self._deferred, []
            for pub, payload in deferred:
                pub.put(payload, timestamp_instrumentation=self._instrument)

    def _declare(self, phase: str) -> None:
        for name in self.names:
            self._tokens.append(self.session.liveliness().declare_token(f"{keys.prefix(self.run)}/{phase}/{name}"))

    def seen(self, phase: str) -> set:
        with self._seen_cond:
            return set(self._seen[phase])

    def wait_seen(self, phase: str, names, timeout: float) -> bool:
        names = set(names)
        deadline = time.monotonic() + timeout
        with self._seen_cond:
            while not names <= self._seen[phase]:
                left = deadline - time.monotonic()
                if left <= 0 or self.stop.is_set():
                    return False
                self._seen_cond.wait(min(left, 0.05))
        return True

    def handshake(self, others, timeout: float = 60.0) -> bool:
        """alive -> wait for the others' alive -> ready.  False on timeout or stop."""
        self._declare("alive")
        if not self.wait_seen("alive", set(others) - set(self.names), timeout):
            return False
        self._declare("ready")
        return True

    def wait_until(self, predicate, timeout: float = 30.0) -> bool:
        """Wait for ``predicate`` on the inbox; False on timeout or stop.

        Real time: in 50 ms slices, so a stop is seen within 50 ms.  Lockstep (callback
        mode): puts what this process published (:meth:`publish`), then one wait, blocked
        in zenoh on the key missing (:meth:`transport.inbox.Inbox.wait_for`); a stop ends
        it within 50 ms, a SIGTERM/SIGINT within 100 ms (zenoh's blocking receive runs
        Python's signal handlers every 100 ms; the handler then wakes it at once)."""
        if self.inbox.mode == "callback":
            self.flush()
            return self.inbox.wait_for(predicate, timeout, stop=self.stop)
        deadline = time.monotonic() + timeout
        while not self.stop.is_set():
            if self.inbox.wait_for(predicate, 0.05):
                return True
            if time.monotonic() > deadline:
                return False
        return False

    def handshake_failed(self, report_path, extra: dict | None = None) -> int:
        """Report a start-up that timed out (or was stopped), with ``extra`` (e.g. how far
        the start got), and return the exit status 3."""
        report = {"error": "handshake timed out", "seen": sorted(self.seen("alive")), "gave_up_wall": time.time()}
        report.update(extra or {})
        self.write_report(report_path, report)
        return 3

    def write_report(self, path, report: dict) -> None:
        self.flush()
        if path:
            with self.inbox.cond:  # zenoh's threads may still be counting
                counts = {
                    "rejected": dict(self.inbox.rejected),
                    "received": dict(self.inbox.received),
                    "origins": {k: len(v) for k, v in self.inbox.origins.items()},
                }
            report = {"name": self.name, "run": self.run, **counts, **report}
            channels = self.inbox.impaired_channels()
            if channels:  # the delay lines: realised per link, and every event
                report["network"] = {
                    "injected": dict(self.inbox.injected),
                    "links": {ch.name: ch.realised() for ch in channels},
                }
                from .impairment import log_table  # only a run with [network] has delay lines

                np.savez_compressed(str(path).removesuffix(".json") + "-network.npz", **log_table(channels))
            with open(path, "w", encoding="utf-8") as fh:
                json.dump(report, fh, indent=2)

    def close(self) -> None:
        self.flush()
        for tok in self._tokens:
            tok.undeclare()
        for sub in self._live_subs:
            sub.undeclare()
        self.inbox.close()
        for pub in self._pubs.values():
            pub.undeclare()
        self.session.close()
