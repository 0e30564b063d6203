"""What the processes of a run left in ``DIR/reports/``, summed up for ``summary.json``."""

from __future__ import annotations

import json
import pathlib

# A run whose processes miss more than this share of their deadlines did not hold real time.
REAL_TIME_MISS_LIMIT = 0.05
TIMING_KEYS = ("deadline_miss_fraction", "jitter_p50_s", "jitter_p99_s", "work_p50_s", "work_p99_s", "ticks_due",
               "ticks_run", "missed", "wall_s", "started_wall", "cpu_per_s", "cpu_user_s", "cpu_system_s",
               "peak_rss_mib")  # fmt: skip


def timing_summary(out_dir: pathlib.Path, info: dict) -> dict:
    """The timing telemetry of summary.json, from the reports each process left."""
    reports = {}
    for name in info["processes"]:
        path = out_dir / "reports" / f"{name}.json"
        if path.exists():
            reports[name] = json.loads(path.read_text(encoding="utf-8"))
    out = {"processes": {}, "rejected": {}, "edges": {}}
    for name, r in reports.items():
        t = r.get("timing", {})
        out["processes"][name] = {k: t.get(k) for k in TIMING_KEYS}
        if "steps" in r:
            out["processes"][name]["steps"] = r["steps"]
        out["rejected"][name] = r.get("rejected", {})
        for key, e in r.get("edges", {}).items():
            out["edges"][f"{name}<-{key}"] = {
                "age_p99_s": e["age_s"]["p99"],
                "network_p50_s": e["network_s"]["p50"],
                "network_p99_s": e["network_s"]["p99"],
                "waiting_p50_s": e["waiting_s"]["p50"],
                "waiting_p99_s": e["waiting_s"]["p99"],
                "samples": e["age_s"]["n"],
            }
    plant = reports.get("plant", {})
    out["sensor_to_command_latency_s"] = plant.get("sensor_to_command_latency_s")
    out["command_network_s"] = plant.get("command_network_s")
    out["fallback_ticks"] = plant.get("fallback_ticks")
    out["plant_ticks"] = plant.get("ticks")
    out["recorder_frames"] = reports.get("recorder", {}).get("frames")
    cpu = [p["cpu_per_s"] for p in out["processes"].values() if p.get("cpu_per_s") is not None]
    out["cpu_total_per_s"] = sum(cpu) if cpu else None
    out.update(real_time_verdict(out["processes"]))
    return out


def real_time_verdict(processes: dict) -> dict:
    """``real_time_ok``: no process missed more than REAL_TIME_MISS_LIMIT of its deadlines
    (None when no process kept a fixed-rate loop: lockstep); ``worst_process`` and its share."""
    misses = {n: p.get("deadline_miss_fraction") for n, p in processes.items()}
    misses = {n: m for n, m in misses.items() if m is not None}
    if not misses:
        return {"real_time_ok": None, "worst_process": None, "worst_miss_fraction": None}
    worst = max(misses, key=misses.get)
    return {"real_time_ok": misses[worst] <= REAL_TIME_MISS_LIMIT, "worst_process": worst,
            "worst_miss_fraction": misses[worst]}  # fmt: skip


def clocks_summary(sc, out_dir: pathlib.Path, info: dict, lockstep: bool) -> dict:
    """``summary.json``'s ``clocks`` with ``[clocks]`` (nothing without): per follower, what its
    controller process's clock did (its report's ``clock``,
    :class:`plant_sim.hardware.ClockRecord`; None for a process with no report), or None in
    lockstep, where the plant's ticks clock every step."""
    if sc.clocks is None:
        return {}
    if lockstep:
        return {"clocks": None}
    out = {}
    for name, spec in info["processes"].items():
        if spec.get("role") != "controller":
            continue
        path = out_dir / "reports" / f"{name}.json"
        clock = json.loads(path.read_text(encoding="utf-8")).get("clock") if path.exists() else None
        for a in spec["agents"]:
            out[str(a)] = clock
    return {"clocks": dict(sorted(out.items(), key=lambda kv: int(kv[0])))}
