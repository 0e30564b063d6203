"""What a run of ``smdob run`` is made of: its plan (the content of run.json: who runs,
where it listens, what it connects to and subscribes to), the faults asked for, and each
process's command line."""

from __future__ import annotations

import pathlib
import sys

from transport import keys
from transport.session import free_port

from ..scenario import Scenario
from ..wiring import connect_one_way, group_name, subscriptions

FAULT_ACTIONS = ("kill", "term", "restart")


def run_id(sc: Scenario) -> str:
    """A fresh run id: the scenario's name in letters, digits and ``-`` (ASCII only:
    keys.check_run refuses other letters), cut to 40 characters, then 6 hex digits."""
    import secrets

    name = "".join(c if c.isascii() and c.isalnum() else "-" for c in sc.name)[:40]
    return f"{name}-{secrets.token_hex(3)}"


def plan(
    sc: Scenario,
    run: str,
    groups: list[list[int]],
    lockstep: bool,
    config_file=None,
    tls: bool = False,
    blocks=None,
    ros2: dict | None = None,
    listen: dict[str, str] | None = None,
) -> dict:
    """Who runs, where it listens, what it connects to and subscribes to: the content of run.json.
    ``tls``: TLS endpoints (``tls/localhost:PORT``, the name the certificates carry);
    ``blocks``: the block wire (:func:`smdob.wiring.block_layout`), None for a key per follower;
    ``ros2``: a ROS 2 bridge too (``smdob bridge ros2``), with these ROS 2 side options;
    ``listen``: each process's endpoint (a run spread over hosts), instead of a free loopback port."""
    procs = {"plant": {"role": "plant"}}
    for g in groups:
        procs[group_name([i + 1 for i in g])] = {"role": "controller", "agents": [i + 1 for i in g]}
    procs["recorder"] = {"role": "recorder"}
    if ros2 is not None:
        view = {"n": sc.n, "m": sc.m, "rate_hz": sc.rate_hz, "estimated": bool(sc.estimated)}
        procs["bridge"] = {"role": "bridge", "expect": ["plant"], "view": view, "ros2": dict(ros2)}
    for name, spec in procs.items():
        if listen is not None:
            spec["listen"] = [listen[name]]
        else:
            spec["listen"] = [f"tls/localhost:{free_port()}" if tls else f"tcp/127.0.0.1:{free_port()}"]
    connect_one_way(procs)
    controller_names = [f"controller-{i + 1}" for i in range(sc.n)]
    for name, spec in procs.items():
        if spec["role"] == "controller":
            own = {f"controller-{a}" for a in spec["agents"]}
            spec["expect"] = ["plant", "recorder", *[c for c in controller_names if c not in own]]
            spec["subscribed"] = {
                str(a): [k for k, _, _ in subscriptions(sc.graph, sc.estimated, run, a - 1)] for a in spec["agents"]
            }
            if blocks is not None:  # what comes in the blocks the process subscribes to
                spec["blocks"] = block_plan(run, blocks[name])
        elif spec["role"] != "bridge":
            spec["expect"] = [
                *(["plant"] if name != "plant" else []),
                *controller_names,
                *(["recorder"] if name == "plant" else []),
                *(["bridge"] if name == "plant" and "bridge" in procs else []),
            ]
    return {
        "run": run,
        "prefix": keys.prefix(run),
        "lockstep": lockstep,
        "wire": "agents" if blocks is None else "blocks",
        "scenario": sc.name,
        "zenoh_config": str(config_file) if config_file else None,
        "processes": procs,
    }


def block_plan(run: str, b) -> dict:
    """A controller process's blocks in run.json: each key it subscribes to or publishes, and
    the followers (from 1) whose samples it carries."""
    heard = {keys.group_states(run, b.name): [j + 1 for j in b.states]}
    heard.update({keys.group_estimates(run, src, b.name): [j + 1 for j in js] for src, js in b.est_in.items()})
    sent = {keys.group_cmds(run, b.name): [j + 1 for j in b.agents]}
    sent.update({keys.group_estimates(run, b.name, dst): [j + 1 for j in js] for dst, js in b.est_out.items()})
    return {"subscribed": heard, "published": sent, "leader": b.leader}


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
            raise ValueError(
                f"--fault {spec!r}: expected ACTION:PROCESS@SECONDS with ACTION one of "
                f"{', '.join(FAULT_ACTIONS)} and PROCESS one of {', '.join(sorted(names))}"
            )
        out.append((at, action, name))
    if out and lockstep:
        raise ValueError("--fault: faults need real time (lockstep waits for every process)")
    return sorted(out)


def command_line(
    name: str,
    spec: dict,
    run: str,
    out_dir: pathlib.Path,
    lockstep: bool,
    ready_timeout: float,
    config: str | None,
    blocks: int | None = None,
) -> list[str]:
    """The command line of one process of the run."""
    if spec["role"] == "bridge":  # its endpoints and configuration from run.json
        return bridge_command_line(name, out_dir, ready_timeout)
    argv = [
        sys.executable,
        "-m",
        "smdob.cli",
        spec["role"],
        str(out_dir / "scenario.json"),
        "--run",
        run,
        "--report",
        str(out_dir / "reports" / f"{name}.json"),
        "--expect",
        ",".join(spec["expect"]),
        "--ready-timeout",
        str(ready_timeout),
    ]
    for ep in spec["listen"]:
        argv += ["--listen", ep]
    for ep in spec["connect"]:
        argv += ["--connect", ep]
    if config:
        argv += ["--zenoh-config", config]
    if lockstep and spec["role"] != "recorder":
        argv.append("--lockstep")
    if blocks is not None and spec["role"] != "recorder":
        argv += ["--blocks", str(blocks)]
    if spec["role"] == "controller":
        argv += ["--agent", ",".join(map(str, spec["agents"]))]
        if not lockstep:  # what a restarted controller resumes from (Supervisor.inject)
            argv += ["--snapshot", str(out_dir / "state" / f"{name}-snapshot.bin")]
    if spec["role"] == "recorder":
        argv += ["--output", str(out_dir / "recording.msgpack")]
    if spec["role"] == "plant":  # its first tick marked: the launcher's end of the start
        argv += ["--started", str(out_dir / "state" / "plant-started.json")]
        if not lockstep:
            argv += ["--snapshot", str(out_dir / "state" / "plant-snapshot.bin")]
    return argv


def bridge_command_line(name: str, out_dir: pathlib.Path, ready_timeout: float, agent: int | None = None) -> list[str]:
    """``smdob bridge ros2 DIR/run.json`` (``name`` is ``bridge``), or with ``agent`` the relay
    of follower ``agent``'s commands from ROS 2, which runs as ``name``."""
    argv = [sys.executable, "-m", "smdob.cli", "bridge", "ros2" if agent is None else "ros2-command"]
    argv += [str(out_dir / "run.json"), "--report", str(out_dir / "reports" / f"{name}.json")]
    argv += ["--ready-timeout", str(ready_timeout)]
    return argv + ([] if agent is None else ["--agent", str(agent)])
