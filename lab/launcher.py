"""``smdob run``: the plant, one controller process per follower and the recorder, over zenoh.

Each process is a fresh interpreter (``python -m lab.cli ROLE ...``, never a fork: zenoh
sessions are not fork-safe) that listens on its own loopback endpoint and connects to
every other one.  ``DIR/run.json`` is written before anything starts; at the end the
recording becomes the same outputs as ``smdob sim``.  Ctrl-C or SIGTERM stops every
process within 2 s (SIGTERM, then SIGKILL after 1.5 s) and the recording made so far
is still turned into outputs.
"""
from __future__ import annotations

import ctypes
import json
import os
import pathlib
import secrets
import signal
import subprocess
import sys
import time

from transport import keys
from transport.session import free_port

from .controller_node import subscriptions
from .scenario import Scenario

STOP_GRACE_S = 1.5


def _die_with_parent():                     # Linux: a child gets SIGTERM when the launcher dies
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except OSError:
        pass


def plan(sc: Scenario, run: str, groups: list[list[int]], lockstep: bool, config_file=None,
         tls: bool = False) -> dict:
    """Who runs, where it listens, what it connects to and subscribes to: the content of run.json.
    ``tls``: TLS endpoints (``tls/localhost:PORT``, the name the certificates carry)."""
    procs = {"plant": {"role": "plant"}}
    for g in groups:
        procs["controller-" + "-".join(str(i + 1) for i in g)] = {"role": "controller", "agents": [i + 1 for i in g]}
    procs["recorder"] = {"role": "recorder"}
    for spec in procs.values():
        spec["listen"] = [f"tls/localhost:{free_port()}" if tls else f"tcp/127.0.0.1:{free_port()}"]
    for name, spec in procs.items():
        spec["connect"] = [ep for other, o in procs.items() if other != name for ep in o["listen"]]
    controller_names = [f"controller-{i + 1}" for i in range(sc.n)]
    for name, spec in procs.items():
        if spec["role"] == "controller":
            own = {f"controller-{a}" for a in spec["agents"]}
            spec["expect"] = ["plant", "recorder", *[c for c in controller_names if c not in own]]
            spec["subscribed"] = {str(a): [k for k, _, _ in subscriptions(sc, run, a - 1)] for a in spec["agents"]}
        else:
            spec["expect"] = [*(["plant"] if name != "plant" else []), *controller_names,
                              *(["recorder"] if name == "plant" else [])]
    return {"run": run, "prefix": keys.prefix(run), "lockstep": lockstep, "scenario": sc.name,
            "zenoh_config": str(config_file) if config_file else None, "processes": procs}


FAULT_ACTIONS = ("kill", "term", "restart")


def parse_faults(specs: list[str], sc: Scenario, per_process: int, lockstep: bool) -> list[tuple[float, str, str]]:
    """``ACTION:PROCESS@SECONDS`` -> ``(seconds, action, process)``, sorted; ValueError names the bad one."""
    names = {"plant", "recorder"} | ({f"controller-{i + 1}" for i in range(sc.n)} if per_process == 1 else set())
    out = []
    for spec in specs:
        action, _, rest = spec.partition(":")
        name, _, when = rest.partition("@")
        try:
            at = float(when)
        except ValueError:
            at = -1.0
        if action not in FAULT_ACTIONS or name not in names or not at >= 0:
            raise ValueError(f"--fault {spec!r}: expected ACTION:PROCESS@SECONDS with ACTION one of "
                             f"{', '.join(FAULT_ACTIONS)} and PROCESS one of {', '.join(sorted(names))}")
        out.append((at, action, name))
    if out and lockstep:
        raise ValueError("--fault: faults need real time (lockstep waits for every process)")
    return sorted(out)


def launch(sc: Scenario, out_dir: pathlib.Path, *, lockstep: bool, per_process: int = 1,
           config_file=None, ready_timeout: float = 60.0, access_control: bool | None = None,
           faults: list[tuple[float, str, str]] = (), tls_dir=None) -> dict:
    """Run the networked system; return what the post-processing needs.

    ``access_control`` (default: on unless a ``config_file`` is given) generates each
    process's credentials and access-control table from the graph
    (:mod:`transport.security`)."""
    run = f"{''.join(c if c.isalnum() else '-' for c in sc.name)[:40]}-{secrets.token_hex(3)}"
    groups = [list(range(s, min(s + per_process, sc.n))) for s in range(0, sc.n, per_process)]
    info = plan(sc, run, groups, lockstep, config_file, tls=tls_dir is not None)
    if access_control is None:
        access_control = config_file is None
    info["access_control"] = bool(access_control)
    info["tls"] = tls_dir is not None
    configs = {}
    if access_control or tls_dir is not None:
        if config_file is not None:
            raise ValueError("--zenoh-config excludes the generated access control and --tls: pass "
                             "--access-control off, or put them in your configuration")
        from transport.security import generate
        configs = generate(sc, run, info["processes"], out_dir, access_control=access_control, tls_dir=tls_dir)
    (out_dir / "logs").mkdir(parents=True, exist_ok=True)
    (out_dir / "reports").mkdir(exist_ok=True)
    scenario_file = out_dir / "scenario.json"
    scenario_file.write_text(json.dumps(sc.raw, indent=2) + "\n", encoding="utf-8")
    _write_json(out_dir / "run.json", info)

    stop = {"asked": False}

    def on_signal(signum, frame):
        stop["asked"] = True
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    procs: dict[str, subprocess.Popen] = {}
    wall0 = time.perf_counter()
    failed = None
    argvs: dict[str, list[str]] = {}
    (out_dir / "state").mkdir(exist_ok=True)       # the plant's snapshot and start mark
    started_file = out_dir / "state" / "plant-started.json"
    snapshot_file = out_dir / "state" / "plant-snapshot.npz"
    pending = list(faults)
    faulted: set[str] = set()             # processes a fault stopped: their exit is no failure
    lives: dict[str, int] = {}
    fault_log: list[dict] = []
    info["faults"] = fault_log

    def spawn(name, argv, suffix=""):
        log = open(out_dir / "logs" / f"{name}{suffix}.log", "w")
        procs[name] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                       preexec_fn=_die_with_parent, env={**os.environ, "PYTHONUNBUFFERED": "1", "NO_COLOR": "1"})
        log.close()

    def inject(action, name):
        p = procs[name]
        if action in ("kill", "term"):
            faulted.add(name)
            if p.poll() is None:
                p.send_signal(signal.SIGKILL if action == "kill" else signal.SIGTERM)
        else:                              # restart: a fresh process with the same arguments
            if p.poll() is None:
                p.kill()
            p.wait()
            lives[name] = lives.get(name, 0) + 1
            suffix = f"-restart{lives[name]}"
            argv = list(argvs[name])
            at = argv.index("--report") + 1           # the new lifetime reports apart
            argv[at] = str(out_dir / "reports" / f"{name}{suffix}.json")
            if name == "plant":
                argv += ["--resume", str(snapshot_file)]
            spawn(name, argv, suffix)
            faulted.discard(name)
            info["processes"][name].setdefault("restarts", []).append(procs[name].pid)
        fault_log.append({"action": action, "process": name, "wall_time": time.time()})

    try:
        for name, spec in info["processes"].items():
            argv = [sys.executable, "-m", "lab.cli", spec["role"], str(scenario_file), "--run", run,
                    "--report", str(out_dir / "reports" / f"{name}.json"),
                    "--expect", ",".join(spec["expect"]), "--ready-timeout", str(ready_timeout)]
            for ep in spec["listen"]:
                argv += ["--listen", ep]
            for ep in spec["connect"]:
                argv += ["--connect", ep]
            if config_file or name in configs:
                argv += ["--zenoh-config", str(configs.get(name, config_file))]
            if lockstep and spec["role"] != "recorder":
                argv.append("--lockstep")
            if spec["role"] == "controller":
                argv += ["--agent", ",".join(map(str, spec["agents"]))]
            if spec["role"] == "recorder":
                argv += ["--output", str(out_dir / "recording.msgpack")]
            if spec["role"] == "plant" and not lockstep:
                argv += ["--snapshot", str(snapshot_file), "--started", str(started_file)]
            argvs[name] = argv
            spawn(name, argv)
            spec["pid"] = procs[name].pid
        _write_json(out_dir / "run.json", info)
        # The run lasts as long as the plant: a controller that dies is the plant's to survive
        # (its watchdog falls back and counts); it is reported, and the status is 1.
        t_start = None
        while not stop["asked"]:
            if pending and t_start is None and started_file.exists():
                try:
                    t_start = json.loads(started_file.read_text())["wall_time"]
                except (ValueError, KeyError):
                    pass                          # being written
            while pending and t_start is not None and time.time() >= t_start + pending[0][0]:
                _, action, name = pending.pop(0)
                inject(action, name)
            code = procs["plant"].poll()
            if code is not None and "plant" not in faulted:
                if code != 0:
                    failed = f"plant exited with status {code}"
                break
            if code is not None and not any(a == "restart" and n == "plant" for _, a, n in pending):
                break                             # the plant was stopped for good: so is the run
            if procs["recorder"].poll() is not None and "recorder" not in faulted:
                failed = f"recorder exited early with status {procs['recorder'].returncode}"
                break
            if lockstep:                          # lockstep cannot go on without every follower
                dead = [n for n, p in procs.items() if p.poll() is not None]
                if dead:
                    failed = f"{dead[0]} exited early with status {procs[dead[0]].returncode}"
                    break
            time.sleep(0.05)
        if failed is None:
            dead = [n for n, p in procs.items() if n != "plant" and n not in faulted and p.poll() is not None]
            if dead:
                failed = f"{dead[0]} exited early with status {procs[dead[0]].returncode}"
        if not stop["asked"] and failed is None:
            time.sleep(0.3)                       # let the last telemetry reach the recorder
    finally:
        stopped = _stop_all(procs)
        for s, h in old.items():
            signal.signal(s, h)
        if fault_log:
            _write_json(out_dir / "run.json", info)      # with the faults and the restarted pids
    return {"run": run, "info": info, "wall_s": time.perf_counter() - wall0, "interrupted": stop["asked"],
            "failed": failed, "exit_codes": {n: p.returncode for n, p in procs.items()}, "stopped": stopped}


def _write_json(path: pathlib.Path, data: dict) -> None:
    """Replace ``path`` atomically: a reader never sees half a file."""
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _stop_all(procs: dict) -> dict:
    """SIGTERM everything still running, SIGKILL what is left after the grace period."""
    t0 = time.monotonic()
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + STOP_GRACE_S
    for p in procs.values():
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    stopped_s = time.monotonic() - t0          # until every child had exited or was due a SIGKILL
    killed = []
    for name, p in procs.items():
        if p.poll() is None:
            p.kill()
            p.wait()
            killed.append(name)
    return {"killed": killed, "stop_s": stopped_s}


def timing_summary(out_dir: pathlib.Path, info: dict) -> dict:
    """The timing telemetry of summary.json, from the reports each process left."""
    reports = {}
    for name in info["processes"]:
        path = out_dir / "reports" / f"{name}.json"
        if path.exists():
            reports[name] = json.loads(path.read_text(encoding="utf-8"))
    out = {"processes": {}, "rejected": {}, "edges": {}}
    for name, r in reports.items():
        t = r.get("timing", {})
        out["processes"][name] = {k: t.get(k) for k in ("deadline_miss_fraction", "jitter_p50_s", "jitter_p99_s",
                                                        "ticks_due", "ticks_run", "missed", "wall_s",
                                                        "started_wall")}
        if "steps" in r:
            out["processes"][name]["steps"] = r["steps"]
        out["rejected"][name] = r.get("rejected", {})
        for key, e in r.get("edges", {}).items():
            out["edges"][f"{name}<-{key}"] = {
                "age_p99_s": e["age_s"]["p99"], "network_p50_s": e["network_s"]["p50"],
                "network_p99_s": e["network_s"]["p99"], "waiting_p50_s": e["waiting_s"]["p50"],
                "waiting_p99_s": e["waiting_s"]["p99"], "samples": e["age_s"]["n"]}
    plant = reports.get("plant", {})
    out["sensor_to_command_latency_s"] = plant.get("sensor_to_command_latency_s")
    out["command_network_s"] = plant.get("command_network_s")
    out["fallback_ticks"] = plant.get("fallback_ticks")
    out["plant_ticks"] = plant.get("ticks")
    out["recorder_frames"] = reports.get("recorder", {}).get("frames")
    return out
