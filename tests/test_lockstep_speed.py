"""The lockstep inbox (callback mode) and the node's deferred puts, over real zenoh sessions.

In lockstep the loop blocks in zenoh on the key it misses (no Python in zenoh's threads),
and a node puts a tick's messages together at its next wait; these tests pin what the
loops rely on: a wait ends when the missing message comes, on its timeout, on a stop, or
on SIGTERM; wake-ups are not counted as rejected messages; nothing published is lost.
"""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

from transport import keys
from transport.node import Node
from transport.session import free_port

pytestmark = pytest.mark.realtime  # run alone (pyproject.toml markers)
RUN = "lockstep-speed"
SHAPES = {"x": (1,), "v": (1,)}


@pytest.fixture
def pair():
    """A lockstep node (callback mode) subscribed to two state keys, and a real-time
    publisher connected to it; both see each other before the test starts."""
    port = free_port()
    waiter = Node("controller-1", RUN, listen=[f"tcp/127.0.0.1:{port}"], mode="callback")
    sender = Node("plant", RUN, connect=[f"tcp/127.0.0.1:{port}"], mode="poll")
    k1, k2 = keys.state(RUN, 1), keys.state(RUN, 2)
    for key, agent in ((k1, 1), (k2, 2)):
        waiter.inbox.subscribe(key, "state", agent, SHAPES)
        sender.publisher(key)
    other = threading.Thread(target=sender.handshake, args=(["controller-1"], 20))
    other.start()
    assert waiter.handshake(["plant"], 20)
    other.join()
    time.sleep(0.3)  # the subscriptions reach the publisher
    yield waiter, sender, k1, k2
    sender.close()
    waiter.close()


def _send(node: Node, key: str, agent: int, tick: int) -> None:
    node.publish(key, "state", agent, tick, tick / 1000, {"x": np.full(1, tick), "v": np.zeros(1)})


def test_a_wait_ends_when_the_last_missing_message_comes(pair):
    waiter, sender, k1, k2 = pair
    inbox = waiter.inbox

    sent = []

    def later():
        _send(sender, k2, 2, 0)
        time.sleep(0.2)
        sent.append(time.monotonic())
        _send(sender, k1, 1, 0)

    threading.Thread(target=later).start()
    assert waiter.wait_until(lambda: all(inbox.find(k, 0) for k in (k1, k2)), timeout=10)
    assert sent and 0 < time.monotonic() - sent[0] < 5  # woken by the last one, not before
    assert inbox.find(k1, 0)[0].arrays["x"][0] == 0 and dict(inbox.received) == {k1: 1, k2: 1}
    assert not inbox.rejected


def test_every_message_of_a_burst_is_kept_in_order(pair):
    waiter, sender, k1, _ = pair
    for tick in range(50):
        _send(sender, k1, 1, tick)
    assert waiter.wait_until(lambda: waiter.inbox.find(k1, 49), timeout=10)
    assert waiter.inbox.received[k1] == 50 and not waiter.inbox.rejected
    assert [waiter.inbox.find(k1, t)[0].tick for t in range(42, 50)] == list(range(42, 50))  # keep = 8


def test_a_wait_times_out(pair):
    waiter, _, k1, _ = pair
    t0 = time.monotonic()
    assert not waiter.wait_until(lambda: waiter.inbox.find(k1, 0), timeout=0.3)
    assert 0.25 < time.monotonic() - t0 < 2


def test_a_stop_ends_a_blocked_wait_and_the_wake_up_is_no_message(pair):
    waiter, sender, k1, _ = pair
    threading.Timer(0.2, waiter.stop.set).start()
    t0 = time.monotonic()
    assert not waiter.wait_until(lambda: waiter.inbox.find(k1, 0), timeout=30)
    assert time.monotonic() - t0 < 2
    waiter.stop.clear()
    _send(sender, k1, 1, 0)  # after the wake-up sample: still taken, nothing rejected
    assert waiter.wait_until(lambda: waiter.inbox.find(k1, 0), timeout=10)
    assert waiter.inbox.received[k1] == 1 and not waiter.inbox.rejected


def test_sigterm_ends_a_blocked_wait(pair):
    waiter, _, k1, _ = pair
    old = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    waiter.install_signal_handlers()
    try:
        threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM)).start()
        t0 = time.monotonic()
        assert not waiter.wait_until(lambda: waiter.inbox.find(k1, 0), timeout=30)
        assert waiter.stop.is_set() and time.monotonic() - t0 < 2
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def test_a_predicate_without_finds_still_works(pair):
    waiter, _, _, _ = pair
    flag = threading.Event()
    threading.Timer(0.1, flag.set).start()
    assert waiter.wait_until(flag.is_set, timeout=5)


def test_lockstep_puts_wait_for_the_next_wait(pair):
    """A lockstep node's publish() is put at its next wait (or flush), not before."""
    waiter, sender, k1, k2 = pair
    sender.inbox.subscribe(keys.cmd(RUN, 1), "cmd", 1, {"vr": (1,)})
    waiter.publisher(keys.cmd(RUN, 1))
    time.sleep(0.3)
    waiter.publish(keys.cmd(RUN, 1), "cmd", 1, 0, 0.0, {"vr": np.ones(1)}, {"state_tick": 0, "state_stamp_ns": 0})
    time.sleep(0.3)
    sender.inbox.poll()
    assert sender.inbox.latest(keys.cmd(RUN, 1)) is None  # deferred
    _send(sender, k1, 1, 0)
    assert waiter.wait_until(lambda: waiter.inbox.find(k1, 0), timeout=10)  # puts it first
    deadline = time.monotonic() + 5
    while sender.inbox.latest(keys.cmd(RUN, 1)) is None and time.monotonic() < deadline:
        time.sleep(0.01)
        sender.inbox.poll()
    assert sender.inbox.latest(keys.cmd(RUN, 1))[0].arrays["vr"][0] == 1.0
