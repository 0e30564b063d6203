"""A real-time controller clocked by the plant's samples (``controller.clock = "measurement"``),
in process, over a real zenoh session: the test is the plant.  It puts the states and the
neighbours' estimates of one tick, waits for the command computed from them, and goes on
with the next; some ticks it never sends.  The controller must answer each tick that came,
with that tick, step exactly the plant's periods (the missed ones too), never step twice on
one measurement, and count a long silence as idle."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import zenoh

from smdob.follower import Follower
from smdob.nodes.controller import run_controllers
from smdob.scenario import load
from transport.messages import Message, decode, encode
from transport.node import Node

AGENT = 1  # follower 2 of the paper's graph: two in-neighbours, estimated leader velocity
ORIGIN = 12345


def _plant_side(node: Node, f: Follower, k: int, seq: int, rng) -> None:
    """Tick k's samples of follower f's row, stamped now, as they come in a run: the
    neighbours' estimates (sent after their step k - 1), then the plant's states, the leader's
    first (``seq``: the plant's count of its ticks sent)."""
    now, t = time.time_ns(), k / 200.0
    for j, key in f.est_keys.items():
        msg = Message("leader_estimate", j + 1, seq, k, t, now, {"w": rng.normal(size=1) * 0.1}, {}, ORIGIN)
        node.session.put(key, encode(msg))
    for key in sorted(f.state_keys(), key=lambda key: -1 if key == f.leader_key else int(key.split("/")[-2])):
        if key == f.leader_key:
            msg = Message("leader", 0, seq, k, t, now, {"x0": rng.normal(size=1), "v0": rng.normal(size=1)}, {}, ORIGIN)
        else:
            agent = int(key.split("/")[-2])
            arrays = {"x": rng.normal(size=1) * 0.1, "v": rng.normal(size=1) * 0.1}
            msg = Message("state", agent, seq, k, t, now, arrays, {}, ORIGIN)
        node.session.put(key, encode(msg))


def test_a_controller_the_samples_clock_answers_each_tick_that_came_and_steps_the_missed_ones(tmp_path):
    # a stale timeout long enough that no round trip of the test passes for the plant's silence
    sc = load("scenarios/paper.toml", ["controller.rate_hz=200", "controller.stale_timeout_s=1.0"])
    run, report = "clocktest", tmp_path / "controller.json"
    rng = np.random.default_rng(4)
    commands: list[tuple[int, int]] = []  # (tick, state_tick) of each command, as it came
    came = threading.Condition()
    with Node([f"controller-{AGENT + 1}"], run) as node:
        f = Follower(sc, run, AGENT)

        def on_command(sample):
            msg = decode(sample.payload.to_bytes(), kind="cmd", agent=AGENT + 1, shapes={"vr": (1,)})
            with came:
                commands.append((msg.tick, int(msg.scalars["state_tick"])))
                came.notify_all()

        listener = node.session.declare_subscriber(f.cmd_key, on_command)
        status: list[int] = []
        loop = threading.Thread(
            target=lambda: status.append(
                run_controllers(sc, node, [AGENT], lockstep=False, expect=[], report_path=report, ready_timeout=30.0)
            ),  # fmt: skip
            daemon=True,
        )
        loop.start()
        sent = [k for k in range(40) if k not in (7, 8, 20, 21, 22)]
        spell = 1.5  # seconds without a sample: longer than controller.stale_timeout_s
        try:
            # subscribed before it says ready: from then on no sample is lost to the test
            assert node.wait_seen("ready", [f"controller-{AGENT + 1}"], 60.0)
            for seq, k in enumerate(sent):
                _plant_side(node, f, k, seq, rng)
                with came:
                    came_k = came.wait_for(lambda k=k: commands and commands[-1][1] == k, timeout=30.0)
                    assert came_k, f"no command for tick {k}"
            time.sleep(spell)  # the silence under test, not a wait for a race
            _plant_side(node, f, 60, len(sent), rng)  # the plant's next after its silence
            with came:
                assert came.wait_for(lambda: commands[-1][1] == 60, timeout=30.0)
        finally:
            node.stop.set()
            node.inbox.interrupt()
            loop.join(timeout=30.0)
            listener.undeclare()
    assert status == [0]
    assert [c[1] for c in commands] == [*sent, 60]  # every tick that came answered, once, in order
    assert all(tick == state_tick for tick, state_tick in commands)  # the plant's tick is the step's
    steps = json.loads(report.read_text())["steps"][str(AGENT + 1)]
    assert steps["stale_measurement"] == 0
    assert steps["caught_up"] == 2 + 3  # ticks 7-8 and 20-22 (a plant's short stall), stepped on the way
    assert steps["stepped"] == len(sent) + 5 + 1  # then one period after the silence, not 20
    assert steps["idle"] >= int(spell * 200) - 1
    timing = json.loads(report.read_text())["timing"]
    assert timing["missed"] >= 5 and timing["ticks_run"] == len(sent) + 1


def test_zenoh_delivers_a_sessions_own_puts_to_its_subscribers_before_put_returns():
    """What the test above relies on to drive the loop from the same session."""
    with Node(["probe"], "clockprobe") as node:
        sub = node.session.declare_subscriber("clockprobe/x", zenoh.handlers.RingChannel(1))
        node.session.put("clockprobe/x", b"1")
        sample = sub.try_recv()
        assert sample is not None and sample.payload.to_bytes() == b"1"
        sub.undeclare()
