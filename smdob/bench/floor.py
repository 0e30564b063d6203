"""The floor of a networked run: the processes of ``smdob run`` doing only its zenoh traffic.

A plant-like process, one controller-like process per follower (or per ``per_process``)
and a recorder-like one, each a fresh interpreter with its own zenoh session, put and poll
exactly what the run's processes do: the same keys (each controller's graph row from
:func:`smdob.wiring.subscriptions`), the same sizes (one real message of each kind encoded
once by :func:`transport.messages.encode`, the same bytes put every time) and the same
rates (states, leader state, estimates and commands every tick, telemetry every
:func:`smdob.wiring.telemetry_batch` ticks).  No control law, physics, decoding,
validation or recording: what this misses and burns is zenoh-python's limit on the host.

As in the real processes: :func:`transport.session.open_session`, publishers with
congestion control BLOCK and the RECEIVE stamp :class:`transport.node.Node` asks for,
``RingChannel(1)`` subscriptions polled once a tick with ``try_recv()`` (the recorder:
large FIFOs drained every 20 ms), :class:`transport.loop.FixedRateLoop`.  With
``access_control`` each process gets the generated configuration of ``smdob run`` (its
default; :func:`transport.security.generate`).

Start-up: subscriptions, then an ``alive`` liveliness token; after every other's alive a
``ready`` one; after every other's ready, everybody is subscribed and known to be.  The
loops then start at a wall-clock time given on the command line (a process ready later
starts at once and reports how late), run ``seconds``, and each process writes its
figures (CPU from ``getrusage``, all its threads) to the JSON file named by the parent.
"""

from __future__ import annotations

import argparse
import base64
import ctypes  # noqa: F401 - die_with_parent's, imported before the fork, not in the child
import json
import os
import pathlib
import resource
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

import zenoh

from transport import keys
from transport.loop import FixedRateLoop
from transport.session import free_port, open_session

from ..nodes.spawn import die_with_parent  # stdlib only at its top: the children stay light
from ..wiring import connect_one_way, group_name

RECORDER_HZ = 50.0  # the real recorder drains its FIFOs every 20 ms
RECORDER_FIFO = 1 << 17  # samples, as the real recorder's
READY_TIMEOUT_S = 60.0  # a process whose peers do not all come up gives up after this
START_LEAD_S = 2.0  # the loops start this long after the launch, plus PER_PROCESS_LEAD_S each
PER_PROCESS_LEAD_S = 0.4
EXIT_GRACE_S = 10.0  # beyond start + seconds (+ the handshake's time-out) before a kill


def payloads(sc, run: str, rate_hz: float, seconds: float) -> dict[str, bytes]:
    """One real message per key the run puts, encoded once: ``{key: bytes}``.  Header values
    have the magnitudes of mid-run (tick, sequence, stamps), so msgpack sizes them alike."""
    import numpy as np

    from controller import make_protocol
    from transport.messages import Message, encode

    from ..wiring import telemetry_batch

    n, m, rows = sc.n, sc.m, telemetry_batch(rate_hz)
    tick, origin = max(1, int(rate_hz * seconds) // 2), secrets.randbits(31) + 1
    z = lambda *shape: np.zeros(shape)
    enc = lambda kind, a, arrays, scalars=None: encode(
        Message(kind, a, tick, tick, tick / rate_hz, time.time_ns(), arrays, scalars or {}, origin)
    )
    plant = dict(ticks=z(rows), x=z(rows, n, m), v=z(rows, n, m), x0=z(rows, m), v0=z(rows, m))
    plant.update(u=z(rows, n, m), fallback=z(rows, n))
    out = {keys.leader(run): enc("leader", 0, {"x0": z(m), "v0": z(m)})}
    out[keys.plant_telemetry(run)] = enc("plant", 0, plant)
    # the optional telemetry arrays, as the follower fills them
    has_dh_hat = make_protocol(sc.protocol, sc.plant.dynamics.subset([0]).f, (1, m)).dh_hat is not None
    for a in range(1, n + 1):
        out[keys.state(run, a)] = enc("state", a, {"x": z(m), "v": z(m)})
        out[keys.cmd(run, a)] = enc("cmd", a, {"vr": z(m)}, {"state_tick": tick, "state_stamp_ns": time.time_ns()})
        tel = {"ticks": z(rows), "vr": z(rows, m), "sliding": z(rows, m)}
        tel.update({"dh_hat": z(rows, m)} if has_dh_hat else {})
        if sc.estimated:
            out[keys.leader_estimate(run, a)] = enc("leader_estimate", a, {"w": z(m)})
            tel["w"] = z(rows, m)
        out[keys.telemetry(run, a)] = enc("telemetry", a, {**tel, "age_max": z(rows), "stale": z(rows)})
    return out


def plan(sc, rate_hz: float, seconds: float, per_process: int = 1, run: str | None = None) -> dict:
    """Who runs (named as ``smdob run`` names them), where it listens and connects, what it
    puts every tick and every telemetry batch (key and base64 payload), what it polls."""
    from ..wiring import subscriptions, telemetry_batch

    if not (rate_hz > 0 and seconds > 0 and isinstance(per_process, int) and per_process >= 1):
        raise ValueError(f"rate_hz, seconds, per_process: expected positive, got {rate_hz}, {seconds}, {per_process}")
    run = keys.check_run(run or f"floor-{secrets.token_hex(3)}")
    data = payloads(sc, run, rate_hz, seconds)
    put = lambda key: [key, base64.b64encode(data[key]).decode("ascii")]
    states = [put(keys.state(run, a)) for a in range(1, sc.n + 1)]
    plant = {"role": "plant", "tick": [put(keys.leader(run)), *states], "batch": [put(keys.plant_telemetry(run))]}
    procs = {"plant": {**plant, "subs": [keys.cmd(run, a) for a in range(1, sc.n + 1)]}}
    for s in range(0, sc.n, per_process):
        agents = list(range(s + 1, min(s + per_process, sc.n) + 1))
        subs, tick = [], []
        for a in agents:
            # two hosted followers may share a neighbour: one subscription
            subs += [k for k, _, _ in subscriptions(sc.graph, sc.estimated, run, a - 1) if k not in subs]
            # the estimate before the command, as the follower sends them
            tick += [put(keys.leader_estimate(run, a))] if sc.estimated else []
            tick.append(put(keys.cmd(run, a)))
        batch = [put(keys.telemetry(run, a)) for a in agents]
        spec = {"role": "controller", "agents": agents, "tick": tick, "batch": batch, "subs": subs}
        procs[group_name(agents)] = spec
    procs["recorder"] = {"role": "recorder", "tick": [], "batch": [], "subs": keys.all_telemetry(run)}
    for spec in procs.values():
        spec["listen"] = [f"tcp/127.0.0.1:{free_port()}"]
    connect_one_way(procs)
    for name, spec in procs.items():
        spec["expect"] = [other for other in procs if other != name]
    return {
        "run": run,
        "rate_hz": float(rate_hz),
        "ticks": max(1, int(round(seconds * rate_hz))),
        "batch_every": telemetry_batch(rate_hz),
        "recorder_ticks": max(1, int(round(seconds * RECORDER_HZ))),
        "processes": procs,
    }


class Handshake:
    """``alive`` then ``ready`` liveliness tokens, as :meth:`transport.node.Node.handshake`."""

    def __init__(self, session, run: str, name: str):
        self.session, self.prefix, self.name = session, keys.prefix(run), name
        self.seen = {"alive": set(), "ready": set()}
        self.cond = threading.Condition()
        self.tokens = []
        self.subs = [
            session.liveliness().declare_subscriber(f"{self.prefix}/{phase}/*", self._on(phase), history=True)
            for phase in self.seen
        ]

    def _on(self, phase):
        def on_sample(sample):
            who = str(sample.key_expr).rsplit("/", 1)[-1]
            with self.cond:
                (self.seen[phase].add if sample.kind == zenoh.SampleKind.PUT else self.seen[phase].discard)(who)
                self.cond.notify_all()

        return on_sample

    def run(self, others, timeout: float, stop: threading.Event) -> bool:
        """Declare alive, wait for every other's; declare ready, wait for every other's."""
        others, deadline = set(others), time.monotonic() + timeout
        for phase in ("alive", "ready"):
            self.tokens.append(self.session.liveliness().declare_token(f"{self.prefix}/{phase}/{self.name}"))
            with self.cond:
                while not others <= self.seen[phase]:
                    if time.monotonic() > deadline or stop.is_set():
                        return False
                    self.cond.wait(0.05)
        return True

    def close(self) -> None:
        for item in self.tokens + self.subs:
            item.undeclare()


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)  # every thread of the process: zenoh's too
    return r.ru_utime + r.ru_stime


def _write(path, report: dict) -> None:
    tmp = pathlib.Path(str(path) + ".tmp")
    tmp.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def serve(role: str, plan_path, name: str, report_path, start_wall: float, config_file=None) -> int:
    """One floor process: subscribe, declare, handshake, tick until the run's end, report."""
    info = json.loads(pathlib.Path(plan_path).read_text(encoding="utf-8"))
    spec = info["processes"][name]
    if spec["role"] != role:
        raise SystemExit(f"{name} is a {spec['role']}, not a {role}")
    stop = threading.Event()
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, lambda *a: stop.set())
    session = open_session(spec["listen"], spec["connect"], config_file)
    fifo = lambda: zenoh.handlers.FifoChannel(RECORDER_FIFO)
    handler = fifo if role == "recorder" else (lambda: zenoh.handlers.RingChannel(1))
    subs = [session.declare_subscriber(key, handler()) for key in spec["subs"]]
    pubs = {
        key: session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        for key, _ in spec["tick"] + spec["batch"]
    }
    hs = Handshake(session, info["run"], name)
    try:
        if not hs.run(spec["expect"], READY_TIMEOUT_S, stop):
            seen = {phase: sorted(who) for phase, who in hs.seen.items()}
            _write(report_path, {"name": name, "error": "handshake timed out", "seen": seen})
            return 3
        late = max(0.0, time.time() - start_wall)
        time.sleep(max(0.0, start_wall - time.time()))
        recorder = role == "recorder"
        loop = FixedRateLoop(RECORDER_HZ if recorder else info["rate_hz"])
        cpu0, main0, wall0 = _cpu_s(), time.thread_time(), time.perf_counter()
        loop.start(wall0)
        ticks = info["recorder_ticks"] if recorder else info["ticks"]
        got, worked, puts = tick_loop(loop, ticks, subs, pubs, spec, info["batch_every"], role, stop)
        main_cpu, cpu, wall = time.thread_time() - main0, _cpu_s() - cpu0, max(time.perf_counter() - wall0, 1e-9)
        timing = loop.report()
        fig = {"name": name, "role": role, "ticks": worked, "deadline_miss_fraction": timing["deadline_miss_fraction"]}
        fig["cpu_per_s"], fig["main_thread_cpu_per_s"] = cpu / wall, main_cpu / wall  # the rest: zenoh's threads
        fig["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        fig.update({k: timing[k] for k in ("rate_hz", "missed", "jitter_p50_s", "jitter_p99_s")})
        fig.update(wall_s=wall, late_start_s=late, stopped=stop.is_set(), puts=puts)
        _write(report_path, {**fig, "received": dict(zip(spec["subs"], got))})
        return 0
    finally:
        hs.close()
        for item in subs + list(pubs.values()):
            item.undeclare()
        session.close()


def tick_loop(loop, ticks: int, subs, pubs, spec, every: int, role: str, stop) -> tuple[list, int, int]:
    """``ticks`` ticks of a role: the plant puts its states, then polls the commands; a
    controller polls its row, then puts its estimates and commands; both put telemetry
    once every ``every`` ticks.  The recorder drains its FIFOs and puts nothing.  Returns
    (samples taken per subscription, ticks run, puts)."""
    instr = zenoh.TimestampInstrumentationBuilder().set_receive(True).build()
    each_tick = [(pubs[key].put, base64.b64decode(data)) for key, data in spec["tick"]]
    each_batch = [(pubs[key].put, base64.b64decode(data)) for key, data in spec["batch"]]
    polls = [sub.try_recv for sub in subs]
    got = [0] * len(polls)
    poll_first, drain = role == "controller", role == "recorder"
    next_batch = worked = batches = 0
    while not stop.is_set():
        k = loop.wait()
        if k >= ticks:
            break
        if poll_first:
            for j, poll in enumerate(polls):
                got[j] += poll() is not None
        for put, payload in each_tick:
            put(payload, timestamp_instrumentation=instr)
        if k >= next_batch:
            for put, payload in each_batch:
                put(payload, timestamp_instrumentation=instr)
            next_batch, batches = (k // every + 1) * every, batches + 1
        if drain:
            for j, poll in enumerate(polls):
                while poll() is not None:
                    got[j] += 1
        elif not poll_first:
            for j, poll in enumerate(polls):
                got[j] += poll() is not None
        worked += 1
        if k == ticks - 1:
            break
    return got, worked, worked * len(each_tick) + batches * len(each_batch)


def run_floor(sc, rate_hz: float, seconds: float, per_process: int = 1, *, access_control=False, out_dir=None) -> dict:
    """Start the floor's processes (a plant-like one, ceil(n/per_process) controller-like ones,
    a recorder-like one that only receives telemetry), run them `seconds` at `rate_hz`, and
    return per process {"deadline_miss_fraction", "cpu_per_s" (user+system seconds per second
    of run, from resource.getrusage of that process: zenoh's threads included), "peak_rss_mib",
    "ticks"} plus {"cpu_total_per_s"} over all processes.

    A process's entry has more (``received`` per subscription, ``puts``, ``missed``, jitter,
    ``late_start_s``).  ``access_control``: the generated configurations of ``smdob run``,
    else :func:`transport.session.open_session`'s defaults.  ``out_dir`` keeps the plan,
    logs and reports (else a temporary directory, removed).  RuntimeError when a process
    does not report."""
    info = plan(sc, rate_hz, seconds, per_process)
    out = pathlib.Path(out_dir) if out_dir is not None else pathlib.Path(tempfile.mkdtemp(prefix="smdob-floor-"))
    out.mkdir(parents=True, exist_ok=True)
    procs: dict[str, subprocess.Popen] = {}
    try:
        configs = {}
        if access_control:
            from transport.security import generate

            from ..wiring import flows

            run, specs = info["run"], info["processes"]
            configs = generate(run, specs, flows(sc.graph, sc.estimated, run, specs), out, access_control=True)
        (out / "plan.json").write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
        start_wall = time.time() + START_LEAD_S + PER_PROCESS_LEAD_S * len(info["processes"])
        for name, spec in info["processes"].items():
            argv = [sys.executable, "-m", "smdob.bench.floor", spec["role"], str(out / "plan.json"), name]
            argv += ["--report", str(out / f"{name}.json"), "--start", repr(start_wall)]
            argv += ["--zenoh-config", str(configs[name])] if name in configs else []
            with open(out / f"{name}.log", "w") as log:
                procs[name] = subprocess.Popen(
                    argv,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL,
                    preexec_fn=die_with_parent,
                    env={**os.environ, "PYTHONUNBUFFERED": "1", "NO_COLOR": "1"},
                )
        deadline = time.monotonic() + (start_wall - time.time()) + READY_TIMEOUT_S + seconds + EXIT_GRACE_S
        results, failed = {}, []
        for name, p in procs.items():
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            path = out / f"{name}.json"
            report = json.loads(path.read_text(encoding="utf-8")) if path.exists() else {"error": "no report"}
            if "error" in report:
                log = (out / f"{name}.log").read_text(errors="replace").splitlines()[-15:]
                failed.append(f"{name} (exit {p.returncode}): {report['error']}\n" + "\n".join(log))
            results[name] = report
        if failed:
            raise RuntimeError("floor processes failed:\n" + "\n".join(failed))
        results["cpu_total_per_s"] = sum(r["cpu_per_s"] for r in results.values())
        return results
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
        if out_dir is None:
            shutil.rmtree(out, ignore_errors=True)


def format_figures(results: dict) -> str:
    """One line per process and the total: ticks, deadline misses, CPU (all threads, the main
    thread's), peak RSS, how late it started."""
    lines = [f"{'process':<22} {'ticks':>7} {'missed':>8} {'cpu/s':>7} {'main/s':>7} {'rss MiB':>8} {'late s':>7}"]
    lines += [
        f"{name:<22} {r['ticks']:>7} {100 * r['deadline_miss_fraction']:>7.2f}% {r['cpu_per_s']:>7.3f} "
        f"{r['main_thread_cpu_per_s']:>7.3f} {r['peak_rss_mib']:>8.1f} {r['late_start_s']:>7.2f}"
        for name, r in results.items()
        if isinstance(r, dict)
    ]
    return "\n".join(lines + [f"{'total':<22} {'':>7} {'':>8} {results['cpu_total_per_s']:>7.3f}"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m smdob.bench.floor", description="The zenoh traffic of smdob run alone: a floor to compare with."
    )
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run the floor once and print each process's figures")
    r.add_argument("scenario", help="scenario file (TOML or JSON)")
    r.add_argument("--rate", type=float, default=None, help="loop rate [Hz] (default: the scenario's)")
    r.add_argument("--seconds", type=float, default=10.0, help="how long the loops run (default 10)")
    r.add_argument("--per-process", type=int, default=1, help="followers per controller process (default 1)")
    r.add_argument("--access-control", action="store_true", help="the generated configurations of smdob run")
    r.add_argument("--json", default=None, help="also write the figures to this file")
    r.add_argument("--out", default=None, help="keep the plan, logs and reports in this directory")
    for role in ("plant", "controller", "recorder"):
        p = sub.add_parser(role, help=f"one {role}-like process of a floor (run starts them)")
        p.add_argument("plan", help="the plan.json run wrote")
        p.add_argument("name", help="this process's name in the plan")
        p.add_argument("--report", required=True, help="where to write the figures (JSON)")
        p.add_argument("--start", type=float, required=True, help="wall-clock time (time.time()) the loops start at")
        p.add_argument("--zenoh-config", default=None, help="zenoh configuration file (json5)")
    args = ap.parse_args(argv)
    if args.command != "run":
        return serve(args.command, args.plan, args.name, args.report, args.start, args.zenoh_config)
    from ..scenario import ScenarioError, load

    try:
        sc = load(args.scenario)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    rate = args.rate if args.rate is not None else sc.rate_hz
    results = run_floor(sc, rate, args.seconds, args.per_process, access_control=args.access_control, out_dir=args.out)
    acl = ", access control" if args.access_control else ""
    print(f"floor of {sc.name}: {sc.n} followers, {args.per_process} per process, {rate:g} Hz, {args.seconds:g} s{acl}")
    print(format_figures(results))
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
