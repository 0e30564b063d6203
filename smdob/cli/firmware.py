"""``smdob firmware build|report``: the controller as Cortex-M4F firmware (``firmware/``)."""

from __future__ import annotations

import json
import pathlib
import sys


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
