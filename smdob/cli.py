"""``smdob``: the command line.  ``sim`` runs a scenario in virtual time, ``run`` as
processes over zenoh (``plant``, ``controller`` and ``recorder`` are those processes),
``demo`` the paper's Section 4 over zenoh, ``bench`` the benchmarks.

A bad scenario or argument is one line on stderr and exit status 2, never a traceback.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import sys
import warnings

import numpy as np

from .scenario import ScenarioError, load
from .sweep.grid import SweepOptions

PAPER = pathlib.Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"


class _Parser(argparse.ArgumentParser):
    def error(self, message):                      # argparse's own exit code is 2 as well
        self.exit(2, f"smdob: {message}\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="smdob", description="Multi-agent tracking with sliding-mode disturbance observers")
    sub = p.add_subparsers(dest="command", required=True)
    _add_sim(sub)
    _add_run(sub)
    _add_sweep(sub)
    _add_processes(sub)
    _add_bench(sub)
    return p


def _add_sim(sub) -> None:
    sim = sub.add_parser("sim", help="run a scenario in virtual time")
    sim.add_argument("scenario", help="scenario file (TOML)")
    sim.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="override a dotted scenario key with a TOML value (repeatable)")
    sim.add_argument("--out", type=pathlib.Path, help="output folder (default: under runs/)")
    sim.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    demo = sub.add_parser("demo", help="run the paper's Section 4 scenario over zenoh and draw Figures 2-6")
    demo.add_argument("--out", type=pathlib.Path, help="output folder (default: under runs/)")
    demo.add_argument("--in-process", action="store_true",
                      help="in one process, in virtual time (smdob sim), instead of six processes over zenoh")


def _add_run(sub) -> None:
    run = sub.add_parser("run", help="run the plant, one controller process per follower and the recorder over zenoh")
    run.add_argument("scenario")
    run.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    run.add_argument("--lockstep", action="store_true", help="tick k of the plant waits for tick k's commands")
    run.add_argument("--duration", type=float, help="seconds (default: the scenario's duration_s)")
    run.add_argument("--out", type=pathlib.Path, help="output folder (default: under runs/)")
    run.add_argument("--agents-per-process", type=int, default=1, metavar="K",
                     help="followers hosted by each controller process (default 1)")
    run.add_argument("--zenoh-config", help="a zenoh json5 configuration for every process")
    run.add_argument("--fault", action="append", default=[], metavar="ACTION:PROCESS@SECONDS",
                     help="inject a fault, seconds after the plant's first tick: kill (SIGKILL), term "
                          "(SIGTERM) or restart, e.g. kill:controller-2@2 restart:controller-2@2.5 (repeatable)")
    run.add_argument("--tls", metavar="DIR", help="mutual TLS between the processes, with DIR/ca.pem, "
                     "DIR/node.key and DIR/node.pem (a certificate for localhost)")
    run.add_argument("--access-control", choices=("on", "off"),
                     help="generated credentials and access control from the graph (default: on, "
                          "unless --zenoh-config is given)")
    run.add_argument("--no-figures", action="store_true")


def _add_sweep(sub) -> None:
    D = SweepOptions                               # its defaults are the command line's
    sw = sub.add_parser("sweep", help="tracking under a grid of network delays and drop rates, in virtual time")
    sw.add_argument("scenario")
    sw.add_argument("--delay-ms", default=D.delay_ms, help="delays to sweep, ms (default 0,5,10,20,50)")
    sw.add_argument("--drop", default=D.drop, help="drop rates to sweep (default 0,0.1,0.2,0.4)")
    sw.add_argument("--jitter-ms", default=D.jitter_ms, help="uniform jitters to sweep, ms (default 0)")
    sw.add_argument("--seeds", type=int, default=D.seeds, help="network seeds per point (default 3)")
    sw.add_argument("--seed0", type=int, default=D.seed0, help="first network seed (default 0)")
    sw.add_argument("--protocols", help="comma-separated: theorem11,theorem7,none (default: the scenario's)")
    sw.add_argument("--channels", help="channels the impairment applies to (default: all four)")
    sw.add_argument("--jobs", type=int, help="worker processes (default: one per core)")
    sw.add_argument("--threshold", type=float, help="tail tracking RMS that counts as failure")
    sw.add_argument("--threshold-factor", type=float, default=D.threshold_factor,
                    help="without --threshold: this times the ideal network's error (default 2)")
    sw.add_argument("--bisect-steps", type=int, default=D.bisect_steps, help="bisection steps per threshold (default 6)")
    sw.add_argument("--no-thresholds", action="store_true", help="skip the bisection")
    sw.add_argument("--transport", choices=("virtual", "zenoh"), default=D.transport,
                    help="zenoh: also run --zenoh-points over real processes, next to their virtual twins")
    sw.add_argument("--zenoh-points", default=D.zenoh_points, metavar="DELAY:DROP[,...]",
                    help="grid points for --transport zenoh (default: the middle of the grid)")
    sw.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    sw.add_argument("--out", type=pathlib.Path, help="output folder (default: under runs/)")
    sw.add_argument("--no-figures", action="store_true")


def _add_processes(sub) -> None:
    for role, text in (("plant", "the plant simulator process"), ("controller", "a follower's controller process"),
                       ("recorder", "the recorder process")):
        q = sub.add_parser(role, help=text)
        q.add_argument("scenario")
        q.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
        q.add_argument("--run", default="local", help="run id: the keys are smdob/<run>/... (default: local)")
        q.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                       help="zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447")
        q.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="zenoh endpoint to connect to")
        q.add_argument("--zenoh-config", help="a zenoh json5 configuration (routers, TLS, other hosts)")
        q.add_argument("--expect", help="comma-separated process names to wait for before starting")
        q.add_argument("--ready-timeout", type=float, default=60.0)
        q.add_argument("--report", help="write this process's timing report (JSON) here at exit")
        if role != "recorder":
            q.add_argument("--lockstep", action="store_true")
        if role == "plant":
            q.add_argument("--duration", type=float, help="seconds (default: the scenario's duration_s)")
            q.add_argument("--snapshot", help="save the plant's state to this file every 0.1 s of run")
            q.add_argument("--resume", help="start from this snapshot (if it exists) instead of the initial state")
            q.add_argument("--started", help="write this file at the first tick (wall time, tick)")
        if role == "controller":
            q.add_argument("--agent", required=True, help="follower number(s), from 1: 1 or 1,2")
        if role == "recorder":
            q.add_argument("--output", required=True, help="recording file to append to")


def _add_bench(sub) -> None:
    bench = sub.add_parser("bench", help="benchmark against the straightforward baseline")
    bench.add_argument("--repeat", type=int, default=5, help="timed runs per measurement (median)")
    bench.add_argument("--quick", action="store_true", help="a 3 s scenario instead of 30 s, for smoke tests")
    bench.add_argument("--network", action="store_true",
                       help="the real-time runs over zenoh at 1 kHz and 100 Hz beside their baselines")
    bench.add_argument("--seconds", type=float, default=10.0, help="duration of each --network run")
    bench.add_argument("--soak", action="store_true",
                       help="the paper scenario in real time for --minutes, memory and deadline misses over time")
    bench.add_argument("--minutes", type=float, default=10.0, help="length of the --soak run (default 10)")
    bench.add_argument("--sweep", action="store_true",
                       help="the impaired virtual network: one run against its baselines, and the 60-run grid")


def _sweep_options(args) -> SweepOptions:
    names = [f.name for f in dataclasses.fields(SweepOptions)]
    opts = {name: getattr(args, name) for name in names}
    opts["scenario"], opts["overrides"] = str(args.scenario), tuple(args.overrides)
    opts["out"] = None if args.out is None else str(args.out)
    return SweepOptions(**opts)


def _run(scenario_path, overrides, out, figures=True) -> int:
    from .results.metrics import summarize
    from .results.output import default_out_dir, table, write_run
    from .sim.runner import simulate

    sc = _load_quiet(scenario_path, overrides)
    out_dir = _make_out(out or default_out_dir(sc))
    if sc.network is None:
        tr = simulate(sc)
        summary = summarize(sc, tr)
    else:                                       # [network]: the virtual network, impaired
        from .sim.network import event_table, report, simulate_network
        tr, record = simulate_network(sc)
        summary = summarize(sc, tr)
        summary["network"] = report(sc, record)
    written = write_run(sc, tr, summary, out_dir, figures=figures)
    if sc.network is not None:                  # the channels' logs and the samples each receiver used
        np.savez_compressed(out_dir / "network.npz", **event_table(record))
        written.append(out_dir / "network.npz")
    print(table(summary))
    print(f"wrote {out_dir}/: " + ", ".join(p.name for p in written))
    return 0


def _make_out(out_dir: pathlib.Path) -> pathlib.Path:
    """Create the output folder before the run, so that a bad --out costs no run."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScenarioError(f"--out {out_dir}: cannot create the output folder ({exc.strerror})") from None
    return out_dir


def _with_duration(args) -> list[str]:
    """The --set overrides, plus --duration as duration_s when given."""
    overrides = list(args.overrides)
    if getattr(args, "duration", None) is not None:
        overrides.append(f"duration_s={args.duration}")
    return overrides


def _load_quiet(path, overrides):
    """Load a scenario; its warnings become ``smdob: warning:`` lines on stderr."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sc = load(path, overrides)
    for w in caught:
        print(f"smdob: warning: {w.message}", file=sys.stderr)
    return sc


def _agents(text: str, n: int) -> list[int]:
    try:
        agents = [int(a) for a in text.split(",") if a.strip()]
    except ValueError:
        raise ScenarioError(f"--agent {text!r}: expected follower numbers such as 1 or 1,2") from None
    bad = [a for a in agents if not 1 <= a <= n]
    if not agents or bad:
        raise ScenarioError(f"--agent {text!r}: followers are numbered 1 to {n}")
    return [a - 1 for a in agents]


def _node(args) -> int:
    import zenoh

    from transport.node import Node
    from transport.security import LOG_FILTER

    zenoh.init_log_from_env_or(LOG_FILTER)          # to this process's log: refused peers, warnings
    sc = _load_quiet(args.scenario, _with_duration(args))
    controllers = [f"controller-{i + 1}" for i in range(sc.n)]
    if args.command == "plant":
        names = ["plant"]
    elif args.command == "controller":
        agents = _agents(args.agent, sc.n)
        names = [f"controller-{i + 1}" for i in agents]
    else:
        names = ["recorder"]
    if args.expect is not None:
        expect = [e for e in args.expect.split(",") if e]
    else:                                            # by hand: the plant and every controller
        expect = [e for e in ["plant", *controllers] if e not in names]
    try:
        # real time polls at the tick (no Python in zenoh's threads); lockstep waits on arrivals
        mode = "callback" if getattr(args, "lockstep", False) else "poll"
        node = Node(names, args.run, args.listen, args.connect, args.zenoh_config, mode=mode)
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    with node:
        node.install_signal_handlers()
        rc = _run_role(args, sc, node, agents if args.command == "controller" else [], expect)
    # Everything is written and the session closed; zenoh's native teardown at interpreter
    # exit takes most of a second more, which a run stopping in 2 s cannot spare.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)


def _run_role(args, sc, node, agents: list[int], expect: list[str]) -> int:
    """The process's own loop, until its run ends or it is stopped; its exit status."""
    if args.command == "plant":
        from .nodes.plant import run_plant
        return run_plant(sc, node, lockstep=args.lockstep, ticks=sc.ticks, expect=expect,
                         report_path=args.report, ready_timeout=args.ready_timeout,
                         snapshot=args.snapshot, resume=args.resume, started=args.started)
    if args.command == "controller":
        from .nodes.controller import run_controllers
        return run_controllers(sc, node, agents, lockstep=args.lockstep, expect=expect,
                               report_path=args.report, ready_timeout=args.ready_timeout)
    from .nodes.recorder import run_recorder
    return run_recorder(node, args.output, expect=expect, report_path=args.report,
                        ready_timeout=args.ready_timeout)


def _run_networked(args) -> int:
    from .nodes.launcher import launch, parse_faults
    from .nodes.reports import timing_summary
    from .results.metrics import summarize
    from .results.output import default_out_dir, table, write_run
    from .results.replay import trajectories_from_recording

    sc = _load_quiet(args.scenario, _with_duration(args))
    if args.agents_per_process < 1:
        raise ScenarioError("--agents-per-process: must be >= 1")
    if sc.network is not None and args.lockstep:
        raise ScenarioError("--lockstep: a [network] table needs real time (lockstep waits for every message); "
                            "use smdob sim for the impaired network in virtual time")
    if sc.network is not None and args.agents_per_process > 1:
        raise ScenarioError("--agents-per-process: a [network] table needs one follower per process "
                            "(each link has its own delay line)")
    out_dir = _make_out(args.out or default_out_dir(sc))
    acl = None if getattr(args, "access_control", None) is None else args.access_control == "on"
    try:
        faults = parse_faults(getattr(args, "fault", []), sc, args.agents_per_process, args.lockstep)
        result = launch(sc, out_dir, lockstep=args.lockstep, per_process=args.agents_per_process,
                        config_file=args.zenoh_config, access_control=acl, faults=faults,
                        tls_dir=getattr(args, "tls", None))
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    recording = out_dir / "recording.msgpack"
    if not recording.exists():
        print(f"smdob: no recording was made ({result['failed'] or 'interrupted'}); see {out_dir}/logs/",
              file=sys.stderr)
        return 1
    tr, stats = trajectories_from_recording(sc, recording, sc.ticks, wall_s=result["wall_s"], run=result["run"])
    summary = summarize(sc, tr)
    summary["transport"] = {"mode": "lockstep" if args.lockstep else "real-time", "run": result["run"],
                            "processes": len(result["info"]["processes"]), "interrupted": result["interrupted"],
                            "failed": result["failed"], "exit_codes": result["exit_codes"],
                            "killed": result["stopped"]["killed"], "stop_s": result["stopped"]["stop_s"],
                            "recording": stats}
    summary["timing"] = timing_summary(out_dir, result["info"])
    written = write_run(sc, tr, summary, out_dir, figures=not args.no_figures)
    print(table(summary))
    print(f"wrote {out_dir}/: run.json, recording.msgpack, " + ", ".join(p.name for p in written))
    if result["failed"]:
        print(f"smdob: {result['failed']}; see {out_dir}/logs/", file=sys.stderr)
        return 1
    return 130 if result["interrupted"] else 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "sim":
            return _run(args.scenario, args.overrides, args.out, figures=not args.no_figures)
        if args.command == "demo":
            if args.in_process:
                return _run(PAPER, [], args.out)
            return _run_networked(argparse.Namespace(
                scenario=PAPER, overrides=[], lockstep=False, duration=None, out=args.out,
                agents_per_process=1, zenoh_config=None, no_figures=False, access_control=None, tls=None,
                fault=[]))
        if args.command == "run":
            return _run_networked(args)
        if args.command == "sweep":
            from .sweep.run import run_sweep
            return run_sweep(_sweep_options(args))
        if args.command in ("plant", "controller", "recorder"):
            return _node(args)
        if args.command == "bench":
            if args.soak:
                from .bench.soak import run_soak
                return run_soak(PAPER, minutes=args.minutes)
            if args.sweep:
                from .bench.sweep import run_sweep_bench
                return run_sweep_bench(PAPER, repeat=args.repeat if args.repeat != 5 else 3, quick=args.quick)
            if args.network:
                from .bench.network import run_network_bench
                return run_network_bench(PAPER, seconds=args.seconds)
            from .bench.core import run_bench
            return run_bench(PAPER, repeat=args.repeat, quick=args.quick)
    except ScenarioError as exc:
        print(f"smdob: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("smdob: interrupted", file=sys.stderr)
        return 130
    return 2


if __name__ == "__main__":
    sys.exit(main())
