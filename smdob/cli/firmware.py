"""``smdob firmware build|report``: the controller as Cortex-M4F firmware (``firmware/``)."""

from __future__ import annotations

import json
import pathlib
import sys

from ..scenario import ScenarioError

MAX_REPORT_S = 100.0  # seconds at 1 kHz in blocks of 1000 steps: the float build's answer holds 130 hashes


def add_firmware(sub) -> None:
    fw = sub.add_parser("firmware", help="build the controller as Cortex-M4F firmware and report what it costs")
    what = fw.add_subparsers(dest="firmware", required=True)
    build = what.add_parser("build", help="compile firmware/ and controller/core/ with arm-none-eabi-gcc")
    report = what.add_parser("report", help="flash, RAM and instructions a step, counted under QEMU (mps2-an386)")
    for p in (build, report):
        p.add_argument("--precision", choices=("float", "double", "both"), default="both")
        p.add_argument("--out", type=pathlib.Path, default=None, help="build folder (default firmware/build)")
    report.add_argument("--json", action="store_true", help="print the report as JSON")
    report.add_argument("--seconds", type=float, default=10.0,
                        help="seconds of the paper scenario at 1 kHz replayed per protocol and scheme")  # fmt: skip


def add_pil(run) -> None:
    """``smdob run``'s processor-in-the-loop options."""
    run.add_argument(
        "--pil",
        type=int,
        default=None,
        metavar="I",
        help="processor in the loop: follower I's controller is the float firmware on an emulated Cortex-M4F "
        "(QEMU mps2-an386, smdob firmware), its process the bridge to it",
    )
    run.add_argument(
        "--pil-link",
        choices=("ethernet", "uart"),
        default="ethernet",
        help="the board's link for --pil: its Ethernet controller (a frame a packet, the default) or its UART "
        "(a byte at a time: a step every few milliseconds)",
    )


def check_pil_run(args, sc) -> None:
    """``smdob run --pil I``: what the run refuses, in one line (status 2), before the board's
    probe and before anything is written."""
    from ..nodes.outside import parse_external
    from ..nodes.pil import check_pil
    from ..nodes.plan import parse_faults
    from .checks import wire_of

    try:
        faults = parse_faults(getattr(args, "fault", []), sc, args.agents_per_process, args.lockstep)
        external = parse_external(getattr(args, "external", ""), sc.n, args.agents_per_process, args.lockstep)
        check_pil(sc, args.pil, external, wire_of(args) == "blocks", faults)
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None


def pil_scenario(args, sc, at_rate):
    """``smdob run --pil I``: the run's checks, then in real time the scenario at the rate the
    board holds (``at_rate("controller.rate_hz=R")`` loads it)."""
    check_pil_run(args, sc)
    if args.lockstep or (rate := pil_rate(args, sc)) == sc.rate_hz:
        return sc
    return at_rate(f"controller.rate_hz={rate!r}")


def pil_rate(args, sc) -> float:
    """Real time with ``--pil``: the highest rate the emulated board holds (a step's round trip
    within half a period, the steps a period apart), at most the scenario's; said on the
    terminal."""
    from ..firmware.frames import FrameError
    from ..firmware.pil import board_rate

    try:
        held = board_rate(sc, args.pil - 1, args.pil_link)
    except (RuntimeError, OSError, FrameError) as exc:  # a tool missing, a failed build, QEMU not starting
        raise ScenarioError(f"--pil: {exc}") from None
    if held is None:
        raise ScenarioError("--pil: the emulated board's step takes more than half a period at every rate")
    rate, step_s = held
    print(f"smdob run --pil {args.pil}: the emulated board takes {step_s * 1e3:.2f} ms a step over its "
          f"{args.pil_link} at {rate:g} Hz (median of 50 round trips a period apart), within half a period: "
          f"this run: {rate:g} Hz", file=sys.stderr)  # fmt: skip
    return rate


def run_firmware(args) -> int:
    from ..firmware.build import ToolMissing, build
    from ..firmware.frames import FrameError

    precisions = ("float", "double") if args.precision == "both" else (args.precision,)
    if args.firmware == "report" and not 0 < args.seconds <= MAX_REPORT_S:
        print(f"smdob firmware report: --seconds {args.seconds:g}: expected more than 0 and at most "
              f"{MAX_REPORT_S:g} (the replay's hashes fill one frame)", file=sys.stderr)  # fmt: skip
        return 2
    try:
        images = [build(p, args.out) for p in precisions]
        if args.firmware == "build":
            for image in images:
                print(f"built {image.elf}")
            return 0
        from ..bench.firmware import report, table

        reports = [report(image, args.seconds) for image in images]
    except ToolMissing as exc:
        print(f"smdob firmware: {exc}", file=sys.stderr)
        return 2
    except (RuntimeError, OSError, FrameError) as exc:  # a failed build, QEMU not starting, a refused frame
        print(f"smdob firmware: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(reports if len(reports) > 1 else reports[0], indent=1))
    else:
        print("\n\n".join(table(r) for r in reports))
    return 0
