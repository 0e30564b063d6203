"""``smdob bench --scale``: issue 12's targets in one command, each beside its baseline.

0. The host: a bare Python loop of 10 M iterations, median of 3, at the start and again at
   the end. This host's speed has moved by 1.5-2.5x between sittings and by up to 2x within
   one, so every figure below is read beside it.
1. The whole ``smdob sim scenarios/ring1000.toml`` command (1000 followers, 10 s at 1 kHz,
   figures drawn), in a process of its own: wall time and peak RSS (``wait4``), beside the
   loop's own wall (its ``summary.json``): the rest is start-up, outputs and figures.
2. The same scenario with 10 000 followers at 100 Hz, ``--no-figures``.
3. The loop at scale (``smdob bench``'s section 4): agent-steps per second for each scheme,
   on one thread, on every thread, and from Python (the baseline).
4. The paper scenario's loop against the straightforward numpy loop (section 1's ratio).
5. The 60-run grid (``smdob bench --sweep``'s section 2), the workers' start included.

Then one table: each target, the figure, met or not. The sixth target, 100 followers over
zenoh at 100 Hz, runs in real time and needs the machine to itself: ``smdob bench --swarm``.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import pathlib
import subprocess
import sys
import tempfile

from ..scenario import load
from ..sim.baseline import run_baseline
from ..sim.network import simulate_network
from ..sim.runner import simulate
from .core import loop_at_scale, median_wall
from .sweep import IMPAIRED, grid_wall

TARGETS = {"command_s": 15.0, "command_mb": 800.0, "loop": 5e6, "ratio": 0.05, "grid_s": 10.0}


def _bare_loop() -> None:
    for _ in range(10_000_000):
        pass


def host_gauge(repeat: int = 3) -> float:
    """Median seconds of a bare ``for _ in range(10_000_000): pass``."""
    return median_wall(_bare_loop, repeat)[0]


# Waits for argv[1:] and prints its wall time, peak RSS (KB) and status. A child's ru_maxrss
# starts from its parent's high-water mark at the fork (Linux carries it across exec), so the
# command is started from this small process, not from the bench's own, which can be larger.
_WAITER = (
    "import os, subprocess, sys, time\n"
    "t0 = time.perf_counter()\n"
    "p = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL)\n"
    "_, status, usage = os.wait4(p.pid, 0)\n"
    "p.returncode = os.waitstatus_to_exitcode(status)\n"
    "print(time.perf_counter() - t0, usage.ru_maxrss, p.returncode)\n"
)


def timed_command(argv: list[str]) -> dict:
    """Run ``argv`` in a process of its own: ``{"wall_s", "peak_mb", "status", "stderr"}``:
    its wall time, its own peak resident set (``wait4``, in MB), its exit status and its
    last line of stderr."""
    with tempfile.TemporaryFile("w+") as err:
        got = subprocess.run([sys.executable, "-c", _WAITER, *argv], stdout=subprocess.PIPE, stderr=err, text=True)
        err.seek(0)
        last = (err.read().strip().splitlines() or [""])[-1]
    if got.returncode != 0:  # the waiter itself failed (it cannot start the command, or was stopped)
        raise RuntimeError(f"could not time {argv[0]} (status {got.returncode}): {last}")
    wall, kb, status = got.stdout.split()
    # ru_maxrss is in KB on Linux
    return {"wall_s": float(wall), "peak_mb": int(kb) / 1024.0, "status": int(status), "stderr": last}


def sim_command(ring_path, out: pathlib.Path, overrides: list[str], figures: bool) -> dict:
    """:func:`timed_command` of ``smdob sim`` on ``ring_path``, with its loop's wall (``loop_s``)
    from the ``summary.json`` it wrote."""
    argv = [sys.executable, "-m", "smdob.cli", "sim", str(ring_path), "--out", str(out)]
    for o in overrides:
        argv += ["--set", o]
    if not figures:
        argv.append("--no-figures")
    got = timed_command(argv)
    if got["status"] != 0:
        raise RuntimeError(f"smdob sim failed (status {got['status']}): {got['stderr']}")
    summary = json.loads((out / "summary.json").read_text())
    got["loop_s"], got["stable"] = summary["wall_s"], summary["stable"]
    return got


def _command_line(label: str, got: dict) -> str:
    rest = got["wall_s"] - got["loop_s"]
    return (
        f"  {label}: {got['wall_s']:6.2f} s, peak RSS {got['peak_mb']:5.0f} MB; its loop {got['loop_s']:5.2f} s, "
        f"start-up, outputs and figures {rest:5.2f} s; {'stable' if got['stable'] else 'NOT stable'}"
    )


def run_scale_bench(paper_path, quick: bool = False, jobs: int | None = None) -> int:
    ring = pathlib.Path(paper_path).parent / "ring1000.toml"
    short = ["duration_s=1"] if quick else []
    gauge = host_gauge()
    print("smdob bench --scale: issue 12's targets, each beside its baseline")
    print(f"\n0. the host: a bare Python loop of 10 M iterations takes {gauge:.2f} s (median of 3)")

    simulate(load(ring, ["duration_s=0.01"]), 10)  # the plant's integrator compiled and cached: the commands load it
    print("\nthe whole smdob sim command, in a process of its own (numba's cache of the plant filled first)")
    with tempfile.TemporaryDirectory() as tmp:
        ring_run = sim_command(ring, pathlib.Path(tmp) / "ring", short, figures=True)
        print(_command_line("1. 1000 followers, 1 kHz, figures drawn  ", ring_run))
        big = ["graph.generate.agents=10000", "controller.rate_hz=100", *short]
        big_run = sim_command(ring, pathlib.Path(tmp) / "big", big, figures=False)
        print(_command_line("2. 10 000 followers, 100 Hz, --no-figures", big_run))

    rates = loop_at_scale(ring, quick, section="3")

    extra = ["duration_s=3", "metrics.tail_s=1"] if quick else []
    sc_b = load(paper_path, extra + ["controller.leader_velocity=broadcast", "controller.scheme=euler"])
    simulate(sc_b)  # the plant's integrator loaded
    ours, _ = median_wall(lambda: simulate(sc_b), 5)
    base, _ = median_wall(lambda: run_baseline(sc_b), 1 if quick else 3)
    print(f"\n4. the paper scenario's loop {ours:.3f} s, the numpy loop {base:.3f} s: {ours / base:.3f}x")

    jobs = jobs or os.cpu_count() or 1
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        # compiled (or loaded) and cached here first, so that no worker compiles the network's loops
        simulate_network(load(paper_path, extra + IMPAIRED))
        grid = grid_wall(paper_path, jobs, extra)
    print(f"\n5. the 60-run grid on {jobs} processes: {grid:.1f} s, the workers' start included")

    gauges = (gauge, host_gauge())  # the host's speed moves within minutes: before and after
    _table(gauges, ring_run, big_run, rates, ours / base, grid, quick)
    return 0


def _table(gauges: tuple[float, float], ring_run: dict, big_run: dict, rates: dict, ratio: float, grid: float,
           quick: bool) -> None:  # fmt: skip
    t = TARGETS
    best = {scheme: max(r for name, r in runs.items() if name != "python") for scheme, runs in rates.items()}
    rows = [
        ("1000 followers, the whole command", f"<= {t['command_s']:g} s",
         f"{ring_run['wall_s']:.1f} s", ring_run["wall_s"] <= t["command_s"]),
        ("  and its peak RSS", f"<= {t['command_mb']:g} MB", f"{ring_run['peak_mb']:.0f} MB",
         ring_run["peak_mb"] <= t["command_mb"]),
    ]  # fmt: skip
    for scheme, r in best.items():
        rows.append((f"the loop, {scheme}", f">= {t['loop'] / 1e6:g} M/s", f"{r / 1e6:.2f} M/s", r >= t["loop"]))
    rows += [
        ("10 000 followers at 100 Hz", "runs, stable", f"{big_run['wall_s']:.1f} s", big_run["stable"]),
        ("the paper loop / the numpy loop", f"<= {t['ratio']:g}", f"{ratio:.3f}", ratio <= t["ratio"]),
        ("the 60-run grid", f"<= {t['grid_s']:g} s", f"{grid:.1f} s", grid <= t["grid_s"]),
    ]
    print(f"\nissue 12's targets; a bare 10 M loop took {gauges[0]:.2f} s here, and {gauges[1]:.2f} s at the end:")
    if quick:
        print("  (--quick: shorter runs than the targets', so no verdicts)")
    for what, target, got, ok in rows:
        verdict = "" if quick else ("met" if ok else "MISSED")
        print(f"  {what:36s} {target:>12s} {got:>12s}  {verdict}")
    print("  100 followers over zenoh at 100 Hz runs in real time: smdob bench --swarm")
