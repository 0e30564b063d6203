"""What each command does: load the scenario, run it, write and print what it produced."""

from __future__ import annotations

import math
import os
import pathlib
import sys
import warnings

import numpy as np

from ..scenario import ScenarioError, load
from .checks import block_wire, clocks_check, refuse_block_wire, watchdog_warning, wire_of
from .ros2 import ros2_options


def run_sim(scenario_path, overrides, out, figures=True, every="auto", mcap=False) -> int:
    from ..results.metrics import summarize
    from ..results.output import default_out_dir, table, write_run
    from ..results.trajectories import record_stride
    from ..sim.runner import simulate

    sc = load_quiet(scenario_path, overrides)
    if every != "auto":
        try:
            every = int(every)
        except ValueError:
            raise ScenarioError(f"--record-every {every}: expected a number of ticks or auto") from None
    try:
        stride = record_stride(sc, every)
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    if sc.network is not None and every not in ("auto", 1):
        raise ScenarioError(f"--record-every {every}: a [network] run records every tick (its record needs them)")
    out_dir = make_out(out or default_out_dir(sc))
    if sc.network is None or sc.clocks is not None:  # [clocks] with [network]: no network record
        tr = simulate(sc, stride)
        summary = summarize(sc, tr)
    else:  # [network]: the virtual network, impaired
        from ..sim.network import event_table, report, simulate_network

        tr, record = simulate_network(sc)
        summary = summarize(sc, tr)
        summary["network"] = report(sc, record)
    written = write_run(sc, tr, summary, out_dir, figures=figures)
    if mcap:
        from ..results.mcap_io import mcap_from_trajectories

        mcap_from_trajectories(sc, tr, out_dir / "recording.mcap", sim_run_id(sc))
        written.append(out_dir / "recording.mcap")
    if sc.network is not None and sc.clocks is None:  # the channels' logs and the samples each receiver used
        np.savez_compressed(out_dir / "network.npz", **event_table(record))
        written.append(out_dir / "network.npz")
    print(table(summary))
    print(f"wrote {out_dir}/: " + ", ".join(p.name for p in written))
    return 0


def expand_scenario(args) -> int:
    """``smdob scenario expand``: the explicit form of a scenario, as JSON."""
    import json

    from ..scenario.explicit import explicit_form

    sc = load_quiet(args.scenario, args.overrides)
    text = json.dumps(explicit_form(sc), indent=1) + "\n"
    if args.out is None:
        sys.stdout.write(text)
    else:
        try:
            args.out.write_text(text, encoding="utf-8")
        except OSError as exc:
            raise ScenarioError(f"--out {args.out}: cannot write ({exc.strerror})") from None
    edges = sc.graph.edges
    pinned = int(np.count_nonzero(sc.graph.pinning))
    print(f"{sc.name}: {sc.n} followers, {edges} edges, {pinned} pinned", file=sys.stderr)
    return 0


def make_out(out_dir: pathlib.Path) -> pathlib.Path:
    """Create the output folder before the run, so that a bad --out costs no run."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScenarioError(f"--out {out_dir}: cannot create the output folder ({exc.strerror})") from None
    return out_dir


def with_duration(args) -> list[str]:
    """The --set overrides, plus --duration as duration_s when given."""
    overrides = list(args.overrides)
    if getattr(args, "duration", None) is not None:
        overrides.append(f"duration_s={args.duration}")
    return overrides


def load_quiet(path, overrides):
    """Load a scenario; its warnings become ``smdob: warning:`` lines on stderr."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sc = load(path, overrides)
    for w in caught:
        print(f"smdob: warning: {w.message}", file=sys.stderr)
    return sc


def agents_of(text: str, n: int) -> list[int]:
    try:
        agents = [int(a) for a in text.split(",") if a.strip()]
    except ValueError:
        raise ScenarioError(f"--agent {text!r}: expected follower numbers such as 1 or 1,2") from None
    bad = [a for a in agents if not 1 <= a <= n]
    if not agents or bad:
        raise ScenarioError(f"--agent {text!r}: followers are numbered 1 to {n}")
    return [a - 1 for a in agents]


def agents_per_process(value, n: int, cores: int) -> int:
    """``--agents-per-process``: a number >= 1, or ``auto``: as many controller processes as
    cores (measured with 100 followers at 20 Hz on 2 cores: two processes of 50 held real
    time and tracked within 1.1x of smdob sim, one of 100 held it but lost the loop, four
    of 25 missed most deadlines), so ``ceil(n / cores)`` followers each."""
    if value == "auto":
        return max(1, -(-n // max(1, cores)))
    try:
        k = int(value)
    except (TypeError, ValueError):
        k = 0
    if k < 1:
        raise ScenarioError(f"--agents-per-process {value}: expected a number >= 1 or auto")
    return k


def run_process(args) -> int:
    from transport.usage import StartClock

    clock = StartClock(getattr(args, "nice_after_start", 0))  # its first mark: the interpreter and the imports so far
    clock.mark("imports")
    import zenoh

    from transport.node import Node
    from transport.security import LOG_FILTER

    zenoh.init_log_from_env_or(LOG_FILTER)  # to this process's log: refused peers, warnings
    sc = load_quiet(args.scenario, with_duration(args))
    clock.mark("scenario")
    controllers = [f"controller-{i + 1}" for i in range(sc.n)]
    if args.command == "plant":
        names = ["plant"]
    elif args.command == "controller":
        agents = agents_of(args.agent, sc.n)
        names = [f"controller-{i + 1}" for i in agents]
    else:
        names = ["recorder"]
    blocks = block_wire(args, sc, agents if args.command == "controller" else None)
    resumed = None
    if args.command == "controller" and args.resume and pathlib.Path(args.resume).exists():
        resumed = checked_snapshot(args, sc, agents)
    if args.expect is not None:
        expect = [e for e in args.expect.split(",") if e]
    else:  # by hand: the plant and every controller
        expect = [e for e in ["plant", *controllers] if e not in names]
    try:
        # real time polls at the tick (no Python in zenoh's threads); lockstep waits on arrivals
        mode = "callback" if getattr(args, "lockstep", False) else "poll"
        node = Node(names, args.run, args.listen, args.connect, args.zenoh_config, mode=mode)
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    except zenoh.ZError as exc:  # an endpoint taken, TLS files that are not keys: one line, not a traceback
        print(f"smdob {args.command}: its zenoh session did not open: {str(exc).split(' at /')[0]}", file=sys.stderr)
        return 1
    clock.mark("session")
    with node:
        node.install_signal_handlers()
        rc = run_role(args, sc, node, agents if args.command == "controller" else [], expect, clock, resumed, blocks)
    # Everything is written and the session closed; zenoh's native teardown at interpreter
    # exit takes most of a second more, which a run stopping in 2 s cannot spare.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)


def checked_snapshot(args, sc, agents: list[int]) -> dict:
    """The controller snapshot ``--resume`` names, refused in one line (status 2) unless
    this run's, these followers' and this scenario's."""
    from ..nodes.snapshots import SnapshotError, load_controller_snapshot, scenario_digest

    try:
        return load_controller_snapshot(args.resume, args.run, [a + 1 for a in agents], scenario_digest(sc.raw))
    except SnapshotError as exc:
        raise ScenarioError(str(exc)) from None


def run_role(args, sc, node, agents: list[int], expect: list[str], clock=None, resumed=None, blocks=None) -> int:
    """The process's own loop, until its run ends or it is stopped; its exit status."""
    if args.command == "plant":
        from ..nodes.plant import run_plant

        return run_plant(
            sc,
            node,
            lockstep=args.lockstep,
            ticks=sc.ticks,
            expect=expect,
            report_path=args.report,
            ready_timeout=args.ready_timeout,
            snapshot=args.snapshot,
            resume=args.resume,
            started=args.started,
            blocks=blocks,
        )
    if args.command == "controller":
        from ..nodes.controller import run_controllers

        return run_controllers(
            sc,
            node,
            agents,
            lockstep=args.lockstep,
            expect=expect,
            report_path=args.report,
            ready_timeout=args.ready_timeout,
            clock=clock,
            snapshot=args.snapshot,
            resumed=resumed,
            blocks=blocks,
            pil=getattr(args, "pil", None),
            pil_link=getattr(args, "pil_link", "ethernet"),
            pil_nice=getattr(args, "pil_nice", 0),
        )
    from ..nodes.recorder import run_recorder

    return run_recorder(node, args.output, expect=expect, report_path=args.report, ready_timeout=args.ready_timeout)


def _launch(args, sc, out_dir) -> dict:
    """The run's processes, started, faulted and stopped as ``args`` say (smdob.nodes.launcher)."""
    from ..nodes.launcher import launch
    from ..nodes.outside import parse_external
    from ..nodes.plan import parse_faults

    acl = None if getattr(args, "access_control", None) is None else args.access_control == "on"
    try:
        faults = parse_faults(getattr(args, "fault", []), sc, args.agents_per_process, args.lockstep)
        external = parse_external(getattr(args, "external", ""), sc.n, args.agents_per_process, args.lockstep)
        return launch(
            sc,
            out_dir,
            lockstep=args.lockstep,
            per_process=args.agents_per_process,
            config_file=args.zenoh_config,
            access_control=acl,
            faults=faults,
            tls_dir=getattr(args, "tls", None),
            external=external,
            wire=wire_of(args),
            ready_timeout=getattr(args, "ready_timeout", 60.0),
            ros2=ros2_options(args),
            pil=getattr(args, "pil", None),
            pil_link=getattr(args, "pil_link", "ethernet"),
            **{k: getattr(args, k) for k in ("restart_from",) if hasattr(args, k)},
        )
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None


def run_networked(args) -> int:
    from ..nodes.reports import REAL_TIME_MISS_LIMIT, clocks_summary, timing_summary
    from ..results.metrics import summarize
    from ..results.output import default_out_dir, table, write_run
    from ..results.replay import trajectories_from_recording

    sc = load_quiet(args.scenario, with_duration(args))
    ready = getattr(args, "ready_timeout", 60.0)
    if not (math.isfinite(ready) and ready > 0):
        raise ScenarioError(f"--ready-timeout: expected a positive number of seconds, got {ready:g}")
    ros2_options(args)  # a bad ROS 2 option: one line, before anything is written
    per_process = agents_per_process(args.agents_per_process, sc.n, os.cpu_count() or 1)
    args.agents_per_process = clocks_check(sc, per_process, args.lockstep, args.agents_per_process == "auto")
    if sc.network is not None and args.lockstep:
        raise ScenarioError(
            "--lockstep: a [network] table needs real time (lockstep waits for every message); "
            "use smdob sim for the impaired network in virtual time"
        )
    if getattr(args, "wire", "auto") == "blocks":
        refuse_block_wire("--wire blocks", False, sc.network is not None)  # lockstep: wire_of, at launch
    if sc.network is not None and args.agents_per_process > 1:
        raise ScenarioError(
            "--agents-per-process: a [network] table needs one follower per process (each link has its own delay line)"
        )
    if getattr(args, "pil", None) is not None:
        from .firmware import pil_scenario

        sc = pil_scenario(args, sc, lambda rate: load_quiet(args.scenario, [*with_duration(args), rate]))
    if not args.lockstep and (warning := watchdog_warning(sc)) is not None:
        print(f"smdob: warning: {warning}", file=sys.stderr)
    out_dir = make_out(args.out or default_out_dir(sc))
    result = _launch(args, sc, out_dir)
    recording = out_dir / "recording.msgpack"
    if result["failed"] and not result["started"]:  # nothing ran: no summary to give
        print(f"smdob: {result['failed']}; see {out_dir}/logs/", file=sys.stderr)
        return 1
    if not recording.exists():
        print(
            f"smdob: no recording was made ({result['failed'] or 'interrupted'}); see {out_dir}/logs/", file=sys.stderr
        )
        return 1
    decoded: list = []  # kept for the MCAP writer
    tr, stats = trajectories_from_recording(
        sc, recording, sc.ticks, wall_s=result["wall_s"], run=result["run"], keep=decoded
    )
    from ..results.mcap_io import mcap_from_messages

    stats["mcap_messages"] = mcap_from_messages(sc, decoded, out_dir / "recording.mcap", result["run"])
    del decoded
    summary = summarize(sc, tr)
    summary["transport"] = {
        "mode": "lockstep" if args.lockstep else "real-time",
        "run": result["run"],
        "processes": sum("pid" in spec for spec in result["info"]["processes"].values()),  # those started
        "interrupted": result["interrupted"],
        "failed": result["failed"],
        "exit_codes": result["exit_codes"],
        "killed": result["stopped"]["killed"],
        "stop_s": result["stopped"]["stop_s"],
        "recording": stats,
    }
    summary["timing"] = timing_summary(out_dir, result["info"])
    summary["real_time_ok"] = summary["timing"]["real_time_ok"]
    summary.update(clocks_summary(sc, out_dir, result["info"], args.lockstep))
    written = write_run(sc, tr, summary, out_dir, figures=not args.no_figures)
    print(table(summary))
    print(f"wrote {out_dir}/: run.json, recording.msgpack, recording.mcap, " + ", ".join(p.name for p in written))
    if summary["real_time_ok"] is False:
        t = summary["timing"]
        print(
            f"smdob: warning: real time did not hold at {sc.rate_hz:g} Hz: {t['worst_process']} missed "
            f"{100 * t['worst_miss_fraction']:.1f} % of its deadlines (more than {100 * REAL_TIME_MISS_LIMIT:g} %); "
            "the figures describe a slower, irregular loop (try a lower controller.rate_hz)",
            file=sys.stderr,
        )
    if result["failed"]:
        print(f"smdob: {result['failed']}; see {out_dir}/logs/", file=sys.stderr)
        return 1
    return 130 if result["interrupted"] else 0


def sim_run_id(sc) -> str:
    """The run id of a virtual-time run's keys (``smdob sim --mcap``): the scenario's name."""
    import re

    name = re.sub(r"[^A-Za-z0-9_-]", "-", str(sc.name))[:60] or "run"
    return f"{name}-sim"


def run_replay(args) -> int:
    """``smdob replay``: a recording (MCAP or the recorder's msgpack) to its summary and figures."""
    from ..results.metrics import summarize
    from ..results.output import table, write_run
    from ..results.replay import trajectories_from_mcap, trajectories_from_recording

    path = args.recording
    if path.is_dir():
        path = path / "recording.mcap" if (path / "recording.mcap").exists() else path / "recording.msgpack"
    if not path.is_file():
        raise ScenarioError(f"{args.recording}: no recording.mcap or recording.msgpack there")
    scenario = args.scenario or path.parent / "scenario.json"
    if not scenario.is_file():
        raise ScenarioError(f"{scenario}: no scenario file (give --scenario)")
    sc = load_quiet(scenario, [])
    if path.suffix == ".mcap":
        tr, stats = trajectories_from_mcap(sc, path, sc.ticks)
    else:
        tr, stats = trajectories_from_recording(sc, path, sc.ticks)
    if stats["frames"] == 0:
        raise ScenarioError(f"{path}: no message of a run in it")
    summary = summarize(sc, tr)
    summary["replay"] = {"recording": path.name, **stats}
    out_dir = make_out(args.out or path.parent / "replay")
    written = write_run(sc, tr, summary, out_dir, figures=not args.no_figures)
    print(table(summary))
    print(f"replayed {path.name} ({stats['frames']} messages); wrote {out_dir}/: " + ", ".join(p.name for p in written))
    return 0


def run_monitor_command(args) -> int:
    """``smdob monitor RUN_JSON``: see :mod:`smdob.nodes.monitor`."""
    from ..nodes.monitor import run_monitor

    path = args.run_json / "run.json" if args.run_json.is_dir() else args.run_json
    if not path.is_file():
        raise ScenarioError(f"{args.run_json}: no run.json (give the run's folder or its run.json)")
    return run_monitor(path, once=args.once, plain_every=args.every if args.plain else None, timeout=args.timeout)
