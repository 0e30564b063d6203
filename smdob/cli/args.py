"""The command line's arguments: one parser per command, and the typed options built from them."""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys

PROCESS_ROLES = ("plant", "controller", "recorder")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own exit code is 2 as well
        self.exit(2, f"smdob: {message}\n")


class _NodeHelp(argparse.HelpFormatter):
    """A node process's help at a fixed 100 columns: argparse's own formatter asks ``shutil``
    for the terminal's width, and its import (with bz2, lzma and zlib) was 2-3 ms of a
    restarted controller's start.  Each ``add_argument`` builds one, to check the option."""

    def __init__(self, prog, **kwargs):
        super().__init__(prog, **{**kwargs, "width": 100})


def parser(processes_only: bool = False) -> argparse.ArgumentParser:
    """Every command's parser; with ``processes_only``, the run's processes' commands only
    (``plant``, ``controller``, ``recorder``): a node process's start does without the rest,
    11 ms to build and the sweep options' import besides."""
    help_class = _NodeHelp if processes_only else argparse.HelpFormatter
    p = _Parser(
        prog="smdob",
        description="Multi-agent tracking with sliding-mode disturbance observers",
        formatter_class=help_class,
    )
    sub = p.add_subparsers(dest="command", required=True)
    if not processes_only:
        _add_sim(sub)
        _add_run(sub)
        from .spread import add_plan

        add_plan(sub)
        _add_sweep(sub)
        _add_scenario(sub)
    _add_processes(sub, help_class)
    if not processes_only:
        from .ros2 import add_bridge

        add_bridge(sub, help_class)
        _add_bench(sub)
        from .firmware import add_firmware

        add_firmware(sub)
    return p


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line's arguments (``sys.argv[1:]`` when ``argv`` is None); a run's process
    (``smdob plant``, ``controller``, ``recorder``) builds only those commands' parsers."""
    given = sys.argv[1:] if argv is None else argv
    return parser(processes_only=bool(given) and given[0] in PROCESS_ROLES).parse_args(argv)


def _add_sim(sub) -> None:
    sim = sub.add_parser("sim", help="run a scenario in virtual time")
    sim.add_argument("scenario", help="scenario file (TOML)")
    sim.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a dotted scenario key with a TOML value (repeatable)",
    )
    sim.add_argument("--out", type=pathlib.Path, help="output folder (default: under runs/)")
    sim.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    sim.add_argument(
        "--record-every",
        default="auto",
        metavar="TICKS|auto",
        help="record trajectories every so many ticks (1: full rate; auto, the default: full rate unless "
        "an array would pass 2 M samples); the summary's figures are full rate either way",
    )
    sim.add_argument(
        "--mcap", action="store_true", help="also write recording.mcap, in virtual time (PlotJuggler, Foxglove)"
    )
    mon = sub.add_parser("monitor", help="a live, read-only view of a running run (from its run.json)")
    mon.add_argument("run_json", type=pathlib.Path, help="the run's run.json, or its folder")
    mon.add_argument("--once", action="store_true", help="print one frame as plain text and exit")
    mon.add_argument("--plain", action="store_true", help="print a plain-text frame every --every seconds")
    mon.add_argument("--every", type=float, default=0.25, help="seconds between --plain frames (default 0.25)")
    mon.add_argument("--timeout", type=float, default=10.0, help="--once: seconds to wait for every follower")
    replay = sub.add_parser("replay", help="a recorded run (recording.mcap or recording.msgpack) back to its summary")
    replay.add_argument("recording", type=pathlib.Path, help="a recording file, or the run's folder")
    replay.add_argument("--scenario", type=pathlib.Path, help="default: scenario.json beside the recording")
    replay.add_argument("--out", type=pathlib.Path, help="output folder (default: replay/ beside the recording)")
    replay.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    from .ros2 import add_export  # not imported by a node process's parser

    add_export(sub)
    demo = sub.add_parser("demo", help="run the paper's Section 4 scenario over zenoh and draw Figures 2-6")
    demo.add_argument("--out", type=pathlib.Path, help="output folder (default: under runs/)")
    demo.add_argument(
        "--scenario", type=pathlib.Path, help="a scenario of the paper's form (default: scenarios/paper.toml)"
    )
    demo.add_argument(
        "--rate", type=float, metavar="HZ", help="control rate over zenoh (default: the highest this host holds)"
    )
    demo.add_argument(
        "--in-process",
        action="store_true",
        help="in one process, in virtual time (smdob sim), instead of six processes over zenoh",
    )


def _add_run(sub) -> None:
    from .firmware import add_pil

    run = sub.add_parser("run", help="run the plant, one controller process per follower and the recorder over zenoh")
    run.add_argument("scenario")
    run.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    run.add_argument("--lockstep", action="store_true", help="tick k of the plant waits for tick k's commands")
    run.add_argument("--duration", type=float, help="seconds (default: the scenario's duration_s)")
    run.add_argument("--out", type=pathlib.Path, help="output folder (default: under runs/)")
    run.add_argument(
        "--agents-per-process",
        default="1",
        metavar="K|auto",
        help="followers hosted by each controller process (default 1; auto: one controller process per core, "
        "the followers split evenly, consecutive ones together)",
    )
    run.add_argument(
        "--wire",
        choices=("auto", "agents", "blocks"),
        default="auto",
        help="agents: a key per follower for each state, estimate and command; blocks: one message a tick "
        "between the plant and each controller process (docs/protocol.md); auto (default): blocks in real "
        "time when a process hosts several followers",
    )
    run.add_argument("--zenoh-config", help="a zenoh json5 configuration for every process")
    run.add_argument(
        "--ready-timeout",
        type=float,
        default=60.0,
        metavar="SECONDS",
        help="how long every process waits for the others to join before the run fails (default 60)",
    )
    run.add_argument(
        "--external",
        default="",
        metavar="I[,J...]",
        help="start no controller for these followers: an outside process joins as them, with what run.json "
        "(external) and the output give (see examples/outside_agent.py, docs/protocol.md)",
    )
    add_pil(run)
    run.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="ACTION:PROCESS@SECONDS",
        help="inject a fault, seconds after the plant's first tick: kill (SIGKILL), term "
        "(SIGTERM) or restart, e.g. kill:controller-2@2 restart:controller-2@2.5 (repeatable)",
    )
    run.add_argument(
        "--restart-from",
        choices=("snapshot", "scratch"),
        default="snapshot",
        help="a restarted controller resumes its step objects from its last snapshot and crosses the gap "
        "to the new measurement as controller.bridge says (default), or starts from scratch as at t = 0",
    )
    run.add_argument(
        "--tls",
        metavar="DIR",
        help="mutual TLS between the processes, with DIR/ca.pem, "
        "DIR/node.key and DIR/node.pem (a certificate for localhost)",
    )
    run.add_argument(
        "--access-control",
        choices=("on", "off"),
        help="generated credentials and access control from the graph (default: on, unless --zenoh-config is given)",
    )
    from .ros2 import add_run_options

    add_run_options(run)
    run.add_argument("--no-figures", action="store_true")


def _add_sweep(sub) -> None:
    from ..sweep.grid import SweepOptions

    D = SweepOptions  # its defaults are the command line's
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
    sw.add_argument(
        "--executor",
        choices=("local", "dask"),
        default=D.executor,
        help="where the runs go: local, a pool of processes here (default); dask, a dask.distributed cluster",
    )
    sw.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="with --executor dask: a running scheduler (tcp://host:8786); default: a LocalCluster of --jobs workers",
    )
    sw.add_argument("--threshold", type=float, help="tail tracking RMS that counts as failure")
    sw.add_argument(
        "--threshold-factor",
        type=float,
        default=D.threshold_factor,
        help="without --threshold: this times the ideal network's error (default 2)",
    )
    sw.add_argument(
        "--bisect-steps", type=int, default=D.bisect_steps, help="bisection steps per threshold (default 6)"
    )
    sw.add_argument("--no-thresholds", action="store_true", help="skip the bisection")
    sw.add_argument(
        "--transport",
        choices=("virtual", "zenoh"),
        default=D.transport,
        help="zenoh: also run --zenoh-points over real processes, next to their virtual twins",
    )
    sw.add_argument(
        "--zenoh-points",
        default=D.zenoh_points,
        metavar="DELAY:DROP[,...]",
        help="grid points for --transport zenoh (default: the middle of the grid)",
    )
    sw.add_argument(
        "--rates",
        help="control rates, Hz (e.g. 100,200,500,1000): the observers' accuracy against rate, in process, "
        "instead of the network grid",
    )
    sw.add_argument("--schemes", help="observer schemes for --rates: euler,substeps,implicit (default: the scenario's)")
    sw.add_argument(
        "--axis",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="sweep a dotted scenario key over these values (repeatable: the grid of their product), "
        "instead of the network grid: e.g. --axis sensors.noise.x=0,1e-4,1e-3",
    )
    sw.add_argument(
        "--against",
        metavar="KEY=VALUE",
        help="with --axis: each point's errors as ratios to the point with this axis at VALUE, the others equal "
        "(e.g. --against controller.precision=double)",
    )
    sw.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    sw.add_argument("--out", type=pathlib.Path, help="output folder (default: under runs/)")
    sw.add_argument("--no-figures", action="store_true")


def _add_scenario(sub) -> None:
    sc = sub.add_parser(
        "scenario", help="scenario files: expand a generated graph and drawn values to the explicit form"
    )
    what = sc.add_subparsers(dest="scenario_command", required=True)
    ex = what.add_parser("expand", help="write the explicit form (edge list, one value per follower) as JSON")
    ex.add_argument("scenario")
    ex.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ex.add_argument("--out", type=pathlib.Path, help="output file (default: stdout)")


def _add_processes(sub, help_class) -> None:
    for role, text in (
        ("plant", "the plant simulator process"),
        ("controller", "a follower's controller process"),
        ("recorder", "the recorder process"),
    ):
        q = sub.add_parser(role, help=text, formatter_class=help_class)
        q.add_argument("scenario")
        q.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
        q.add_argument("--run", default="local", help="run id: the keys are smdob/<run>/... (default: local)")
        q.add_argument(
            "--listen",
            action="append",
            default=[],
            metavar="ENDPOINT",
            help="zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447",
        )
        q.add_argument(
            "--connect", action="append", default=[], metavar="ENDPOINT", help="zenoh endpoint to connect to"
        )
        q.add_argument("--zenoh-config", help="a zenoh json5 configuration (routers, TLS, other hosts)")
        q.add_argument("--expect", help="comma-separated process names to wait for before starting")
        q.add_argument("--ready-timeout", type=float, default=60.0)
        q.add_argument("--report", help="write this process's timing report (JSON) here at exit")
        if role != "recorder":
            q.add_argument("--lockstep", action="store_true")
            q.add_argument(
                "--blocks",
                type=int,
                metavar="K",
                help="the block wire: one message a tick between the plant and each process of K followers",
            )
        if role == "plant":
            q.add_argument("--duration", type=float, help="seconds (default: the scenario's duration_s)")
            q.add_argument("--snapshot", help="save the plant's state to this file every 0.1 s of run")
            q.add_argument("--resume", help="start from this snapshot (if it exists) instead of the initial state")
            q.add_argument("--started", help="write this file at the first tick (wall time, tick)")
        if role == "controller":
            q.add_argument("--agent", required=True, help="follower number(s), from 1: 1 or 1,2")
            q.add_argument("--pil", metavar="ELF", help="the follower's law is this firmware image, under QEMU")
            q.add_argument("--pil-link", choices=("ethernet", "uart"), default="ethernet", help="the board's link")
            q.add_argument(
                "--pil-nice",
                type=int,
                default=0,
                metavar="N",
                help="add N to this process's niceness once its board runs: the emulator, a processor of its "
                "own, keeps the priority the process started with",
            )
            q.add_argument("--snapshot", help="save the step objects to this file every 0.1 s of run")
            q.add_argument(
                "--resume", help="resume from this snapshot (if it exists): same run, followers and scenario only"
            )
            q.add_argument(
                "--nice-after-start",
                type=int,
                default=0,
                metavar="N",
                help="add N to every thread's niceness once the first commands are out (a restarted "
                "controller starts ahead of the running processes, then joins them)",
            )
        if role == "recorder":
            q.add_argument("--output", required=True, help="recording file to append to")


def _add_bench(sub) -> None:
    bench = sub.add_parser("bench", help="benchmark against the straightforward baseline")
    bench.add_argument(
        "--repeat", type=int, default=5, help="timed runs per measurement, median (--network: rounds, default 3)"
    )
    bench.add_argument(
        "--quick", action="store_true", help="a 3 s scenario instead of 30 s (--scale: 1 s runs), for smoke tests"
    )
    bench.add_argument(
        "--network",
        action="store_true",
        help="the real-time runs over zenoh at 1 kHz and 100 Hz beside their baselines",
    )
    bench.add_argument("--seconds", type=float, default=10.0, help="duration of each --network or --swarm run")
    bench.add_argument(
        "--swarm",
        action="store_true",
        help="--followers ring followers over zenoh at 100 Hz: the block wire beside a key per follower",
    )
    bench.add_argument("--followers", type=int, default=100, help="followers of --swarm's ring (default 100)")
    bench.add_argument(
        "--tick",
        action="store_true",
        help="the pieces of one real-time tick in process (decode, step, plant), each beside its baseline",
    )
    bench.add_argument(
        "--restart",
        action="store_true",
        help="controller-2 killed at 3 s, restarted at 3.1 s: --runs real runs exec'd and as many without the fault, "
        "alternating; the gap and the basin in virtual time",
    )
    bench.add_argument("--runs", type=int, default=10, help="real runs of --restart, of each kind (0: none)")
    bench.add_argument("--rate", type=float, help="--restart's control rate in Hz (default 1000)")
    bench.add_argument("--figure", type=pathlib.Path, help="--restart: draw the basin to this PNG")
    bench.add_argument(
        "--soak",
        action="store_true",
        help="the paper scenario in real time for --minutes, memory and deadline misses over time",
    )
    bench.add_argument("--minutes", type=float, default=10.0, help="length of the --soak run (default 10)")
    bench.add_argument(
        "--sweep",
        action="store_true",
        help="the impaired virtual network: one run against its baselines, and the 60-run grid",
    )
    bench.add_argument(
        "--scale",
        action="store_true",
        help="issue 12's targets in one table: the 1000- and 10 000-follower commands, the loop, the grid",
    )


def sweep_options(args):
    """The ``sweep`` command's :class:`~smdob.sweep.grid.SweepOptions`."""
    from ..sweep.grid import SweepOptions

    names = [f.name for f in dataclasses.fields(SweepOptions)]
    opts = {name: getattr(args, name) for name in names}
    opts["scenario"], opts["overrides"], opts["axis"] = str(args.scenario), tuple(args.overrides), tuple(args.axis)
    opts["out"] = None if args.out is None else str(args.out)
    return SweepOptions(**opts)
