"""What the processes of a run left in ``DIR/reports/``, summed up for ``summary.json``."""

from __future__ import annotations

import json
import pathlib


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
        out["processes"][name] = {
            k: t.get(k)
            for k in (
                "deadline_miss_fraction",
                "jitter_p50_s",
                "jitter_p99_s",
                "ticks_due",
                "ticks_run",
                "missed",
                "wall_s",
                "started_wall",
            )
        }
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
    return out
