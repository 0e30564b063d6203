"""What a run leaves on disk and on the terminal: summary.json, trajectories.npz, figures, a table."""

from __future__ import annotations

import json
import pathlib
import time

import numpy as np

from ..scenario import Scenario
from .trajectories import Trajectories

TABLE_KEYS = (
    ("stable", "stable"),
    ("tracking_rms_tail", "tracking RMS (tail)"),
    ("tracking_max_tail", "tracking max (tail)"),
    ("velocity_rms_tail", "velocity RMS (tail)"),
    ("unmatched_estimation_rms_tail", "dh estimation RMS (tail)"),
    ("saturation_fraction", "saturated commands"),
    ("wall_s", "wall time [s]"),
    ("real_time_ok", "real time held"),  # smdob run only: no process missed over 5 % of its deadlines
)
OPTIONAL = {"real_time_ok"}


def default_out_dir(sc: Scenario, root: str | pathlib.Path = "runs") -> pathlib.Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return pathlib.Path(root) / f"{sc.name}-{sc.protocol.protocol}-{stamp}"


def write_run(
    sc: Scenario, tr: Trajectories, summary: dict, out_dir: pathlib.Path, figures: bool = True
) -> list[pathlib.Path]:
    """Write summary.json, scenario.json (the scenario as run), trajectories.npz and the figures."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    (out_dir / "scenario.json").write_text(json.dumps(sc.raw, indent=2) + "\n", encoding="utf-8")
    np.savez(out_dir / "trajectories.npz", **tr.arrays())  # uncompressed: zlib took 6.7 s of a 1000-follower run
    written = [out_dir / "summary.json", out_dir / "scenario.json", out_dir / "trajectories.npz"]
    if figures:
        from .figures import write_figures  # matplotlib only when figures are wanted

        written += write_figures(sc, tr, out_dir)
    return written


def _fmt(value) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "NO"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def table(summary: dict) -> str:
    """The few numbers a person reads first, one per line."""
    head = (
        f"{summary['scenario']}: protocol {summary['protocol']}, leader velocity "
        f"{summary['leader_velocity']}, {summary['duration_s']:g} s at {summary['rate_hz']:g} Hz"
    )
    width = max(len(label) for _, label in TABLE_KEYS)
    rows = [
        f"  {label:<{width}}  {_fmt(summary.get(key))}"
        for key, label in TABLE_KEYS
        if key not in OPTIONAL or summary.get(key) is not None
    ]
    ranked = [r for r in summary.get("followers") or [] if r["tracking_rms_tail"] is not None]
    if len(ranked) > 1:
        w = max(ranked, key=lambda r: r["tracking_rms_tail"])
        rows.append(f"  {'worst follower':<{width}}  agent {w['agent']} (tracking RMS {w['tracking_rms_tail']:.4g})")
    return "\n".join([head, *rows])
