"""``smdob firmware build|report``: the controller as Cortex-M4F firmware (``firmware/``)."""

from __future__ import annotations

import json
import pathlib
import sys

from ..scenario import ScenarioError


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


def pil_rate(args, sc) -> float:
    """Real time with ``--pil``: the highest rate the emulated board holds (a step's round trip
    within half a period, the steps a period apart), at most the scenario's; said on the
    terminal."""
    from ..firmware.build import ToolMissing
    from ..firmware.pil import board_rate

    if not 1 <= args.pil <= sc.n:
        raise ScenarioError(f"--pil {args.pil}: followers are numbered 1 to {sc.n}")
    try:
        held = board_rate(sc, args.pil - 1, args.pil_link)
    except ToolMissing as exc:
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

    precisions = ("float", "double") if args.precision == "both" else (args.precision,)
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
    if args.json:
        print(json.dumps(reports if len(reports) > 1 else reports[0], indent=1))
    else:
        print("\n\n".join(table(r) for r in reports))
    return 0
