"""``smdob bench --restart``: a killed controller restarted, measured three ways.

1. **Real processes** (``--runs`` of each, default 10): ``smdob run`` of the paper scenario
   with saturation on, controller-2 killed at 3 s and restarted at 3.1 s, resumed from its
   snapshot, in a process exec'd then (as after a reboot).  Per run: the plant's
   fallback ticks for follower 2, its peak error after the kill against its pre-fault
   maximum (the run before the kill), the time from the restart until its error stays
   within its pre-fault band (the largest error in the second before the kill), and the
   new process's start to first command (from its exec).
   Alternating with it, the control: the same run without the fault, measured alike
   (its "peak" is its largest error after 3 s).  Where the control itself leaves its band,
   the host's real time decides the recovery figure, not the restart.
2. **Virtual time, against the gap** (:func:`smdob.sim.restart.simulate_restart`): the
   same restart with the controller down for 0.1 to 2.1 s, resumed from its snapshot (the
   gap caught up, ``controller.bridge = "catch_up"``, or re-anchored, ``"anchor"``) or from
   scratch; beside them the controller that kept running while only its commands were lost
   (``outage``), what a bridge across the gap aims at.  What a faster start buys is read off
   this table.
3. **The saturated basin**: restarted 0.1 s after the kill, displaced by an error at the
   restart from 0 to 4; whether it recovers, from snapshot (caught up or anchored) and from
   scratch (``--figure PATH`` draws it).  The displacement is a jump of the position alone,
   which the follower's velocities do not explain: caught up, the observers read it as an
   unmatched disturbance.
"""

from __future__ import annotations

import json
import pathlib
import statistics
import subprocess
import sys
import tempfile

import numpy as np

from ..scenario import CATCH_UP_S, load
from ..sim.restart import recovery, recovery_of, simulate_restart

KILL_S, BACK_S, AGENT = 3.0, 3.1, 2
GAPS = (0.1, 0.15, 0.3, 0.6, 1.1, 2.1)
DISPLACEMENTS = (0.0, 1.0, 1.5, 1.75, 2.0, 2.25, 2.5, 3.0, 4.0)
BASIN_S = 25.0  # long enough for a saturated recovery from a few units
TARGET_FALLBACK, TARGET_PEAK, TARGET_BACK_S = 600, 1.5, 3.0  # issue 14, at 1 kHz


def _virtual(sc, back_s: float, mode: str, displace: float = 0.0, bridge: str | None = None) -> dict:
    r = simulate_restart(sc, AGENT, KILL_S, back_s, mode, displace=displace, bridge=bridge)
    t, e = r["t"], r["error"]
    out = recovery(r)
    tail = e[t >= t[-1] - 2.0]
    # a run that diverged has no finite error in its tail: its largest error is unbounded
    out["tail_max"] = float(np.nanmax(tail)) if np.isfinite(tail).any() else float("inf")
    return out


# from, bridge; "outage": the controller kept running and only its commands were lost, what
# a bridge across the gap aims at
GAP_POLICIES = (("snapshot", "catch_up"), ("snapshot", "anchor"), ("scratch", None), ("outage", None))
BASIN_POLICIES = GAP_POLICIES[:3]  # the restarts: an outage has no restart to displace the follower at


def virtual_gaps(sc) -> list[dict]:
    """Per gap: resumed from the snapshot and caught up across the gap, resumed and
    re-anchored, from scratch, and the controller that never stopped, its commands lost
    (``from`` names them: ``snapshot``, ``anchored``, ``scratch``, ``outage``)."""
    rows = []
    for gap in GAPS:
        for mode, bridge in GAP_POLICIES:
            rows.append({"gap_s": gap, "from": _name(mode, bridge), **_virtual(sc, KILL_S + gap, mode, bridge=bridge)})
    return rows


def _name(mode: str, bridge: str | None) -> str:
    return "anchored" if bridge == "anchor" else mode


def basin(sc) -> list[dict]:
    """Per displacement and restart policy: ``recovered`` when the largest error of the last
    2 s of a ``BASIN_S`` run is within 1.5x that of the same run without the fault (the
    leader's later manoeuvres make the error of a long run larger than the band before 3 s)."""
    ref = _virtual(sc, KILL_S, "none")["tail_max"]
    rows = [
        {"displace": float(d), "from": _name(mode, bridge), **_virtual(sc, BACK_S, mode, float(d), bridge)}
        for d in DISPLACEMENTS
        for mode, bridge in BASIN_POLICIES
    ]
    for r in rows:
        r["reference"] = ref
        r["recovered"] = r["tail_max"] <= 1.5 * ref
    return rows


def draw_basin(rows: list[dict], path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    curves = (("snapshot", "o-", "from snapshot, caught up"), ("anchored", "^:", "from snapshot, anchored"),
              ("scratch", "s--", "from scratch"))  # fmt: skip
    for mode, style, label in curves:
        sel = [r for r in rows if r["from"] == mode]
        ax.semilogy([r["displace"] for r in sel], [r["tail_max"] for r in sel], style, label=label)
    ax.axhline(rows[0]["reference"], color="grey", lw=0.8, label="the same run without the fault")
    ax.set_xlabel("error at the restart (follower 2 displaced, 0.1 s after the kill)")
    ax.set_ylabel(f"largest error, last 2 s of {BASIN_S:g} s")
    ax.set_title("Theorem 11 under saturation: recovery against the error at restart")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


MODES = ("exec", "none")  # restarted, and the control without the fault


def _run(scenario, rate: float, seconds: float, out: pathlib.Path, faults: list[str], mode: str = "exec") -> dict:
    argv = [sys.executable, "-m", "smdob.cli", "run", str(scenario), "--duration", str(seconds),
            "--set", f"controller.rate_hz={rate:g}", "--out", str(out), "--no-figures"]  # fmt: skip
    for f in faults:
        argv += ["--fault", f]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    if not (out / "trajectories.npz").exists():
        raise RuntimeError(f"smdob run failed (status {r.returncode}): {(r.stderr.strip().splitlines() or [''])[-1]}")
    npz = np.load(out / "trajectories.npz")
    t, x, x0 = npz["t"], npz["x"], npz["x0"]
    e = np.abs(x[:, AGENT - 1] - x0).max(axis=-1)
    plant = json.loads((out / "reports" / "plant.json").read_text())
    if "fallback_ticks" not in plant:  # its start failed: the run never ran
        seen = ", ".join(plant.get("seen", [])) or "nobody"
        raise RuntimeError(f"the plant's start failed ({plant.get('error')}; it saw {seen}), status {r.returncode}")
    faults_run = json.loads((out / "run.json").read_text())["faults"]
    restarts = [f for f in faults_run if f["action"] == "restart"]
    row = {"with": "exec" if restarts else "none", "fallback": plant["fallback_ticks"][AGENT - 1]}
    row.update(recovery_of(t, e, KILL_S, BACK_S, within_s=TARGET_BACK_S))
    row["late_s"] = max((f.get("late_s", 0.0) for f in faults_run), default=0.0)  # the launcher's
    again = out / "reports" / f"controller-{AGENT}-restart1.json"
    if again.exists():
        rep = json.loads(again.read_text())
        row["first_command_s"] = rep["start_s"].get("first_command")
        row["start_s"] = rep["start_s"]
        row["resumed_from_tick"] = rep.get("resumed_from_tick")
    return row


def real_runs(scenario, rate: float, runs: int, seconds: float, modes=MODES) -> list[dict]:
    """``runs`` of each of ``modes``, alternating (this host's speed drifts within minutes)."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for r, mode in ((r, mode) for r in range(runs) for mode in modes):
            faults = (
                []
                if mode == "none"
                else [f"kill:controller-{AGENT}@{KILL_S:g}", f"restart:controller-{AGENT}@{BACK_S:g}"]
            )
            try:
                row = _run(scenario, rate, seconds, pathlib.Path(tmp) / f"r{r}-{mode}", faults, mode)
            except RuntimeError as exc:  # counted as a miss, and the bench goes on
                rows.append({"with": mode, "failed": str(exc), "ok": False})
                print(f"  run {r + 1:2d}, {mode:7s}: FAILED: {exc}", flush=True)
                continue
            row["ok"] = bool(
                row["fallback"] <= TARGET_FALLBACK * rate / 1000.0
                and row["peak"] <= TARGET_PEAK * row["pre_max"]
                and row["recovered"]
            )
            rows.append(row)
            print(_real_line(r, row), flush=True)
    return rows


def _real_line(r: int, row: dict) -> str:
    back, start = row["back_in_band_s"], row.get("first_command_s")
    started = "none" if start is None else f"{start:.2f} s"
    started = "" if row["with"] == "none" else f", start to first command {started}"
    if row.get("late_s", 0.0) > 0.05:  # the launcher saw the plant's start, or got to the fault, late
        started += f", faults injected up to {row['late_s']:.2f} s late"
    first = row.get("first_back_s")
    if row["with"] != "none" and first is not None and first != back:  # back from its bump, out again later
        started = f" (first back after {first:.2f} s){started}"
    return (
        f"  run {r + 1:2d}, {row['with']:7s}: fallback {row['fallback']:5d} ticks, peak {row['peak']:.3f} = "
        f"{row['peak'] / row['pre_max']:.2f}x pre-fault max {row['pre_max']:.3f}, back in band "
        f"{'never' if back is None else f'{back:.2f} s'}{started}{'  ok' if row['ok'] else ''}"
    )


def run_restart_bench(scenario, rate: float = 1000.0, runs: int = 10, seconds: float = 10.0, figure=None) -> int:
    sc = load(scenario, [f"duration_s={seconds:g}", f"controller.rate_hz={rate:g}"])
    print(f"smdob bench --restart: paper scenario, saturation on, controller-{AGENT} killed at {KILL_S:g} s")
    print("\nvirtual time, controller down for the gap (peak against the pre-fault maximum; from snapshot, a gap"
          f" past the {CATCH_UP_S:g} s catch-up cap from the snapshot's tick is anchored; outage: the controller"
          " kept running and only its commands were lost, what a bridge aims at):")  # fmt: skip
    for row in virtual_gaps(sc):
        back = row["back_in_band_s"]
        print(
            f"  gap {row['gap_s']:4.2f} s from {row['from']:8s}: peak {row['peak'] / row['pre_max']:5.2f}x, back in "
            f"band {'never' if back is None else f'{back:5.2f} s'}, largest error of the last 2 s {row['tail_max']:.3f}"
        )
    print(f"\nthe saturated basin: restarted 0.1 s after the kill, displaced at the restart, {BASIN_S:g} s runs")
    rows = basin(load(scenario, [f"duration_s={BASIN_S:g}", f"controller.rate_hz={rate:g}"]))
    print("  (recovered: the largest error of the last 2 s within 1.5x the run's without the fault; a long run's"
          " error outgrows the band before the kill, so that band is not the criterion here)")  # fmt: skip
    for r in rows:
        verdict = "recovered" if r["recovered"] else "NOT RECOVERED"
        print(f"  displaced {r['displace']:4.2f} from {r['from']:8s}: largest error of the last 2 s {r['tail_max']:.3f}"
              f" (without the fault {r['reference']:.3f}): {verdict}")  # fmt: skip
    if figure:
        draw_basin(rows, figure)
        print(f"  drawn: {figure}")
    if runs <= 0:
        return 0
    print(f"\nreal processes at {rate:g} Hz, restarted at {BACK_S:g} s from its snapshot, {runs} runs of each: "
          "exec'd at the restart, and no fault (the control), alternating")  # fmt: skip
    real = real_runs(scenario, rate, runs, seconds)
    for mode in MODES:
        _summary(mode, [r for r in real if r["with"] == mode], rate)
    return 0


def _summary(mode: str, rows: list[dict], rate: float) -> None:
    starts = [r["first_command_s"] for r in rows if r.get("first_command_s") is not None]
    ok = sum(r["ok"] for r in rows)
    origin = "exec"
    what = "no fault (the control)" if mode == "none" else f"restarted with {mode}"
    print(f"  {what}: targets met (fallback <= {TARGET_FALLBACK * rate / 1000:g}, peak <= "
          f"{TARGET_PEAK}x, back within {TARGET_BACK_S:g} s): {ok} of {len(rows)} (target: 9 of 10)")  # fmt: skip
    failed = [r for r in rows if "failed" in r]
    if failed:
        print(f"    {len(failed)} of them did not run (counted as misses): {failed[0]['failed']}")
    late = [
        r
        for r in rows
        if mode != "none"
        and "failed" not in r
        and not r["recovered"]
        and r.get("first_back_s") is not None
        and r["first_back_s"] <= TARGET_BACK_S
    ]
    if late:  # the misses back from the restart's bump in time, out of the band again later
        times = ", ".join(f"{r['first_back_s']:.2f}" for r in late)
        print(f"    of the runs not back within {TARGET_BACK_S:g} s, {len(late)} came back from the restart's bump "
              f"within it (after {times} s) and left the band again later")  # fmt: skip
    if starts:
        print(f"    {origin} to first command: median {statistics.median(starts):.2f} s of {len(starts)} "
              f"(min {min(starts):.2f}, max {max(starts):.2f}; target 0.5 s)")  # fmt: skip
        print(f"    its phases, median (max) s: {phase_medians([r['start_s'] for r in rows if r.get('start_s')])}")


def phase_medians(marks: list[dict]) -> str:
    """Each start-up phase's length (from the previous phase's end; the first from exec),
    median and largest over the runs that reached it: ``"imports 0.450 (0.510), ..."``."""
    lengths: dict[str, list[float]] = {}
    for m in marks:
        last = 0.0
        for phase, end in m.items():
            lengths.setdefault(phase, []).append(end - last)
            last = end
    return ", ".join(
        f"{phase.replace('_', ' ')} {statistics.median(v):.3f} ({max(v):.3f})" for phase, v in lengths.items()
    )
