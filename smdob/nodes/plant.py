"""``smdob plant``: the plant simulator as a process, the followers' hardware.

It integrates every follower and the leader, publishes each agent's state on its own
key and the leader's state every control period, applies the newest command of each
follower (zero-order hold, saturated by the actuator model), and falls back to the
safe command, counted, when a follower's commands stop arriving for
``plant.command_timeout_s``.

Real time: tick k starts at its deadline; the plant publishes the state at t_k, then
integrates [t_k, t_k+1) with the newest command it has (computed from an earlier
state: one period of delay, as sampled hardware has).  After a stall it integrates the
missed periods with the held commands and publishes only the newest state.
Lockstep: tick k publishes the state at t_k and waits for every follower's command
computed from it, so the run computes exactly what ``smdob sim`` computes.
"""

from __future__ import annotations

import json
import pathlib
import struct
import time

import numpy as np

from transport import keys
from transport.loop import FixedRateLoop, quantiles
from transport.node import Node
from transport.stats import Recent
from transport.usage import ProcessUsage

from ..scenario import Scenario, build_plant
from ..wiring import links, make_channels, telemetry_batch
from .blocks import PlantWire
from .snapshots import SnapshotWriter

TELEMETRY = ("ticks", "x", "v", "x0", "v0", "u", "fallback")


_SNAPSHOT = struct.Struct("<8sqqq")  # magic, tick, elements of y, elements of held
_MAGIC = b"SMDOBSN1"


def snapshot_bytes(plant, held) -> bytes:
    """The plant's state and held commands as a snapshot file's bytes: raw float64 behind a
    small header (``np.savez``'s zip archive cost 1 ms here)."""
    y, held = np.ascontiguousarray(plant.y, dtype=np.float64), np.ascontiguousarray(held, dtype=np.float64)
    return _SNAPSHOT.pack(_MAGIC, int(plant.tick), y.size, held.size) + y.tobytes() + held.tobytes()


def load_snapshot(path, y_shape, held_shape) -> tuple[np.ndarray, int, np.ndarray]:
    """``(y, tick, held)`` of a snapshot :class:`SnapshotWriter` wrote, for a plant of these shapes."""
    data = pathlib.Path(path).read_bytes()
    if len(data) < _SNAPSHOT.size:
        raise ValueError(f"{path}: not a plant snapshot (too short)")
    magic, tick, ny, nh = _SNAPSHOT.unpack_from(data)
    want_y, want_h = int(np.prod(y_shape)), int(np.prod(held_shape))
    if magic != _MAGIC or (ny, nh) != (want_y, want_h) or len(data) != _SNAPSHOT.size + 8 * (ny + nh):
        raise ValueError(f"{path}: not a snapshot of this plant ({ny} + {nh} values, expected {want_y} + {want_h})")
    values = np.frombuffer(data, dtype=np.float64, offset=_SNAPSHOT.size)
    return values[:ny].reshape(y_shape).copy(), int(tick), values[ny:].reshape(held_shape).copy()


class PlantProcess:
    """The plant, the commands it holds, and what it counts and reports."""

    def __init__(self, sc: Scenario, node: Node, resume=None, blocks: dict | None = None):
        """``blocks``: the run's block wire (:func:`smdob.wiring.block_layout`), None for a key
        per follower."""
        self.sc, self.node, self.run, n, m = sc, node, node.run, sc.n, sc.m
        self.wire = None if blocks is None else PlantWire(node.run, blocks, n, m)
        build_plant(sc).step(np.zeros((n, m)))  # load the compiled RK4 before the first tick
        self.plant = build_plant(sc)
        self.safe = np.full((n, m), sc.guard.safe_command)
        self.held = self.safe.copy()
        self.resumed_from = None
        if resume is not None and pathlib.Path(resume).exists():
            y, tick, self.held = load_snapshot(resume, self.plant.y.shape, self.held.shape)
            self.plant.y[...] = y
            self.plant.tick = tick
            self.plant.restart_sensors()
            self.resumed_from = self.plant.tick
        self.cmd_keys = [keys.cmd(self.run, i + 1) for i in range(n)]
        self.fallback_ticks = np.zeros(n, dtype=int)
        self.last_seq = [-1] * n
        self.refused = [0] * n
        self.latency, self.cmd_net = Recent(), Recent()  # bounded: a run may last hours
        self.batch = telemetry_batch(sc.rate_hz)
        self.missed = None  # the real-time loop's deadline misses so far, sent with the telemetry
        self.tel = {name: [] for name in TELEMETRY}

    def prepare(self, lockstep: bool) -> None:
        """Delay lines on the command links (impaired real time), subscriptions, publishers."""
        sc, node, run = self.sc, self.node, self.run
        if sc.network is not None and not lockstep:
            run_links = links(sc.graph, sc.estimated, run)
            chans = make_channels(run_links, sc.network)
            for lk in run_links:
                if lk.receiver < 0:
                    node.inbox.impair(lk.key, chans[lk.name])
        if self.wire is not None:
            self.wire.prepare(node)
            node.publisher(keys.plant_telemetry(run))
            return
        for i in range(sc.n):
            node.inbox.subscribe(self.cmd_keys[i], "cmd", i + 1, {"vr": (sc.m,)})
            node.publisher(keys.state(run, i + 1))
        node.publisher(keys.leader(run))
        node.publisher(keys.plant_telemetry(run))

    def publish_state(self, k: int) -> None:
        t = k / self.sc.rate_hz
        plant, node, run = self.plant, self.node, self.run
        x0, v0 = plant.leader_state()
        x, v = plant.measured()  # the sensors' readings ([sensors]), the state itself without them
        if self.wire is not None:
            self.wire.publish_state(node, k, t, x, v, x0, v0)
            return
        node.publish(keys.leader(run), "leader", 0, k, t, {"x0": x0, "v0": v0})
        for i in range(self.sc.n):
            node.publish(keys.state(run, i + 1), "state", i + 1, k, t, {"x": x[i], "v": v[i]})

    def take(self, i: int, item) -> tuple[np.ndarray, bool]:
        """The command of follower i to apply, or the safe one (counted) when it exceeds
        ``plant.max_command``: non-finite ones the decoder has refused already."""
        msg, arrival = item
        vr = msg.arrays["vr"]
        limit = self.sc.guard.max_command  # finite: the decoder refused the rest
        ok = all(-limit <= c <= limit for c in vr.tolist())
        if msg.seq != self.last_seq[i]:
            self.last_seq[i] = msg.seq
            self.latency.append((arrival - int(msg.scalars["state_stamp_ns"])) / 1e9)
            self.cmd_net.append((arrival - msg.stamp_ns) / 1e9)
            self.refused[i] += not ok  # counted once per command, held every tick
        return (vr if ok else self.safe[i]), not ok

    def record(self, fallback: np.ndarray, u: np.ndarray | None = None) -> None:
        """Telemetry row of the current tick: the state at t_k and the input applied over
        [t_k, t_k+1) (the held commands through eq. (20) and the drive unless ``u`` is given)."""
        plant = self.plant
        if u is None:
            u = np.ascontiguousarray(plant.applied(self.held))
        x0, v0 = plant.leader_state()
        for name, value in (
            ("ticks", float(plant.tick)),
            ("x", plant.x.copy()),
            ("v", plant.v.copy()),
            ("x0", x0),
            ("v0", v0),
            ("u", u),
            ("fallback", fallback),
        ):
            self.tel[name].append(value)

    def flush(self, force: bool = False) -> None:
        tel = self.tel
        if tel["ticks"] and (force or len(tel["ticks"]) >= self.batch):
            tick0 = int(tel["ticks"][0])
            self.node.publish(
                keys.plant_telemetry(self.run),
                "plant",
                0,
                tick0,
                tick0 / self.sc.rate_hz,
                {name: np.array(vals, dtype=float) for name, vals in tel.items()},
                None if self.missed is None else {"missed": self.missed},
            )
            for vals in tel.values():
                vals.clear()

    def advance(self, fallback: np.ndarray) -> None:
        """Count the fallbacks, record the tick, integrate one period with the held commands."""
        self.fallback_ticks += fallback
        self.record(fallback)
        self.plant.step(self.held)
        self.flush()

    def finish(self, ticks: int) -> None:
        """The final state (t = duration) when the run was not stopped, then the last telemetry."""
        n, m = self.sc.n, self.sc.m
        if not self.node.stop.is_set() and self.plant.tick >= ticks:
            self.publish_state(self.plant.tick)
            self.record(np.zeros(n, dtype=bool), u=np.zeros((n, m)))  # no input after the end
        self.flush(force=True)

    def report(self, timing: dict, stuck: bool) -> dict:
        return {
            "role": "plant",
            "ticks": self.plant.tick,
            "timing": timing,
            "stuck": stuck,
            "fallback_ticks": self.fallback_ticks.tolist(),
            "refused_commands": self.refused,
            "resumed_from_tick": self.resumed_from,
            "sensor_to_command_latency_s": quantiles(self.latency),
            "command_network_s": quantiles(self.cmd_net),
        }


def run_plant(
    sc: Scenario,
    node: Node,
    *,
    lockstep: bool,
    ticks: int,
    expect: list[str],
    report_path=None,
    ready_timeout: float = 60.0,
    snapshot=None,
    resume=None,
    started=None,
    blocks: dict | None = None,
) -> int:
    """``snapshot``: a file the plant saves its state to every 0.1 s of run; ``resume``: a
    snapshot to start from instead of the initial conditions (a restarted simulator: the
    agents' physical state is kept); ``started``: a file written at the first tick."""
    proc = PlantProcess(sc, node, resume, blocks)
    proc.prepare(lockstep)
    deadline = time.monotonic() + ready_timeout  # one deadline for both phases, as the others have
    if not node.handshake(expect, ready_timeout) or not node.wait_seen(
        "ready", expect, max(0.0, deadline - time.monotonic())
    ):
        return node.handshake_failed(report_path)
    usage = ProcessUsage()
    wall0 = time.perf_counter()
    if lockstep:
        if started is not None:
            _mark_started(started, proc.plant.tick)
        stuck = _lockstep_loop(proc, ticks)
        timing = {"ticks_run": proc.plant.tick, "lockstep": True}
    else:
        loop = FixedRateLoop(sc.rate_hz)
        loop.start()
        if started is not None:
            _mark_started(started, proc.plant.tick)
        _real_time_loop(proc, loop, ticks, snapshot)
        stuck = False
        timing = loop.report()
    proc.finish(ticks)
    timing["wall_s"] = time.perf_counter() - wall0
    timing.update(usage.report())
    node.write_report(report_path, proc.report(timing, stuck))
    return 4 if stuck else 0  # lockstep: a follower's command never came


def _mark_started(path, tick: int) -> None:
    pathlib.Path(path).write_text(json.dumps({"wall_time": time.time(), "tick": tick}))


def _lockstep_loop(proc: PlantProcess, ticks: int) -> bool:
    """Tick k: publish the state at t_k, wait for every command computed from it, integrate.
    Returns True when a command never came (the run is stuck)."""
    node, n = proc.node, proc.sc.n
    while proc.plant.tick < ticks and not node.stop.is_set():
        k = proc.plant.tick
        proc.publish_state(k)
        if not node.wait_until(lambda k=k: all(node.inbox.find(key, k, "state_tick") for key in proc.cmd_keys)):
            return not node.stop.is_set()
        fallback = np.zeros(n, dtype=bool)
        for i in range(n):
            proc.held[i], fallback[i] = proc.take(i, node.inbox.find(proc.cmd_keys[i], k, "state_tick"))
        proc.advance(fallback)
    return False


def _real_time_loop(proc: PlantProcess, loop: FixedRateLoop, ticks: int, snapshot) -> None:
    """At each deadline: integrate any missed periods, publish the state, take the newest
    command of each follower (the watchdog's safe one when none is fresh), integrate."""
    writer = SnapshotWriter(snapshot) if snapshot is not None else None
    try:
        _real_time_ticks(proc, loop, ticks, writer)
    finally:
        if writer is not None:
            writer.close()


def _real_time_ticks(proc: PlantProcess, loop: FixedRateLoop, ticks: int, writer) -> None:
    sc, node, plant, n = proc.sc, proc.node, proc.plant, proc.sc.n
    timeout_ns = int(sc.guard.command_timeout_s * 1e9)
    every = max(1, int(round(sc.rate_hz / 10)))  # snapshot ticks
    k0 = plant.tick  # 0, or the resumed snapshot's tick
    held_fb = np.ones(n, dtype=bool)  # before any command: the safe one
    node.defer_puts()  # the tick's states go out together (flushed right after publish_state)
    next_snapshot = (plant.tick // every + 1) * every
    while plant.tick < ticks and not node.stop.is_set():
        k = min(loop.wait() + k0, ticks)
        proc.missed = loop.missed
        while plant.tick < k:  # a stall: the hardware kept moving, on the commands held
            proc.fallback_ticks += held_fb  # a period on the safe command, as its telemetry row says
            proc.record(held_fb)
            plant.step(proc.held)
        if k >= ticks:
            break
        proc.publish_state(k)
        node.flush()
        node.inbox.poll()
        now = time.time_ns()
        if proc.wire is not None:
            fallback = proc.wire.take(node, proc, now, timeout_ns)
        else:
            fallback = np.zeros(n, dtype=bool)
            for i in range(n):
                item = node.inbox.latest(proc.cmd_keys[i])
                if item is None or now - item[1] > timeout_ns:
                    proc.held[i], fallback[i] = proc.safe[i], True  # watchdog: no fresh command
                else:
                    proc.held[i], fallback[i] = proc.take(i, item)
        held_fb = fallback  # what the held commands are, for catch-up rows
        proc.advance(fallback)
        node.flush()
        if writer is not None and plant.tick >= next_snapshot:  # also when a catch-up skipped the boundary
            # every telemetry row before the snapshot's tick goes out first: a plant killed
            # after saving and resumed from it would otherwise leave those rows unrecorded
            # (a NaN row in the run, seen as tick 1999 of an 8 s restart test)
            proc.flush(force=True)
            node.flush()
            writer.put(snapshot_bytes(plant, proc.held))
            next_snapshot = (plant.tick // every + 1) * every
