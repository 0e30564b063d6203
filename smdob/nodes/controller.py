"""``smdob controller --agent I[,J...]``: one follower's controller (or a few) as a process.

Each hosted follower subscribes to exactly its graph row (:func:`smdob.wiring.subscriptions`)
and runs :class:`smdob.follower.Follower`: the same protocol objects as ``smdob sim`` on
``(1, m)`` arrays, publishing its command, its own leader-velocity estimate and batched
telemetry.

Real time: the plant's samples clock the loop (``controller.clock``, :func:`_real_time_loop`):
it steps the plant's periods on the newest samples.  Lockstep: tick k waits for the samples
of tick k, so the run reproduces ``smdob sim`` exactly (a ``[clocks]`` table does not apply
there: the plant's ticks clock every step).
"""

from __future__ import annotations

import sys
import time

from controller import StateError
from transport.loop import SampleLoop
from transport.node import Node
from transport.usage import ProcessUsage, StartClock, lower_priority

from ..follower import Follower
from ..scenario import CATCH_UP_S, Scenario
from ..wiring import group_name, links, make_channels, subscriptions, telemetry_batch
from .blocks import PackWire
from .blocktick import block_tick
from .edges import EdgeTimes
from .pack import Pack, in_process
from .snapshots import SnapshotWriter, controller_snapshot, scenario_digest
from .timer import own_loop, phase_locked_start

SHAPES = ("x", "v", "x0", "v0", "w")  # every array a controller receives has shape (m,)


def _prepare(
    sc: Scenario,
    node: Node,
    agents: list[int],
    lockstep: bool,
    blocks: dict | None,
    pil: str | None = None,
    pil_link: str = "ethernet",
    pil_nice: int = 0,
) -> tuple[list[Follower], PackWire | None]:
    """The hosted followers, their delay lines (impaired real time), subscriptions and
    publishers; on the block wire (``blocks``), the process's side of it.  ``pil``: the
    firmware image the (one) follower's law runs on, under QEMU, which keeps the process's
    priority while the process adds ``pil_nice`` to its own niceness."""
    every = telemetry_batch(sc.rate_hz, len(agents))
    if pil is not None:
        from ..firmware.pil import FirmwareFollower

        if len(agents) != 1 or blocks is not None:
            raise ValueError("--pil: one follower in the process, on the per-follower wire")
        timeout = None if lockstep else 1.0 / sc.rate_hz  # real time: the answer within the period
        followers = [FirmwareFollower(sc, node.run, agents[0], pil, pil_link, every, timeout)]
        if pil_nice:
            lower_priority(pil_nice)
    else:
        followers = [Follower(sc, node.run, i, every) for i in agents]
    if blocks is not None:
        wire = PackWire(node.run, blocks[group_name([i + 1 for i in agents])], blocks, sc.m)
        wire.subscribe(node.inbox)
        wire.publishers(node)
        for f in followers:
            node.publisher(f.tel_key)
        return followers, wire
    if sc.network is not None and not lockstep:  # the delay lines of this process's links
        run_links = links(sc.graph, sc.estimated, node.run)
        chans = make_channels(run_links, sc.network)
        for lk in run_links:
            if lk.receiver in agents:
                node.inbox.impair(lk.key, chans[lk.name])
    shapes = {name: (sc.m,) for name in SHAPES}
    local = set() if lockstep or sc.network is not None else in_process(sc, node.run, agents)
    for f in followers:
        for key, kind, agent in subscriptions(sc.graph, sc.estimated, node.run, f.i):
            if key in local:
                continue  # a hosted neighbour's estimate: passed in process (smdob.nodes.pack)
            if key not in node.inbox.keys:  # two hosted followers may share a neighbour
                node.inbox.subscribe(key, kind, agent, shapes)
        for key in (f.cmd_key, f.est_key, f.tel_key):
            node.publisher(key)
    return followers, None


def run_controllers(
    sc: Scenario,
    node: Node,
    agents: list[int],
    *,
    lockstep: bool,
    expect: list[str],
    report_path=None,
    ready_timeout: float = 60.0,
    clock: StartClock | None = None,
    snapshot=None,
    resumed: dict | None = None,
    blocks: dict | None = None,
    pil: str | None = None,
    pil_link: str = "ethernet",
    pil_nice: int = 0,
) -> int:
    """``snapshot``: a file to save the step objects to every 0.1 s of run (real time);
    ``resumed``: a checked snapshot (:func:`~smdob.nodes.snapshots.load_controller_snapshot`)
    to resume from, its gap to the first new measurement crossed as ``controller.bridge``
    says (:meth:`Pack.resume`); ``blocks``: the run's block wire
    (:func:`smdob.wiring.block_layout`; real time), None for a key per follower."""
    clock = clock or StartClock()
    followers, wire = _prepare(sc, node, agents, lockstep, blocks, pil, pil_link, pil_nice)
    try:
        return _run(sc, node, agents, followers, wire, lockstep, expect, report_path, ready_timeout, clock,
                    snapshot, resumed)  # fmt: skip
    finally:
        for f in followers:
            getattr(f, "close", lambda: None)()


def _run(sc, node, agents, followers, wire, lockstep, expect, report_path, ready_timeout, clock, snapshot, resumed):
    pack = None
    if not lockstep:
        batch = Pack
        if getattr(followers[0], "board", None) is not None:  # --pil
            from .pil import FirmwarePack as batch
        pack = batch(sc, followers, local=sc.network is None, wire=wire)  # impaired links stay on the network
        if resumed is not None:
            try:
                pack.resume(resumed["state"], sc.stale.bridge == "catch_up" and sc.stale.clock == "measurement")
            except StateError as exc:  # the digest matched but the state does not fit
                print(f"smdob controller: --resume: {exc}", file=sys.stderr)
                return 2
    clock.mark("prepared")
    if not node.handshake(expect, ready_timeout):
        return node.handshake_failed(report_path, {"start_s": clock.marks})
    clock.mark("handshake")
    edges = EdgeTimes(node.inbox.keys)
    usage = ProcessUsage()
    wall0 = time.perf_counter()
    if lockstep:
        timing, plant_outages = {"ticks_run": _lockstep_loop(node, followers, edges), "lockstep": True}, 0
    else:
        writer = SnapshotWriter(snapshot) if snapshot is not None else None
        try:
            plant_outages, timing = _real_time_loop(sc, node, pack, edges, ready_timeout, clock, writer)
        finally:
            if writer is not None:
                writer.close()
    _last_telemetry(node, followers, pack)
    timing.update(wall_s=time.perf_counter() - wall0, **usage.report())
    node.write_report(
        report_path,
        {
            "role": "controller",
            "agents": [i + 1 for i in agents],
            "timing": timing,
            "steps": {str(f.i + 1): f.counts() for f in followers},
            "plant_outages": plant_outages,
            "start_s": clock.marks,  # seconds from exec to the end of each start-up phase
            "numba_loaded": "numba" in sys.modules,  # the law is the C core's: a controller never loads numba
            "niceness": clock.niceness(),  # a restarted controller's: the launcher's, then the run's
            "resumed_from_tick": None if resumed is None else resumed["tick"],
            "bridged": None if pack is None or pack.bridged is None else dict(zip(("how", "periods"), pack.bridged)),
            "subscribed": node.inbox.keys,
            "edges": edges.report(),
            **({"clock": timing.pop("clock")} if "clock" in timing else {}),
        },
    )
    return 0


def _last_telemetry(node: Node, followers: list[Follower], pack: Pack | None) -> None:
    """Every telemetry row not sent yet; on the block wire the block's counters become each
    follower's (for the report)."""
    for f in followers:
        f.flush(node, force=True)
    if pack is not None and pack.rows is not None:
        pack.rows.flush(node, followers, force=True)
        pack.rows.settle(followers)


def _lockstep_loop(node: Node, followers: list[Follower], edges: EdgeTimes) -> int:
    """Tick k waits for every sample of tick k (states, then the estimates the starts sent);
    returns the ticks run."""
    inbox = node.inbox
    need = [key for f in followers for key in f.state_keys()]
    need_est = [key for f in followers for key in f.est_keys.values()]
    k = 0
    while not node.stop.is_set():
        if not node.wait_until(lambda k=k: all(inbox.find(key, k) for key in need), timeout=1e9):
            break
        for f in followers:
            f.start_estimate(
                node, inbox.find(f.own_key, k)[0], inbox.find(f.leader_key, k)[0] if f.needs_leader else None
            )
        if not node.wait_until(lambda k=k: all(inbox.find(key, k) for key in need_est), timeout=1e9):
            break
        edges.note([inbox.find(key, k) for key in edges.keys], time.time_ns())
        for f in followers:
            f.step(node, k, *f.messages(lambda key, k=k: inbox.find(key, k)))
            f.flush(node)
        k += 1
    return k


def clock_key(pack: Pack) -> str:
    """The sample that clocks a batch (``controller.clock = "measurement"``): the states
    block on the block wire, else the state its rows need that the plant publishes last
    (``leader``, then ``agent/1`` ... ``agent/n``; one tick's go out together), so that the
    rest of the tick's states have come when it wakes the loop."""
    if pack.wire is not None:
        return pack.wire.states_key
    needed = {i: key for f in pack.followers for i, key in ((f.i, f.own_key), *f.nbr_keys.items())}
    return needed[max(needed)]


def _real_time_loop(
    sc: Scenario,
    node: Node,
    pack: Pack,
    edges: EdgeTimes,
    ready_timeout: float,
    clock: StartClock,
    writer: SnapshotWriter | None = None,
) -> tuple[int, dict]:
    """Step the hosted followers, as one batch, on the newest samples they have; returns how
    often the plant's liveliness token went away, and the loop's timing figures.

    ``controller.clock = "measurement"`` (the default): the loop blocks in zenoh until the
    clock key's sample comes (:func:`clock_key`), then steps the plant periods since the
    last measurement it stepped on (none when it has not moved).  It waits with no timeout:
    the plant's liveliness token gone, or a stop, ends the wait (a timeout's wake-up sample
    could displace a real one).  Under ``[network]`` impairment, where the clock key's
    samples pass a delay line, a fixed-rate loop looks for them every period instead.
    ``"timer"``: a period of the process's own fixed-rate loop, phase-locked to the
    samples, steps once on whatever sample is newest (with ``controller.catch_up =
    "newest"``, the loop of earlier versions)."""
    cap = max(1, int(round(CATCH_UP_S * sc.rate_hz)))
    plant_present, plant_outages = True, 0
    followers = pack.followers
    measured = sc.stale.clock == "measurement"
    key = clock_key(pack)
    woken = measured and key not in node.inbox.impaired_keys
    loop, own_clock = (SampleLoop(sc.rate_hz), None) if woken else own_loop(sc, followers[0].i)
    for f in followers:
        f.loop = loop  # its misses go out with the telemetry
    node.defer_puts()  # the tick's estimates and commands go out together, after the last step
    if not woken:
        offset = 0.0 if own_clock is None else float(sc.clocks.offset_s[followers[0].i])
        loop.start(phase_locked_start(node, key, loop.period, ready_timeout, offset))
        clock.mark("first_sample")
    starting, give_up = True, max(1, int(round(sc.rate_hz)))
    every = max(1, int(round(sc.rate_hz / 10)))  # snapshot ticks
    agents, digest, next_snapshot = [f.i + 1 for f in followers], scenario_digest(sc.raw), 0
    inbox, seen = node.inbox, None
    if woken:
        node.wake_on_loss.add("plant")  # its liveliness token gone ends a wait for its samples
    while not node.stop.is_set():
        if woken:
            loop.waiting()
            if not inbox.wait_sample(key, None, node.stop):  # the plant gone, or a stop
                plant_present, plant_outages = _plant_check(node, plant_present, plant_outages)
                continue
        else:
            k = loop.wait()
        plant_present, plant_outages = _plant_check(node, plant_present, plant_outages)
        inbox.poll()
        if own_clock is not None and (item := inbox.latest(key)) is not None:
            own_clock.note(loop, k, item[0])
        if measured:
            item = inbox.latest(key)
            k = measured_tick(item, pack, seen)
            if k is None:
                continue  # no new measurement this period
            seen = held_spell(pack, time.perf_counter(), seen, item[0], sc)
            next_snapshot = min(next_snapshot, (k // every + 1) * every)  # (a plant gone back)
            if woken:
                loop.arrived(k)
                if starting and loop.ticks_run == 1:
                    clock.mark("first_sample")
        real_time_tick(node, pack, k, time.time_ns(), edges, cap, plant_present)
        node.flush()
        if starting and pack.tick >= 0:  # the first commands are out (a resumed batch has "stepped")
            clock.mark("first_command")
            clock.started()  # a restarted controller steps down to the run's priority
            starting = False
        elif starting and loop.ticks_run >= give_up:  # no command after 1 s of ticks: no head start
            clock.started()
        if writer is not None and k >= next_snapshot and pack.last_k == k:  # stepped this tick
            writer.put(controller_snapshot(node.run, agents, digest, pack.tick, pack.state()))
            next_snapshot = (k // every + 1) * every
    timing = loop.report()
    if own_clock is not None:
        timing["clock"] = own_clock.report()
    return plant_outages, timing


def _plant_check(node: Node, present: bool, outages: int) -> tuple[bool, int]:
    now = node.peer_alive("plant")
    return now, outages + (present and not now)  # noticed ~3 ms after the plant died; we hold


def held_spell(pack: Pack, now_s: float, seen: tuple | None, msg, sc: Scenario) -> tuple:
    """The plant silent for longer than ``controller.stale_timeout_s`` (gone, stalled or
    restarted): the followers held, as idle, for each period of it, and the batch steps one
    period, not the spell (as after the fixed-rate loop's idle ticks).  ``seen`` is what
    the last call returned: ``(time, origin, seq)`` of the clock sample before ``msg``.  It
    was the plant's silence when ``msg`` is the next it sent (``seq`` + 1) or its sender is
    a new lifetime; a gap of the controller's own (it stalled while the plant went on, its
    samples overwritten) is caught up instead.  Returns ``msg``'s record, the next call's
    ``seen``."""
    if seen is not None and pack.has_stepped and now_s - seen[0] > sc.stale.timeout_s:
        if msg.origin != seen[1] or msg.seq - seen[2] <= 1:
            periods = int(round((now_s - seen[0]) * sc.rate_hz)) - 1
            if pack.rows is not None:  # the block wire's counters, handed to the followers at the end
                pack.rows.idle += periods
            for f in pack.followers if pack.rows is None else ():
                f.idle += periods
            pack.last_k = None
    return now_s, msg.origin, msg.seq


def measured_tick(item, pack: Pack, seen: tuple | None = None) -> int | None:
    """The plant tick of the clock sample ``item`` (``(message, arrival)``, the newest), or
    None when the batch has stepped on it already (or nothing has come).  A tick older than
    the last one stepped on, or a sender of a new lifetime (``seen``: see :func:`held_spell`),
    is a plant resumed from its snapshot: the batch re-anchors there, one period."""
    if item is None:
        return None
    msg = item[0]
    k = msg.tick
    if pack.last_k is not None and (k < pack.last_k or (seen is not None and msg.origin != seen[1])):
        pack.last_k = k - 1
    return None if k == pack.last_k else k


def _heard(node: Node, pack: Pack) -> dict | None:
    """The newest item of every key the batch uses, or None while some key has not been heard
    (the batch holds; a row whose own states are in starts its estimate meanwhile)."""
    latest = {key: node.inbox.latest(key) for key in pack.keys}
    if pack.estimated and not pack.has_stepped:  # start_estimate does nothing after the first step
        for r, f in enumerate(pack.followers):
            if all(latest[key] is not None for key in f.state_keys()):
                pack.start_estimate(node, r, latest[f.own_key][0], latest[f.leader_key][0] if f.needs_leader else None)
    return latest if all(item is not None for item in latest.values()) else None


def real_time_tick(node: Node, pack: Pack, k: int, now: int, edges: EdgeTimes, cap: int, plant_present: bool) -> None:
    """The batch at loop tick k, on the newest samples: hold until every key has been heard;
    a row whose own measurement is stale idles; the others step (catching up after a stall).
    The edge figures note each sample a step uses, once, while the plant is there.  On the
    block wire, :func:`~smdob.nodes.blocktick.block_tick` (the same, once for all rows)."""
    if pack.rows is not None:
        block_tick(node, pack, k, now, edges, cap, plant_present)
        return
    latest = _heard(node, pack)
    if latest is None:
        return  # not everything heard yet: hold
    age_of = {key: (now - item[0].stamp_ns) / 1e9 for key, item in latest.items()}
    timeout, fs = pack.timeout, pack.followers
    owns, ages = [], []
    for r, f in enumerate(fs):
        own = latest[f.own_key][0]
        f.reused += own.seq == f.last_own_seq
        f.last_own_seq = own.seq
        owns.append(own)
        age = {key: age_of[key] for key in pack.row_keys[r]}
        pack.active[r] = not f.idle_now(age)
        ages.append(age)
    pack.everyone = all(pack.active)
    if not pack.everyone and (pack.bridging or not any(pack.active)):
        # (a resumed batch's first step re-anchors every row at once: it waits for all of them)
        pack.last_k = None  # resume with one period, not the spell
        return
    pack.set_weights(ages, max(age_of.values()) > timeout)
    pack.load(latest)
    if plant_present:
        # The edge figures describe the samples a step uses while the plant runs: noting idle
        # ticks and the ticks after the plant's end, whose samples age until the process stops,
        # made the last 0.3 s of every run the p99 (0.22-0.30 s on every edge, at any rate).
        used = None if pack.everyone else pack.keys_used(edges.keys)
        edges.note([latest[key] for key in edges.keys], now, used)
    steps, lost = pack.catch_up(node, k, owns, ages, cap)
    for r, f in enumerate(fs):
        if pack.active[r]:
            f.lost += lost
            f.caught_up += steps - 1
            f.stepped += steps
        f.flush(node)
