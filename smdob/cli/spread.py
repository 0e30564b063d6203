"""``smdob plan``: its options, and the command (a run spread over hosts: smdob.nodes.spread)."""

from __future__ import annotations

import math
import pathlib

from ..scenario import ScenarioError


def add_plan(sub) -> None:
    pl = sub.add_parser(
        "plan",
        help="plan a run spread over hosts: one folder of files per host, and the commands to start each process there",
    )
    pl.add_argument("scenario")
    pl.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    pl.add_argument("--duration", type=float, help="seconds (default: the scenario's duration_s)")
    pl.add_argument(
        "--out", type=pathlib.Path, required=True, help="the folder to write run.json and the hosts' folders to"
    )
    pl.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="PROCESS[,PROCESS...]=ADDRESS",
        help="where processes run: plant, controller-1 ... controller-n, recorder, each on one host's "
        "address (IP or DNS name; repeatable, every process once)",
    )
    pl.add_argument("--run", help="run id (default: drawn, as smdob run does)")
    pl.add_argument(
        "--port",
        type=int,
        default=7447,
        help="the first port each host's processes listen on, then the next ones (default 7447)",
    )
    pl.add_argument(
        "--tls",
        metavar="CERTS",
        help="mutual TLS: CERTS/ca.pem and, for each host, CERTS/ADDRESS.key and CERTS/ADDRESS.pem, a certificate "
        "that names ADDRESS",
    )
    pl.add_argument(
        "--access-control",
        choices=("on", "off"),
        default="on",
        help="generated credentials and access control from the graph (default: on)",
    )
    pl.add_argument(
        "--ready-timeout",
        type=float,
        default=60.0,
        metavar="SECONDS",
        help="how long each process waits for the others to join (default 60: they are started by hand)",
    )


def run_plan(args) -> int:
    """``smdob plan``: a run spread over hosts, written for starting by hand (smdob.nodes.spread)."""
    from transport.keys import check_run

    from ..nodes.plan import run_id
    from ..nodes.spread import describe, spread
    from .commands import load_quiet, make_out, with_duration

    sc = load_quiet(args.scenario, with_duration(args))
    run = args.run if args.run is not None else run_id(sc)
    try:
        check_run(run)
    except ValueError as exc:
        raise ScenarioError(f"--run: {exc}") from None
    if not (math.isfinite(args.ready_timeout) and args.ready_timeout > 0):
        raise ScenarioError(f"--ready-timeout: expected a positive number of seconds, got {args.ready_timeout:g}")
    out_dir = make_out(args.out)
    info = spread(
        sc, run, args.host, out_dir, port=args.port, access_control=args.access_control == "on", certs=args.tls,
        ready_timeout=args.ready_timeout,
    )  # fmt: skip
    print(describe(info, out_dir))
    return 0
