"""``smdob sweep --transport zenoh``: chosen grid points again over real processes.

Each point runs as ``smdob run`` does (the plant, one controller process per follower
and the recorder, real time over zenoh) with the same ``[network]`` table, so the same
seeded channels act in the delay lines of the receiving processes.  Its row (``kind``
``zenoh``) sits next to its virtual twin, the grid row with the same protocol, point and
seed, and ``twin_ratio`` is the zenoh run's tail tracking RMS over the twin's.  The two
cannot agree exactly: the real loop misses deadlines on a loaded machine, the real
network adds its own sub-millisecond latency, and a message's fate is drawn in the
order it arrives, which real time can shuffle.
"""

from __future__ import annotations

import json
import pathlib
import sys
import warnings

from ..nodes.launcher import launch
from ..results.metrics import summarize
from ..results.replay import trajectories_from_recording
from ..scenario import ScenarioError, load
from .grid import SUMMARY_KEYS, Point, SweepOptions, channel_prefixes, point_overrides


def parse_points(text: str, grid: dict) -> list[tuple[float, float]]:
    if not text:
        return [(grid["delays"][len(grid["delays"]) // 2], grid["drops"][len(grid["drops"]) // 2])]
    points = []
    for item in text.split(","):
        try:
            d, p = (float(v) for v in item.split(":"))
        except ValueError:
            raise ScenarioError(f"--zenoh-points {item!r}: expected DELAY_MS:DROP, e.g. 10:0.2") from None
        if not (d >= 0 and 0 <= p <= 1):
            raise ScenarioError(f"--zenoh-points {item!r}: delay >= 0 and drop in [0, 1]")
        points.append((d, p))
    return points


def run_zenoh_points(args: SweepOptions, base, grid: dict, rows: list[dict], out: pathlib.Path) -> list[dict]:
    result = []
    seed, jitter = grid["seeds"][0], grid["jitters"][0]
    for proto in grid["protocols"]:
        for d, p in parse_points(args.zenoh_points, grid):
            pt = Point(proto, d, p, jitter, seed, "zenoh")
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sc = load(args.scenario, [*args.overrides, *point_overrides(pt, channel_prefixes(grid["channels"]))])
            run_dir = out / "zenoh" / f"{proto}-delay{d:g}-drop{p:g}-seed{seed}"
            run_dir.mkdir(parents=True, exist_ok=True)
            print(
                f"smdob sweep: over zenoh, {proto} delay {d:g} ms drop {p:g} seed {seed} "
                f"({sc.duration_s:g} s in real time)",
                file=sys.stderr,
            )
            res = launch(sc, run_dir, lockstep=False)
            rec = run_dir / "recording.msgpack"
            if res["failed"] or not rec.exists():
                raise ScenarioError(f"the zenoh run at {d:g} ms, {p:g} failed ({res['failed']}); see {run_dir}/logs/")
            tr, _ = trajectories_from_recording(sc, rec, sc.ticks, wall_s=res["wall_s"], run=res["run"])
            s = summarize(sc, tr)
            sent = lost = 0
            for rp in (run_dir / "reports").glob("*.json"):
                net = json.loads(rp.read_text()).get("network")
                for link in (net or {}).get("links", {}).values():
                    sent, lost = sent + link["sent"], lost + link["lost"]
            twin = next(
                (
                    r
                    for r in rows
                    if r["kind"] == "grid"
                    and r["protocol"] == proto
                    and r["delay_ms"] == d
                    and r["drop"] == p
                    and r["jitter_ms"] == jitter
                    and r["seed"] == seed
                ),
                None,
            )
            row = {
                **pt.__dict__,
                **{key: s[key] for key in SUMMARY_KEYS},
                "realised_loss": lost / sent if sent else None,
                "wall_s": res["wall_s"],
                "run_dir": str(run_dir),
            }
            if twin is not None and twin["tracking_rms_tail"] and s["tracking_rms_tail"]:
                row["twin_tracking_rms_tail"] = twin["tracking_rms_tail"]
                row["twin_ratio"] = s["tracking_rms_tail"] / twin["tracking_rms_tail"]
            result.append(row)
            twin_txt = (
                f"virtual twin {row['twin_tracking_rms_tail']:.4g}, ratio {row['twin_ratio']:.3f}"
                if "twin_ratio" in row
                else "no virtual twin in the grid"
            )
            rms, loss = s["tracking_rms_tail"], row["realised_loss"]
            print(
                f"zenoh {proto} delay {d:g} ms drop {p:g}: tail tracking RMS "
                f"{'n/a' if rms is None else f'{rms:.4g}'}, {twin_txt}, realised loss "
                f"{'n/a' if loss is None else f'{loss:.4f}'}"
            )
    return result
