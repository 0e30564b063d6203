"""A network in virtual time: what zenoh and the delay lines do, tick by tick, for tests
and for the message-by-message reference path of the virtual network.

Every receiving edge is one :class:`transport.impairment.Channel`.  A message sent at time
t on a key goes to every edge of that key; it becomes usable at the first tick at or
after its arrival (and never before the tick it is for), and a receiver keeps the
newest sequence number it has, as :class:`transport.inbox.Inbox` does.
"""

from __future__ import annotations

import heapq
import itertools
import math

import numpy as np

from .impairment import Channel
from .messages import Message


class VirtualEdge:
    """One receiving edge: messages in flight, and the newest one delivered."""

    _order = itertools.count()

    def __init__(self, channel: Channel, rate_hz: float):
        self.channel, self.rate_hz = channel, rate_hz
        self.inflight: list = []
        self.latest: Message | None = None
        self.arrival: float | None = None

    def send(self, msg: Message, t: float) -> None:
        for arrives in self.channel.send(t, msg.seq):
            usable = max(math.ceil(arrives * self.rate_hz - 1e-9), msg.tick)  # not before the tick it is for
            heapq.heappush(self.inflight, (usable, msg.seq, arrives, next(self._order), msg))

    def deliver(self, k: int) -> None:
        while self.inflight and self.inflight[0][0] <= k:
            _, seq, arrives, _, msg = heapq.heappop(self.inflight)
            if self.latest is None or seq > self.latest.seq:
                self.latest, self.arrival = msg, arrives


class VirtualNetwork:
    """Keys to receiving edges; the ``publish`` of :class:`transport.node.Node`, in virtual time.

    ``edges``: ``(receiver, key, channel)`` for every receiving edge; ``t`` is the send time
    of what is published next (set by the caller each tick)."""

    def __init__(self, rate_hz: float, edges):
        self.rate_hz = rate_hz
        self._edges: dict[str, list[VirtualEdge]] = {}
        self._by_receiver: dict[tuple[str, str], VirtualEdge] = {}
        self._seq: dict[str, int] = {}
        self.t = 0.0
        for receiver, key, channel in edges:
            edge = VirtualEdge(channel, rate_hz)
            self._edges.setdefault(key, []).append(edge)
            self._by_receiver[(receiver, key)] = edge

    def publish(self, key, kind, agent, tick, t, arrays, scalars=None) -> int:
        seq = self._seq.get(key, 0)
        self._seq[key] = seq + 1
        msg = Message(
            kind,
            agent,
            seq,
            tick,
            t,
            int(round(self.t * 1e9)),
            {k: np.array(v, dtype=float, copy=True) for k, v in arrays.items()},
            dict(scalars or {}),
        )
        for edge in self._edges.get(key, ()):
            edge.send(msg, self.t)
        return msg.stamp_ns

    def deliver(self, k: int) -> None:
        for edges in self._edges.values():
            for edge in edges:
                edge.deliver(k)

    def edge(self, receiver: str, key: str) -> VirtualEdge | None:
        return self._by_receiver.get((receiver, key))

    def latest(self, receiver: str, key: str) -> Message | None:
        edge = self.edge(receiver, key)
        return edge.latest if edge is not None else None
