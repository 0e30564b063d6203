"""``smdob bench --swarm``: many followers over zenoh, the block wire beside a key per follower.

Issue 12's target: 100 followers of the generated ring (``scenarios/ring1000.toml``, every
tenth pinned, saturation on) at 100 Hz, one controller process per core
(``--agents-per-process auto``): every process within 2 points of a bare loop's deadline
misses, stable, and tail tracking within 1.5x of ``smdob sim``.  Each round runs, one after
the other, ``smdob run --wire blocks`` and ``smdob run --wire agents`` (the baseline: a key
per follower), each with a bare fixed-rate Python loop running beside it as the host's floor
(:func:`smdob.bench.network.bare_loop`); ``smdob sim`` of the same scenario gives the
tracking reference.  Medians over the rounds.
"""

from __future__ import annotations

import pathlib
import statistics
import tempfile

from ..results.metrics import summarize
from ..scenario import load
from ..sim.runner import simulate
from .network import process_line, run_beside_bare

WIRES = ("blocks", "agents")


def _one(ring, tmp: pathlib.Path, wire: str, settings: list[str], seconds: float, rate: float, r: int) -> dict:
    s, floor = run_beside_bare(ring, tmp / f"{wire}-{r}", rate, seconds, str(tmp / f"bare-{wire}-{r}.npz"),
                               "--agents-per-process", "auto", "--wire", wire,
                               *[a for x in settings for a in ("--set", x)])  # fmt: skip
    t = s["timing"]
    misses = {
        n: p["deadline_miss_fraction"] for n, p in t["processes"].items() if p.get("deadline_miss_fraction") is not None
    }
    print(f"\n  round {r + 1}, --wire {wire}: stable {s['stable']}, tracking RMS (tail) {s['tracking_rms_tail']}, "
          f"wall {s['_wall']:.1f} s")  # fmt: skip
    print(f"    bare Python loop beside it: misses {floor['deadline_miss_fraction'] * 100:6.2f} %")
    for name, p in t["processes"].items():
        print(f"    {name:20s} " + process_line(p, floor["deadline_miss_fraction"]))
    print(f"    watchdog fallback ticks, all followers: {sum(t['fallback_ticks'] or [])}")
    gap = max(misses.values()) - floor["deadline_miss_fraction"] if misses else None
    return {"stable": s["stable"], "tracking": s["tracking_rms_tail"], "gap": gap, "cpu": t["cpu_total_per_s"]}


def run_swarm_bench(ring, followers: int = 100, rate: float = 100.0, seconds: float = 10.0, repeat: int = 3) -> int:
    settings = [f"graph.generate.agents={followers}", f"controller.rate_hz={rate:g}"]
    print(f"smdob bench --swarm: {followers} ring followers over zenoh at {rate:g} Hz, {seconds:g} s, "
          f"{repeat} round(s), one controller process per core")  # fmt: skip
    sc = load(ring, [*settings, f"duration_s={seconds:g}"])
    ref = summarize(sc, simulate(sc))["tracking_rms_tail"]
    print(f"  smdob sim of the same scenario: tracking RMS (tail) {ref:.4f}")
    rounds: dict[str, list[dict]] = {w: [] for w in WIRES}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(repeat):
            for wire in WIRES:
                rounds[wire].append(_one(ring, pathlib.Path(tmp), wire, settings, seconds, rate, r))
    print("\n  medians over the rounds:")
    print(f"    {'wire':8s} {'worst process - bare loop':>26s} {'tracking / sim':>15s} {'CPU s/s':>8s}  stable")
    for wire, rs in rounds.items():
        gaps = [x["gap"] for x in rs if x["gap"] is not None]
        ratios = [x["tracking"] / ref for x in rs if x["tracking"] is not None]
        cpu = [x["cpu"] for x in rs if x["cpu"] is not None]
        print(
            f"    {wire:8s} {_pp(gaps):>26s} {_x(ratios):>15s} {_f(cpu):>8s}  {sum(x['stable'] for x in rs)}/{len(rs)}"
        )
    print("  target (blocks): worst process within +2.00 pp of the bare loop, tracking <= 1.50x, stable")
    return 0


def _pp(xs) -> str:
    return f"{statistics.median(xs) * 100:+.2f} pp" if xs else "n/a"


def _x(xs) -> str:
    return f"{statistics.median(xs):.2f}x" if xs else "n/a"


def _f(xs) -> str:
    return f"{statistics.median(xs):.2f}" if xs else "n/a"
