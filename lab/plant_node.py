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
import os
import pathlib
import time

import numpy as np

from transport import keys
from transport.loop import FixedRateLoop, quantiles
from transport.stats import Recent
from transport.node import Node

from .runner import build_plant
from .scenario import Scenario


def telemetry_batch(rate_hz: float) -> int:
    """Ticks per telemetry message: about 100 messages a second."""
    return max(1, int(round(rate_hz / 100.0)))


def save_snapshot(path, plant, held) -> None:
    """The plant's state and held commands, replaced atomically (a reader never sees half)."""
    path = pathlib.Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, y=plant.y, tick=plant.tick, held=held)
    os.replace(tmp, path)


def run_plant(sc: Scenario, node: Node, *, lockstep: bool, ticks: int, expect: list[str],
              report_path=None, ready_timeout: float = 60.0, snapshot=None, resume=None,
              started=None) -> int:
    """``snapshot``: a file the plant saves its state to every 0.1 s of run; ``resume``: a
    snapshot to start from instead of the initial conditions (a restarted simulator: the
    agents' physical state is kept); ``started``: a file written at the first tick."""
    run, n, m = node.run, sc.n, sc.m
    build_plant(sc).step(np.zeros((n, m)))           # load the compiled RK4 before the first tick
    plant = build_plant(sc)
    resumed_from = None
    if resume is not None and pathlib.Path(resume).exists():
        with np.load(resume) as snap:
            plant.y[...] = snap["y"]
            plant.tick = int(snap["tick"])
            resumed_held = np.array(snap["held"])
        resumed_from = plant.tick
    snapshot_every = max(1, int(round(sc.rate_hz / 10)))
    timeout_ns = int(sc.plant_net["command_timeout_s"] * 1e9)
    safe = np.full((n, m), sc.plant_net["safe_command"])
    if sc.network is not None and not lockstep:     # the command links' delay lines
        from .netsim import links, make_channels
        chans = make_channels(sc)
        for lk in links(sc, run):
            if lk.receiver < 0:
                node.inbox.impair(lk.key, chans[lk.name])
    for i in range(n):
        node.inbox.subscribe(keys.cmd(run, i + 1), "cmd", i + 1, {"vr": (m,)})
        node.publisher(keys.state(run, i + 1))
    node.publisher(keys.leader(run))
    node.publisher(keys.plant_telemetry(run))
    if not node.handshake(expect, ready_timeout) or not node.wait_seen("ready", expect, ready_timeout):
        return node.handshake_failed(report_path)

    batch = telemetry_batch(sc.rate_hz)
    tel = {name: [] for name in ("ticks", "x", "v", "x0", "v0", "u", "fallback")}
    fallback_ticks = np.zeros(n, dtype=int)
    held = safe.copy() if resumed_from is None else resumed_held
    last_seq = [-1] * n
    latency, cmd_net = Recent(), Recent()              # bounded: a run may last hours
    loop = FixedRateLoop(sc.rate_hz)
    cmd_keys = [keys.cmd(run, i + 1) for i in range(n)]

    def publish_state(k):
        t = k / sc.rate_hz
        x0, v0 = plant.leader_state()
        node.publish(keys.leader(run), "leader", 0, k, t, {"x0": x0, "v0": v0})
        for i in range(n):
            node.publish(keys.state(run, i + 1), "state", i + 1, k, t, {"x": plant.x[i], "v": plant.v[i]})

    limit = sc.plant_net["max_command"]
    refused = [0] * n

    def take(i, item):
        """The command of follower i to apply, or the safe one (counted) when it exceeds
        ``plant.max_command``: non-finite ones the decoder has refused already."""
        msg, arrival = item
        vr = msg.arrays["vr"]
        ok = bool((np.abs(vr) <= limit).all())
        if msg.seq != last_seq[i]:
            last_seq[i] = msg.seq
            latency.append((arrival - int(msg.scalars["state_stamp_ns"])) / 1e9)
            cmd_net.append((arrival - msg.stamp_ns) / 1e9)
            refused[i] += not ok                 # counted once per command, held every tick
        return (vr if ok else safe[i]), not ok

    def record(u, fb):
        """Telemetry row of the current tick: the state at t_k and the input applied over [t_k, t_k+1)."""
        x0, v0 = plant.leader_state()
        for name, value in (("ticks", float(plant.tick)), ("x", plant.x.copy()), ("v", plant.v.copy()),
                            ("x0", x0), ("v0", v0), ("u", u), ("fallback", fb)):
            tel[name].append(value)

    def flush(force=False):
        if tel["ticks"] and (force or len(tel["ticks"]) >= batch):
            tick0 = int(tel["ticks"][0])
            node.publish(keys.plant_telemetry(run), "plant", 0, tick0, tick0 / sc.rate_hz,
                         {name: np.array(vals, dtype=float) for name, vals in tel.items()})
            for vals in tel.values():
                vals.clear()

    wall0 = time.perf_counter()
    loop.start()
    k0 = plant.tick                                   # 0, or the resumed snapshot's tick
    k = k0
    if started is not None:
        pathlib.Path(started).write_text(json.dumps({"wall_time": time.time(), "tick": k0}))
    stuck = False
    held_fb = np.ones(n, dtype=bool)                  # before any command: the safe one
    while k < ticks and not node.stop.is_set():
        fb = np.zeros(n, dtype=bool)
        if lockstep:
            publish_state(k)
            ok = node.wait_until(lambda: all(node.inbox.find(key, k, "state_tick") for key in cmd_keys))
            if not ok:
                stuck = not node.stop.is_set()
                break
            for i in range(n):
                held[i], fb[i] = take(i, node.inbox.find(cmd_keys[i], k, "state_tick"))
        else:
            k = min(loop.wait() + k0, ticks)
            while plant.tick < k:                     # a stall: the hardware kept moving
                record(np.ascontiguousarray(plant.saturation.apply(held)), held_fb)
                plant.step(held)
            if k >= ticks:
                break
            publish_state(k)
            node.inbox.poll()
            now = time.time_ns()
            for i in range(n):
                item = node.inbox.latest(cmd_keys[i])
                if item is None or now - item[1] > timeout_ns:
                    held[i], fb[i] = safe[i], True    # watchdog: no fresh command
                else:
                    held[i], fb[i] = take(i, item)
        fallback_ticks += fb
        held_fb = fb                                  # what the held commands are, for catch-up rows
        record(np.ascontiguousarray(plant.saturation.apply(held)), fb)
        plant.step(held)
        flush()
        k = plant.tick
        if snapshot is not None and k % snapshot_every == 0:
            save_snapshot(snapshot, plant, held)
    if not node.stop.is_set() and plant.tick >= ticks:
        publish_state(plant.tick)                    # the final state, t = duration
        record(np.zeros((n, m)), np.zeros(n, dtype=bool))   # no input after the end
    flush(force=True)
    timing = loop.report() if not lockstep else {"ticks_run": plant.tick, "lockstep": True}
    timing["wall_s"] = time.perf_counter() - wall0
    node.write_report(report_path, {
        "role": "plant", "ticks": plant.tick, "timing": timing, "stuck": stuck,
        "fallback_ticks": fallback_ticks.tolist(),
        "refused_commands": refused,
        "resumed_from_tick": resumed_from,
        "sensor_to_command_latency_s": quantiles(latency),
        "command_network_s": quantiles(cmd_net),
    })
    return 4 if stuck else 0            # lockstep: a follower's command never came
