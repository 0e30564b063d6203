"""``smdob bench --network``: the real-time paper scenario over zenoh, beside its baselines.

Measured in one command, one after the other on the same machine:
- a plain zenoh ping-pong round trip between two processes (``smdob.bench.pingpong``);
- a plain fixed-rate Python timer loop with no zenoh, at each rate (this machine
  stalls now and then: a deadline-miss fraction means something only beside it);
- the zenoh floor (:mod:`smdob.bench.floor`): the same processes doing only the run's
  zenoh traffic, at each configuration, just before the run it is compared with;
- ``smdob run`` of the paper scenario in real time for 10 s at 1 kHz (one follower per
  controller process, and four), 500 Hz and 100 Hz:
  every process's deadline misses, period jitter, Python work per tick (p50/p99), CPU
  (user + system seconds per second of run, every thread) and peak RSS, whether real
  time held (no process over 5 % misses), sensor-to-command latency, and the latency
  split per hop into network time (publish to zenoh's RECEIVE stamp) and waiting time
  (receive to use);
- ``smdob run --lockstep``: ticks per second.
"""

from __future__ import annotations

import json
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from transport.loop import FixedRateLoop

from ..scenario import load
from .floor import run_floor
from .pingpong import ping


def bare_loop(rate_hz: float, seconds: float, out_path: str, stop: dict | None = None) -> None:
    """A fixed-rate loop doing nothing; saves the wall time and the miss count of every tick
    (also when ``stop["now"]`` is set early, as SIGTERM does)."""
    loop = FixedRateLoop(rate_hz)
    loop.start()
    walls, missed = [], []
    n = int(round(rate_hz * seconds))
    stop = stop if stop is not None else {"now": False}
    while loop.tick < n - 1 and not stop["now"]:
        before = loop.missed
        loop.wait()
        walls.append(time.time())
        missed.append(loop.missed - before)
    np.savez(out_path, wall=np.array(walls), missed=np.array(missed), period=loop.period)


def bare_during(path: str, start: float | None, seconds: float) -> dict:
    """The bare loop's misses over the same wall-clock window as the measured process."""
    z = np.load(path)
    wall, missed = z["wall"], z["missed"]
    if start is not None:
        sel = (wall >= start) & (wall <= start + seconds)
        wall, missed = wall[sel], missed[sel]
    due = len(wall) + int(missed.sum())
    return {"deadline_miss_fraction": float(missed.sum()) / due if due else float("nan"), "ticks": int(due)}


def run_summary(paper, out: pathlib.Path, *args) -> dict:
    t0 = time.perf_counter()
    r = subprocess.run(
        [sys.executable, "-m", "smdob.cli", "run", str(paper), "--out", str(out), "--no-figures", *args],
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
    )
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"smdob run failed: {r.stderr.strip()}")
    summary = json.loads((out / "summary.json").read_text())
    summary["_wall"] = wall
    return summary


def run_beside_bare(
    scenario, out: pathlib.Path, rate: float, seconds: float, bare_path: str, *args
) -> tuple[dict, dict]:
    """:func:`run_summary` of ``smdob run scenario --duration seconds *args`` with a bare loop
    at ``rate`` in a process of its own beside it; returns the summary and the bare loop's
    misses over the run's window (over a run of its own when it was stopped before saving)."""
    bare_proc = subprocess.Popen(
        [sys.executable, "-m", "smdob.bench.network", "bare", str(rate), str(seconds + 30), bare_path],
        stdin=subprocess.DEVNULL,
    )
    try:
        s = run_summary(scenario, out, "--duration", str(seconds), *args)
    finally:
        bare_proc.terminate()
        bare_proc.wait()
    try:
        bare = bare_during(bare_path, s["timing"]["processes"]["plant"].get("started_wall"), seconds)
    except (OSError, ValueError):  # terminated before it saved: run it alone
        bare_loop(rate, seconds, bare_path)
        bare = bare_during(bare_path, None, seconds)
    return s, bare


def _num(x, fmt: str) -> str:
    return "n/a" if x is None else format(x, fmt)


def process_line(p: dict, bare_miss: float) -> str:
    """One process's misses (beside the bare loop's), jitter, work per tick, CPU and memory."""
    out = ""
    if p.get("deadline_miss_fraction") is not None:
        extra = p["deadline_miss_fraction"] - bare_miss
        out += (
            f"misses {p['deadline_miss_fraction'] * 100:6.2f} % ({extra * 100:+.2f} pp vs bare), "
            f"jitter p99 {_ms(p['jitter_p99_s'])} ms, work per tick p50 {_us(p.get('work_p50_s'))} "
            f"p99 {_us(p.get('work_p99_s'))} us, "
        )
    return out + f"CPU {_num(p.get('cpu_per_s'), '.2f')} s/s, peak RSS {_num(p.get('peak_rss_mib'), '.0f')} MiB"


def _us(x):
    return "n/a" if x is None else f"{x * 1e6:.0f}"


def _ms(x):
    return "n/a" if x is None else f"{x * 1e3:.3f}"


def _hops(timing: dict) -> dict:
    """Per-hop network and waiting medians over the edges of each kind."""
    out = {}
    for kind in ("state", "leader/state", "leader_estimate"):
        edges = [e for k, e in timing["edges"].items() if k.endswith("/" + kind) or k.endswith(kind)]
        if kind == "state":
            edges = [e for k, e in timing["edges"].items() if k.endswith("/state") and "/leader/" not in k]
        if edges:
            out[kind] = {
                "network_p50_s": statistics.median(e["network_p50_s"] for e in edges),
                "network_p99_s": max(e["network_p99_s"] for e in edges),
                "waiting_p50_s": statistics.median(e["waiting_p50_s"] for e in edges),
                "age_p99_s": max(e["age_p99_s"] for e in edges),
            }
    return out


# (rate, followers per controller process): the configurations the targets name
CONFIGS = ((1000.0, 1), (1000.0, 4), (500.0, 1), (100.0, 1))


def run_network_bench(paper, seconds: float = 10.0, repeat: int = 3) -> int:
    """Every configuration ``repeat`` times (each run printed in full), then the medians."""
    print(f"smdob bench --network: paper scenario over zenoh, {seconds:g} s per configuration, {repeat} round(s)")
    pp = ping(count=2000)
    rtt = np.array(pp["rtt_s"])
    half = float(np.median(rtt)) / 2
    print(
        f"\nping-pong round trip (2 processes): p50 {np.median(rtt) * 1e6:.0f} us, "
        f"p99 {np.percentile(rtt, 99) * 1e6:.0f} us, min {rtt.min() * 1e6:.0f} us, lost {pp['lost']}"
    )
    sc = load(paper)
    rounds: dict[tuple, list[dict]] = {config: [] for config in CONFIGS}
    lockstep = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(repeat):
            out = pathlib.Path(tmp) / f"round{r}"
            out.mkdir()
            for rate, per_process in CONFIGS:
                rounds[(rate, per_process)].append(_configuration(paper, sc, out, rate, per_process, seconds, half))
            s = run_summary(paper, out / "lockstep", "--lockstep", "--duration", "3")
            ticks, plant_wall = s["ticks_run"], s["timing"]["processes"]["plant"]["wall_s"]
            lockstep.append(ticks / plant_wall)
            print(
                f"\nlockstep: {ticks} ticks in {plant_wall:.2f} s of ticking = {ticks / plant_wall:.0f} ticks/s "
                f"(whole command {s['_wall']:.1f} s with start-up); target >= 1000 ticks/s"
            )
    _print_medians(rounds, lockstep)
    return 0


MEDIAN_FIELDS = (
    ("worst_miss", "worst misses %", 100.0),
    ("floor_worst_miss", "floor's worst %", 100.0),
    ("bare_miss", "bare loop %", 100.0),
    ("worst_gap", "gap to floor pp", 100.0),
    ("cpu", "CPU, all", 1.0),
    ("floor_cpu", "floor CPU", 1.0),
    ("age_p99_periods", "age p99, periods", 1.0),
    ("tracking", "tracking RMS", 1.0),
)


def _print_medians(rounds: dict, lockstep: list[float]) -> None:
    n = len(lockstep)
    print(f"\nmedians over {n} round(s):")
    print("  " + f"{'configuration':<22}" + "".join(f"{label:>18}" for _, label, _ in MEDIAN_FIELDS))
    for (rate, per_process), runs in rounds.items():
        cells = []
        for key, _, scale in MEDIAN_FIELDS:
            values = [r[key] for r in runs if r.get(key) is not None]
            cells.append(f"{statistics.median(values) * scale:18.2f}" if values else f"{'-':>18}")
        print("  " + f"{f'{rate:g} Hz, {per_process} per process':<22}" + "".join(cells))
    print(f"  lockstep: {statistics.median(lockstep):.0f} ticks/s (median of {n})")


def _configuration(paper, sc, tmp: pathlib.Path, rate: float, per_process: int, seconds: float, half: float):
    """One configuration: the zenoh floor with the same packing, then the real run with a
    bare loop beside it; every process's figures beside the floor's and the bare loop's."""
    floor = run_floor(sc, rate, seconds, per_process)
    s, bare = run_beside_bare(paper, tmp / f"rt{int(rate)}-{per_process}", rate, seconds,
                              str(tmp / f"bare{int(rate)}-{per_process}.npz"), "--set", f"controller.rate_hz={rate}",
                              "--agents-per-process", str(per_process))  # fmt: skip
    t = s["timing"]
    print(f"\n{rate:g} Hz, {per_process} follower(s) per controller process: stable {s['stable']}, "
          f"tracking RMS {s['tracking_rms_tail']}")  # fmt: skip
    print(f"  bare Python loop (no zenoh, run beside it): misses {bare['deadline_miss_fraction'] * 100:6.2f} %")
    for name, p in t["processes"].items():
        print(f"  {name:18s} " + process_line(p, bare["deadline_miss_fraction"]))
        if name in floor:
            f = floor[name]
            print(f"  {'  its floor':18s} misses {f['deadline_miss_fraction'] * 100:6.2f} %, "
                  f"CPU {_num(f['cpu_per_s'], '.2f')} s/s, peak RSS {_num(f['peak_rss_mib'], '.0f')} MiB")  # fmt: skip
    worst_gap = max((p["deadline_miss_fraction"] - floor[n]["deadline_miss_fraction"] for n, p in t["processes"].items()
                     if n in floor and p.get("deadline_miss_fraction") is not None), default=None)  # fmt: skip
    cpu_ratio = t["cpu_total_per_s"] / floor["cpu_total_per_s"] if t["cpu_total_per_s"] else None
    print(
        f"  all processes: CPU {_num(t['cpu_total_per_s'], '.2f')} s/s, the floor's {floor['cpu_total_per_s']:.2f} "
        f"({_num(cpu_ratio, '.2f')}x); worst miss gap to the floor {_num(worst_gap and worst_gap * 100, '+.2f')} pp; "
        f"real time held: {t['real_time_ok']} (worst {t['worst_process']})"
    )
    lat = t["sensor_to_command_latency_s"]
    print(f"  sensor-to-command latency p50 {_ms(lat['p50'])} ms, p99 {_ms(lat['p99'])} ms, max {_ms(lat['max'])} ms")
    cmd = t["command_network_s"]
    print(f"  command hop: network p50 {_ms(cmd['p50'])} ms, p99 {_ms(cmd['p99'])} ms")
    for kind, h in _hops(t).items():
        print(
            f"  {kind:16s} hop: network p50 {_ms(h['network_p50_s'])} ms "
            f"({h['network_p50_s'] / half:.2f}x half the ping-pong), p99 {_ms(h['network_p99_s'])} ms; "
            f"waiting p50 {_ms(h['waiting_p50_s'])} ms; sample age p99 {_ms(h['age_p99_s'])} ms "
            f"({h['age_p99_s'] * rate:.1f} periods)"
        )
    print(f"  watchdog fallback ticks per follower: {t['fallback_ticks']}")
    floor_misses = [f["deadline_miss_fraction"] for n, f in floor.items() if n in t["processes"]]
    ages = [h["age_p99_s"] * rate for h in _hops(t).values() if h.get("age_p99_s") is not None]
    return {
        "worst_miss": t.get("worst_miss_fraction"),
        "floor_worst_miss": max((m for m in floor_misses if m is not None), default=None),
        "bare_miss": bare["deadline_miss_fraction"],
        "worst_gap": worst_gap,
        "cpu": t["cpu_total_per_s"],
        "floor_cpu": floor["cpu_total_per_s"],
        "age_p99_periods": max(ages, default=None),
        "tracking": s["tracking_rms_tail"],
    }


if __name__ == "__main__":
    if sys.argv[1] == "bare":
        import signal

        flag = {"now": False}
        signal.signal(signal.SIGTERM, lambda *a: flag.update(now=True))
        bare_loop(float(sys.argv[2]), float(sys.argv[3]), sys.argv[4], flag)
