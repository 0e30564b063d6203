"""``smdob``: the command line.  ``sim`` runs a scenario in virtual time, ``demo`` the
paper's Section 4, ``bench`` the benchmark.

A bad scenario or argument is one line on stderr and exit status 2, never a traceback.
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import warnings

from .scenario import ScenarioError, load

PAPER = pathlib.Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"


class _Parser(argparse.ArgumentParser):
    def error(self, message):                      # argparse's own exit code is 2 as well
        self.exit(2, f"smdob: {message}\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="smdob", description="Multi-agent tracking with sliding-mode disturbance observers")
    sub = p.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("sim", help="run a scenario in virtual time")
    sim.add_argument("scenario", help="scenario file (TOML)")
    sim.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="override a dotted scenario key with a TOML value (repeatable)")
    sim.add_argument("--out", type=pathlib.Path, help="output folder (default: under runs/)")
    sim.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    demo = sub.add_parser("demo", help="run the paper's Section 4 scenario and draw Figures 2-6")
    demo.add_argument("--out", type=pathlib.Path, help="output folder (default: under runs/)")
    bench = sub.add_parser("bench", help="benchmark against the straightforward baseline")
    bench.add_argument("--repeat", type=int, default=5, help="timed runs per measurement (median)")
    bench.add_argument("--quick", action="store_true", help="a 3 s scenario instead of 30 s, for smoke tests")
    return p


def _run(scenario_path, overrides, out, figures=True) -> int:
    from .metrics import summarize
    from .output import default_out_dir, table, write_run
    from .runner import simulate

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sc = load(scenario_path, overrides)
    for w in caught:
        print(f"smdob: warning: {w.message}", file=sys.stderr)
    out_dir = out or default_out_dir(sc)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)     # before the run, not after it
    except OSError as exc:
        raise ScenarioError(f"--out {out_dir}: cannot create the output folder ({exc.strerror})") from None
    tr = simulate(sc)
    summary = summarize(sc, tr)
    written = write_run(sc, tr, summary, out_dir, figures=figures)
    print(table(summary))
    print(f"wrote {out_dir}/: " + ", ".join(p.name for p in written))
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "sim":
            return _run(args.scenario, args.overrides, args.out, figures=not args.no_figures)
        if args.command == "demo":
            return _run(PAPER, [], args.out)
        if args.command == "bench":
            from .bench import run_bench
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
