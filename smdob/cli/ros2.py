"""The command line's ROS 2 parts (issue 34): ``smdob run --ros2``'s options, ``smdob bridge
ros2`` and ``smdob bridge ros2-command`` (:mod:`smdob.nodes.ros2_bridge`), ``smdob export
--ros2-bag`` (:mod:`smdob.results.ros2_bag`).  A bad option is one line and exit status 2."""

from __future__ import annotations

import os
import pathlib


def add_run_options(run) -> None:
    """``smdob run``'s ``--ros2`` and its ROS 2 side's options."""
    run.add_argument(
        "--ros2",
        action="store_true",
        help="also start the ROS 2 bridge (smdob bridge ros2: the run as rmw_zenoh topics); with --external I, "
        "follower I's command comes from the ROS 2 topic agent_I/cmd",
    )
    run.add_argument(
        "--ros2-domain", type=int, default=None, metavar="ID", help="ROS domain id (default: ROS_DOMAIN_ID or 0)"
    )
    run.add_argument(
        "--ros2-listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint the ROS 2 side listens on (default: connect to a zenoh router at tcp/localhost:7447)",
    )
    run.add_argument("--ros2-connect", action="append", default=[], metavar="ENDPOINT", help="ROS 2 side: connect here")
    run.add_argument(
        "--ros2-wait",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="start the run once a ROS 2 subscriber hears one of the bridge's topics, or after SECONDS (default 0)",
    )


def add_export(sub) -> None:
    export = sub.add_parser("export", help="a recorded run in another format: a ROS 2 bag")
    export.add_argument("run_dir", type=pathlib.Path, help="the run's folder (its recording.mcap), or the file")
    export.add_argument(
        "--ros2-bag", type=pathlib.Path, required=True, metavar="OUT", help="write a rosbag2 directory (MCAP, CDR) here"
    )


def add_bridge(sub, help_class) -> None:
    br = sub.add_parser("bridge", help="a run's processes toward other middleware", formatter_class=help_class)
    what = br.add_subparsers(dest="bridge_command", required=True)
    for name, text in (
        ("ros2", "republish a run's states, leader, commands, estimates and telemetry as ROS 2 topics (rmw_zenoh)"),
        (
            "ros2-command",
            "follower --agent's command from its ROS 2 topic, as its controller (smdob run --external I --ros2)",
        ),
    ):
        q = what.add_parser(name, help=text, formatter_class=help_class)
        q.add_argument("run_json", type=pathlib.Path, help="the run's run.json, or its folder")
        q.add_argument(
            "--domain", type=int, default=None, metavar="ID", help="ROS domain id (default: ROS_DOMAIN_ID or 0)"
        )
        q.add_argument("--ros-listen", action="append", default=[], metavar="ENDPOINT", help="ROS 2 side: listen here")
        q.add_argument(
            "--ros-connect",
            action="append",
            default=[],
            metavar="ENDPOINT",
            help="ROS 2 side: connect here (default, without --ros-listen: a zenoh router at tcp/localhost:7447)",
        )
        q.add_argument("--ros-zenoh-config", help="ROS 2 side: a zenoh json5 configuration instead")
        q.add_argument("--report", help="write this process's report (JSON) here at exit")
        q.add_argument("--ready-timeout", type=float, default=60.0)
        if name == "ros2-command":
            q.add_argument("--agent", type=int, required=True, help="the follower (from 1)")


def ros2_options(args) -> dict | None:
    """``smdob run --ros2``'s ROS 2 side: ``domain``, ``listen``, ``connect``, ``wait_s`` (None without --ros2)."""
    from ..scenario import ScenarioError  # the command line's one-line error (its import is heavy)

    if not getattr(args, "ros2", False):
        if getattr(args, "ros2_domain", None) is not None or any(
            getattr(args, k, None) for k in ("ros2_listen", "ros2_connect", "ros2_wait")
        ):
            raise ScenarioError("--ros2-domain, --ros2-listen, --ros2-connect and --ros2-wait need --ros2")
        return None
    wait = float(args.ros2_wait)
    if not 0 <= wait <= 3600:
        raise ScenarioError(f"--ros2-wait {wait:g}: expected seconds from 0 to 3600")
    domain = args.ros2_domain if args.ros2_domain is not None else os.environ.get("ROS_DOMAIN_ID") or 0
    try:
        domain = int(domain)
    except ValueError:
        domain = -1
    if not 0 <= domain <= 232:
        raise ScenarioError(f"ROS domain id {domain}: expected a number from 0 to 232 (--ros2-domain, ROS_DOMAIN_ID)")
    return {"domain": domain, "listen": list(args.ros2_listen), "connect": list(args.ros2_connect), "wait_s": wait}


def run_export(args) -> int:
    """``smdob export RUN_DIR --ros2-bag OUT``: see :mod:`smdob.results.ros2_bag`."""
    from ..scenario import ScenarioError  # the command line's one-line error (its import is heavy)

    try:
        from ..results.ros2_bag import ExportError, export_bag
    except ImportError as exc:  # rosbags: the ros2 extra
        raise ScenarioError(f"export --ros2-bag needs rosbags (pip install 'smdob-mas[ros2]'): {exc}") from None
    try:
        counts = export_bag(args.run_dir, args.ros2_bag)
    except ExportError as exc:
        raise ScenarioError(str(exc)) from None
    print(f"wrote {args.ros2_bag}/: {sum(counts.values())} messages on {len(counts)} topics (rosbag2, MCAP, CDR)")
    return 0


def run_bridge_command(args) -> int:
    """``smdob bridge ros2 RUN_JSON`` and ``smdob bridge ros2-command RUN_JSON --agent I``:
    see :mod:`smdob.nodes.ros2_bridge`."""
    from ..scenario import ScenarioError  # the command line's one-line error (its import is heavy)

    path = args.run_json / "run.json" if args.run_json.is_dir() else args.run_json
    if not path.is_file():
        raise ScenarioError(f"{args.run_json}: no run.json (give the run's folder or its run.json)")
    try:
        from ..nodes.ros2_bridge import BridgeError, run_bridge
        from ..nodes.ros2_command import run_command_relay
    except ImportError as exc:
        raise ScenarioError(f"bridge ros2 needs rosbags (pip install 'smdob-mas[ros2]'): {exc}") from None
    ros = {"listen": args.ros_listen, "connect": args.ros_connect, "config": args.ros_zenoh_config}
    try:
        if args.bridge_command == "ros2":
            return run_bridge(
                path, domain=args.domain, ros=ros, report_path=args.report, ready_timeout=args.ready_timeout
            )
        return run_command_relay(
            path, args.agent, domain=args.domain, ros=ros, report_path=args.report, ready_timeout=args.ready_timeout
        )
    except BridgeError as exc:
        raise ScenarioError(str(exc)) from None
