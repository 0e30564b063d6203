"""``smdob run``: the plant, one controller process per follower and the recorder, over zenoh.

Each process is a fresh interpreter (``python -m smdob.cli ROLE ...``, never a fork: zenoh
sessions are not fork-safe) that listens on its own loopback endpoint and connects to
every other one.  ``DIR/run.json`` is written before anything starts; at the end the
recording becomes the same outputs as ``smdob sim``.  Ctrl-C or SIGTERM stops every
process within 2 s (SIGTERM, then SIGKILL after 1.5 s) and the recording made so far
is still turned into outputs.
"""

from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

from transport.security import generate

from ..scenario import Scenario
from ..wiring import block_layout, flows, groups_of
from . import bytecode
from .outside import join_info, monitor_view
from .pil import pil_argv, pil_groups
from .plan import bridge_command_line, command_line, plan, run_id
from .progress import RunProgress
from .spawn import spawn_logged

STOP_GRACE_S = 1.5
HANDSHAKE_TIMED_OUT = 3  # a node's exit status when the others did not join in time (Node.handshake_failed)
# The run's processes run this much nicer than the launcher; a restarted controller starts at
# the launcher's priority and steps down to theirs at its first command (or after a second of
# ticks without one).  On a host whose cores the running processes fill, the new process
# otherwise starts on what they leave (at 1 kHz on 2 cores its imports take about 3x as long
# as alone), and the lowest niceness gives it the most room (smdob bench --restart measures
# its start phase by phase).  The price: a program
# started beside a run at the default priority goes ahead of the run's processes (none needs
# privileges; a negative one would).
RUN_NICE = 19


def launch(
    sc: Scenario,
    out_dir: pathlib.Path,
    *,
    lockstep: bool,
    per_process: int = 1,
    config_file=None,
    ready_timeout: float = 60.0,
    access_control: bool | None = None,
    faults: list[tuple[float, str, str]] = (),
    tls_dir=None,
    external: list[int] = (),
    restart_from: str = "snapshot",
    wire: str = "agents",
    ros2: dict | None = None,
    pil: int | None = None,
    pil_link: str = "ethernet",
) -> dict:
    """Run the networked system; return what the post-processing needs.

    ``access_control`` (default: on unless a ``config_file`` is given) generates each
    process's credentials and access-control table from the graph
    (:mod:`transport.security`, with the flows of :func:`smdob.wiring.flows`).  ``ros2``: the
    ROS 2 side's options, for the bridge and the command relays (:func:`_mark_ros2`)."""
    run = run_id(sc)
    groups = pil_groups(groups_of(sc.n, per_process), pil)
    if wire == "blocks" and (lockstep or external):
        raise ValueError("--wire blocks: needs real time and no --external (an outside agent speaks per follower)")
    blocks = block_layout(sc.graph, sc.estimated, groups) if wire == "blocks" else None
    info = plan(sc, run, groups, lockstep, config_file, tls=tls_dir is not None, blocks=blocks, ros2=ros2)
    # the monitor's place (smdob monitor): credentials and read-only rights, connecting to
    # every process; not one of the run's processes (nobody starts it, expects it or waits)
    everyone = [ep for p in info["processes"].values() for ep in p["listen"]]
    monitor = {"role": "monitor", "listen": [], "connect": everyone}
    if access_control is None:
        access_control = config_file is None
    info["access_control"] = bool(access_control)
    info["restart_from"] = restart_from  # a restarted controller: its snapshot, or scratch
    info["tls"] = tls_dir is not None
    configs = {}
    if access_control or tls_dir is not None:
        if config_file is not None:
            raise ValueError(
                "--zenoh-config excludes the generated access control and --tls: pass "
                "--access-control off, or put them in your configuration"
            )
        secured = {**info["processes"], "monitor": monitor}  # generate() gives each its zid
        configs = generate(
            run, secured, flows(sc.graph, sc.estimated, run, secured, blocks), out_dir, access_control=access_control,
            tls_dir=tls_dir,
        )  # fmt: skip
    for sub in ("logs", "reports", "state"):  # state: the snapshots and the plant's start mark
        (out_dir / sub).mkdir(parents=True, exist_ok=True)
    for old in (out_dir / "state").glob("*-snapshot.bin"):  # an earlier run's, in a reused --out
        old.unlink()
    (out_dir / "scenario.json").write_text(json.dumps(sc.raw, indent=2) + "\n", encoding="utf-8")
    _mark_outside(sc, info, external, monitor, configs, config_file, out_dir)
    _mark_ros2(info, external, configs, config_file)
    write_json(out_dir / "run.json", info)
    argvs = {
        name: command_line(
            name,
            spec,
            run,
            out_dir,
            lockstep,
            ready_timeout,
            str(configs.get(name, config_file)) if (config_file or name in configs) else None,
            per_process if blocks is not None else None,
        )
        for name, spec in info["processes"].items()
        if not spec.get("external")
    }
    if pil is not None:  # the follower's controller process bridges to its firmware
        extra = pil_argv(sc, info, pil, pil_link, external, blocks, faults, out_dir, RUN_NICE)
        argvs[f"controller-{pil}"] += extra
    argvs.update(_relays(info, out_dir, ready_timeout))
    bytecode.refresh()  # every process, and a restarted one, then reads the modules compiled
    return Supervisor(out_dir, info, argvs, lockstep, faults, sc.duration_s, ready_timeout).run()


def _mark_ros2(info, external, configs, config_file) -> None:
    """With a bridge (``smdob run --ros2``, :mod:`smdob.nodes.ros2_bridge`): its configuration in
    run.json, and the external followers whose commands come from ROS 2, whose relays
    (:mod:`smdob.nodes.ros2_command`) are started as them; the bridge does not publish those."""
    bridge = info["processes"].get("bridge")
    if bridge is None:
        return
    config = configs.get("bridge", config_file)
    bridge["zenoh_config"] = str(config) if config else None
    bridge["ros2_commands"] = list(external)  # published by ROS 2 nodes
    for a in external:
        info["processes"][f"controller-{a}"]["ros2_relay"] = True


def _relays(info, out_dir, ready_timeout) -> dict[str, list[str]]:
    """The command lines of the ROS 2 command relays, as the controllers they stand for."""
    procs = info["processes"].items()
    return {
        n: bridge_command_line(n, out_dir, ready_timeout, agent=s["agents"][0]) for n, s in procs if s.get("ros2_relay")
    }


def _mark_outside(sc, info, external, monitor, configs, config_file, out_dir) -> None:
    """run.json's ``external`` (what joining as each outside controller needs, also printed)
    and ``monitor`` (what ``smdob monitor`` needs)."""
    for a in external:  # planned and secured like the others; nothing started for it
        name = f"controller-{a}"
        info["processes"][name]["external"] = True
        joining = join_info(sc, info, a, configs.get(name), out_dir / "scenario.json")
        info.setdefault("external", {})[name] = joining
        print(
            f"smdob: {name} is left to an outside process (run.json, external.{name}): run {info['run']}, "
            f"listen {joining['listen'][0]}, connect {', '.join(joining['connect'])}, zenoh id {joining['zid']}, "
            f"configuration {joining['zenoh_config']}",
            flush=True,
        )
    mon_config = configs.get("monitor", config_file)
    info["monitor"] = {
        "connect": monitor["connect"],
        "zid": monitor.get("zid"),
        "zenoh_config": str(mon_config) if mon_config else None,
        "scenario": str(out_dir / "scenario.json"),
        "view": monitor_view(sc),
    }


class Supervisor:
    """Starts the processes of a run, injects its faults, watches it end, and stops it."""

    def __init__(
        self,
        out_dir: pathlib.Path,
        info: dict,
        argvs: dict[str, list[str]],
        lockstep: bool,
        faults,
        duration_s=None,
        ready_timeout: float = 60.0,
    ):
        self.out_dir, self.info, self.argvs, self.lockstep = out_dir, info, argvs, lockstep
        self.progress = RunProgress.on_terminal(duration_s)
        self.procs: dict[str, subprocess.Popen] = {}
        self.pending = list(faults)
        self.faulted: set[str] = set()  # processes a fault stopped: their exit is no failure
        self.lives: dict[str, int] = {}
        self.fault_log: list[dict] = []
        info["faults"] = self.fault_log
        self.asked = False  # a SIGINT or SIGTERM came
        self.ready_timeout = ready_timeout  # the processes' handshake timeout (their --ready-timeout)

    def run(self) -> dict:
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        wall0 = time.perf_counter()
        failed = None
        try:
            for name, spec in self.info["processes"].items():
                if spec.get("external") and not spec.get("ros2_relay"):
                    continue  # an outside process joins as it
                self.spawn(name, self.argvs[name], nice=0 if spec.get("pil") else RUN_NICE)
                spec["pid"] = self.procs[name].pid
            write_json(self.out_dir / "run.json", self.info)
            self.say_who_joins()
            failed = self.watch()
            if not self.asked and failed is None:
                time.sleep(0.3)  # let the last telemetry reach the recorder
        finally:
            if self.progress is not None:
                self.progress.stop()
            stopped = stop_all(self.procs)
            for s, h in old.items():
                signal.signal(s, h)
            if self.fault_log:
                write_json(self.out_dir / "run.json", self.info)  # with the faults and the restarted pids
        return {
            "run": self.info["run"],
            "info": self.info,
            "wall_s": time.perf_counter() - wall0,
            "interrupted": self.asked,
            "failed": failed,
            "started": (self.out_dir / "state" / "plant-started.json").exists(),
            "exit_codes": {n: p.returncode for n, p in self.procs.items()},
            "stopped": stopped,
        }

    def _on_signal(self, signum, frame):
        self.asked = True

    def spawn(self, name: str, argv: list[str], suffix: str = "", env: dict | None = None, nice: int = 0) -> None:
        self.procs[name] = spawn_logged(argv, self.out_dir / "logs" / f"{name}{suffix}.log", env, nice)

    def rejoin(self, name: str) -> list[str]:
        """The endpoints a restarted ``name`` connects to besides its own list: those of the
        processes after it in the plan, whose connectors would otherwise find it only at their
        next retry (up to a second apart after a long outage; a restarted controller's handshake
        took 0.12 s of its start, median, waiting for them).  Both sides then open at most once
        per pair, at the restart."""
        procs = self.info["processes"]
        later = list(procs)[list(procs).index(name) + 1 :]
        return [ep for other in later for ep in procs[other].get("listen", [])]

    def inject(self, action: str, name: str) -> None:
        p = self.procs[name]
        if action in ("kill", "term"):
            self.faulted.add(name)
            if p.poll() is None:
                p.send_signal(signal.SIGKILL if action == "kill" else signal.SIGTERM)
        else:  # restart: a fresh process with the same arguments
            if p.poll() is None:
                p.kill()
            p.wait()
            self.lives[name] = self.lives.get(name, 0) + 1
            suffix = f"-restart{self.lives[name]}"
            argv = list(self.argvs[name])
            at = argv.index("--report") + 1  # the new lifetime reports apart
            argv[at] = str(self.out_dir / "reports" / f"{name}{suffix}.json")
            if name == "plant":
                argv += ["--resume", str(self.out_dir / "state" / "plant-snapshot.bin")]
            argv += [arg for ep in self.rejoin(name) for arg in ("--connect", ep)]
            nice = RUN_NICE
            if name != "plant" and name != "recorder":  # a controller: bridged or from scratch
                if self.info.get("restart_from") == "snapshot":
                    argv += ["--resume", argv[argv.index("--snapshot") + 1]]
                argv += ["--nice-after-start", str(RUN_NICE)]  # ahead of the others until it commands
                nice = 0
            self.spawn(name, argv, suffix, nice=nice)
            self.faulted.discard(name)
            self.info["processes"][name].setdefault("restarts", []).append(self.procs[name].pid)
        entry = {"action": action, "process": name, "wall_time": time.time()}
        self.fault_log.append(entry)

    def watch(self) -> str | None:
        """Until the run ends: inject the faults when due; returns why it failed, or None.
        The run lasts as long as the plant: a controller that dies is the plant's to survive
        (its watchdog falls back and counts); it is reported, and the status is 1."""
        started_file = self.out_dir / "state" / "plant-started.json"
        procs, t_start = self.procs, None
        while not self.asked:
            if t_start is None and started_file.exists():  # the plant's first tick: faults count from it
                try:
                    t_start = json.loads(started_file.read_text())["wall_time"]
                except (ValueError, KeyError):
                    pass  # being written
            if self.progress is not None and t_start is not None:
                self.progress.at(time.time() - t_start)
            while self.pending and t_start is not None and time.time() >= t_start + self.pending[0][0]:
                at, action, name = self.pending.pop(0)
                self.inject(action, name)
                self.fault_log[-1]["late_s"] = round(self.fault_log[-1]["wall_time"] - (t_start + at), 4)
            if t_start is None and not started_file.exists() and (why := self.start_failed()) is not None:
                return why
            code = procs["plant"].poll()
            if code is not None and "plant" not in self.faulted:
                return f"plant exited with status {code}" if code != 0 else self._dead_early()
            if code is not None and not any(a == "restart" and n == "plant" for _, a, n in self.pending):
                return self._dead_early()  # the plant was stopped for good: so is the run
            if procs["recorder"].poll() is not None and "recorder" not in self.faulted:
                return f"recorder exited early with status {procs['recorder'].returncode}"
            if self.lockstep:  # lockstep cannot go on without every follower
                dead = [n for n, p in procs.items() if p.poll() is not None]
                if dead:
                    return f"{dead[0]} exited early with status {procs[dead[0]].returncode}"
            # sleep to the next fault when it is due sooner than the next look: a fault's time
            # is part of the experiment (a restart 0.1 s after its kill must not come at 0.15 s)
            due = self.pending[0][0] + t_start - time.time() if self.pending and t_start is not None else 0.05
            time.sleep(min(0.05, max(0.0, due)))
        return self._dead_early()

    def say_who_joins(self) -> None:
        """The processes the run waits for that the launcher did not start, named at once:
        until they join, nothing ticks."""
        outside = [n for n, spec in self.info["processes"].items() if spec.get("external")]
        if outside:
            print(
                f"smdob: waiting up to {self.ready_timeout:g} s (--ready-timeout) for {', '.join(outside)} "
                f"to join: an outside process runs {'them' if len(outside) > 1 else 'it'} (run.json, external)",
                file=sys.stderr,
                flush=True,
            )

    def start_failed(self) -> str | None:
        """Before the plant's first tick, why the start failed: a process whose handshake
        timed out (status 3; its report names whom it saw), naming who never joined, or one
        that exited otherwise, which the others would wait for in vain."""
        for name, p in self.procs.items():
            code = p.poll()
            if code is None or name in self.faulted:
                continue
            if code != HANDSHAKE_TIMED_OUT:
                return f"{name} exited with status {code} before the run started"
            report = _read_json(self.out_dir / "reports" / f"{name}.json")
            expect = self.info["processes"][name].get("expect", [])
            missing = [n for n in expect if n not in report.get("seen", expect)]
            outside = [n for n in missing if self.info["processes"].get(n, {}).get("external")]
            who = ", ".join(f"{n} (outside)" if n in outside else n for n in missing) or "a process"
            return f"the start-up handshake timed out after {self.ready_timeout:g} s: {who} never joined"
        return None

    def _dead_early(self) -> str | None:
        dead = [n for n, p in self.procs.items() if n != "plant" and n not in self.faulted and p.poll() is not None]
        return f"{dead[0]} exited early with status {self.procs[dead[0]].returncode}" if dead else None


def _read_json(path: pathlib.Path) -> dict:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def write_json(path: pathlib.Path, data: dict) -> None:
    """Replace ``path`` atomically: a reader never sees half a file."""
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def stop_all(procs: dict) -> dict:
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
    stopped_s = time.monotonic() - t0  # until every child had exited or was due a SIGKILL
    killed = []
    for name, p in procs.items():
        if p.poll() is None:
            p.kill()
            p.wait()
            killed.append(name)
    return {"killed": killed, "stop_s": stopped_s}
