"""``smdob sweep SCENARIO --axis KEY=V1,V2,... [--axis ...]``: tracking and estimation over the
grid of any scenario keys, in virtual time.

Each ``--axis`` is a dotted scenario key and its values (TOML values, as ``--set`` takes
them: ``--axis sensors.noise.x=0,1e-4,1e-3`` or ``--axis controller.scheme=euler,implicit``).
Every point of the product of the axes, per protocol and seed, is one run: of
:func:`smdob.sim.network.simulate_network` when the scenario has a ``[network]`` (the
network's seed the point's), else of :func:`smdob.sim.runner.simulate`.  The seed is also
``sensors.seed`` when the scenario has ``[sensors]``, so the seeds are draws of the noise.
The network grid's ``--delay-ms``/``--drop`` do not apply here: a delay or a drop rate is an
axis like any other (``--axis network.default.delay_ms=0,10``).  The outputs:

- ``axes.csv`` and ``axes.json``: one row per run (the axes' values, protocol, seed, the
  summary's tail tracking and dh-estimation errors);
- ``axis_<key>.png``: median tail tracking and dh-estimation RMS against each numeric axis
  (log-log where the values allow), a line per value of the other axes; ``heatmap_axes.png``
  for two axes;
- per numeric axis of three values or more, per combination of the others: the knee, the
  smallest value whose median error is twice the one at the axis's smallest value (0, the
  noise-free point, or a stand-in for it), and the exponent ``q`` of
  ``error - error(smallest) ~ c value**q`` fitted from the knee on;
- per protocol and numeric axis (the others at their first value), the threshold: the
  largest value whose median tail tracking RMS stays within ``--threshold`` (default
  ``--threshold-factor`` times the error at the axis's first value), bisected between the
  last good grid value and the first bad one, as the network grid's thresholds are.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import multiprocessing
import pathlib
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

import numpy as np

from ..nodes import bytecode
from ..results.metrics import summarize
from ..scenario import ScenarioError, load, load_text, parse_value
from .grid import PROTOCOLS
from .thresholds import _boundary

KEYS = ("stable", "tracking_rms_tail", "tracking_max_tail", "unmatched_estimation_rms_tail", "diverged_at_s")


@dataclass(frozen=True)
class AxisPoint:
    protocol: str
    values: tuple  # one per axis, in the axes' order
    seed: int
    kind: str = "grid"  # or bisect-<key>


def parse_axes(texts) -> list[tuple[str, list]]:
    """``[(key, values), ...]`` of the ``--axis KEY=V1,V2`` options; one-line errors naming them."""
    axes = []
    for text in texts:
        key, sep, rest = text.partition("=")
        key = key.strip()
        if not sep or not key or not rest.strip():
            raise ScenarioError(f"--axis {text!r}: expected KEY=V1,V2,... with a dotted scenario key")
        values = [parse_value(v.strip()) for v in _split(rest)]  # a list or a table per point too
        if key in (k for k, _ in axes):
            raise ScenarioError(f"--axis {key}: given twice")
        if len(set(map(repr, values))) != len(values):
            raise ScenarioError(f"--axis {key}: a value is given twice")
        axes.append((key, values))
    return axes


def _split(text: str) -> list[str]:
    """Comma-separated values, commas inside brackets or braces kept (``[1, 2],[3, 4]``)."""
    out, depth, cur = [], 0, ""
    for ch in text:
        depth += ch in "[{"
        depth -= ch in "]}"
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [v for v in out if v.strip()]


def _numeric(values) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _setting(key: str, value) -> str:
    return f"{key}={json.dumps(value) if isinstance(value, str) else _toml(value)}"


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("nan" if value != value else ("inf" if value > 0 else "-inf"))
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + "}"
    return json.dumps(value) if isinstance(value, str) else repr(value)


def point_settings(keys, p: AxisPoint, raw_sections: set) -> list[str]:
    over = [f"controller.protocol={p.protocol}", *(_setting(k, v) for k, v in zip(keys, p.values))]
    if "network" in raw_sections:
        over.append(f"network.seed={p.seed}")
    if "sensors" in raw_sections:
        over.append(f"sensors.seed={p.seed}")
    return over


_WORKER: dict = {}


def _init(path: str, overrides: list[str], keys: list[str]) -> None:
    warnings.simplefilter("ignore")  # the parent showed the scenario's warnings
    p = pathlib.Path(path)
    _WORKER.update(text=p.read_text(encoding="utf-8"), suffix=p.suffix, overrides=overrides, keys=keys)


def run_axis_point(p: AxisPoint, sections: set) -> dict:
    w = _WORKER
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = load_text(w["text"], w["suffix"], [*w["overrides"], *point_settings(w["keys"], p, sections)])
    if sc.network is not None:
        from ..sim.network import simulate_network

        tr, _ = simulate_network(sc)
    else:
        from ..sim.runner import simulate

        tr = simulate(sc)
    s = summarize(sc, tr)
    row = {"protocol": p.protocol, "seed": p.seed, "kind": p.kind, "wall_s": tr.wall_s}
    row.update({k: v for k, v in zip(w["keys"], p.values)})
    row.update({k: s[k] for k in KEYS})
    row["values"] = list(p.values)
    return row


class AxisRunner:
    """Axis points on a pool of spawned processes (in this one for ``jobs`` 1); the
    thresholds' bisection calls :meth:`run` as the network grid's does."""

    def __init__(self, path: str, overrides: list[str], keys: list[str], jobs: int, sections: set):
        self.sections = sections
        if jobs > 1:
            ctx = multiprocessing.get_context("spawn")  # no numba state crosses a fork
            bytecode.refresh()
            self.pool = ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init, initargs=(path, overrides, keys))
        else:
            self.pool = None
            _init(path, overrides, keys)

    def run(self, points, progress=None) -> list[dict]:
        if self.pool is None:
            rows = []
            for p in points:
                rows.append(run_axis_point(p, self.sections))
                if progress:
                    progress.step(_label(p))
            return rows
        rows = [None] * len(points)
        futures = {self.pool.submit(run_axis_point, p, self.sections): i for i, p in enumerate(points)}
        for fut in as_completed(futures):
            rows[futures[fut]] = fut.result()
            if progress:
                progress.step(_label(points[futures[fut]]))
        return rows

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown()


def _label(p: AxisPoint) -> str:
    return f"{p.protocol} " + " ".join(f"{v}" for v in p.values) + f" seed {p.seed}"


def median_of(rows, key: str):
    """Median of ``key`` over the rows (seeds); NaN when a run is unstable or has none."""
    if not rows or any(not r["stable"] or r.get(key) is None for r in rows):
        return math.nan
    return float(np.median([r[key] for r in rows]))


def run_axes(args) -> int:
    from .pool import Progress

    axes = parse_axes(args.axis)
    keys = [k for k, _ in axes]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        base = load(args.scenario, args.overrides)
    for w in caught:
        print(f"smdob: warning: {w.message}", file=sys.stderr)
    protocols = [p for p in (args.protocols or base.protocol.protocol).split(",") if p]
    bad = [p for p in protocols if p not in PROTOCOLS]
    if bad:
        raise ScenarioError(f"--protocols: unknown protocol {bad[0]!r} (theorem11, theorem7, none)")
    if args.seeds < 1:
        raise ScenarioError("--seeds: must be >= 1")
    seeds = list(range(args.seed0, args.seed0 + args.seeds))
    sections = set(base.raw)
    for key, values in axes:  # every value checked now, one line naming the key, not in a worker
        sections.add(key.split(".")[0])
        for v in values:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    load(args.scenario, [*args.overrides, _setting(key, v)])
                except ScenarioError as exc:
                    raise ScenarioError(f"--axis {key}={v!r}: {exc}") from None
    points = [
        AxisPoint(proto, values, s)
        for proto in protocols
        for values in itertools.product(*(v for _, v in axes))
        for s in seeds
    ]
    out = pathlib.Path(args.out or f"runs/sweep-axes-{base.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScenarioError(f"--out {out}: cannot create the output folder ({exc.strerror})") from None
    import os

    jobs = args.jobs or os.cpu_count() or 1
    if jobs < 1:
        raise ScenarioError("--jobs: must be >= 1")
    print(
        f"smdob sweep: {len(points)} runs of {base.duration_s:g} s ({base.name}) on {jobs} processes", file=sys.stderr
    )
    runner = AxisRunner(str(args.scenario), list(args.overrides), keys, jobs, sections)
    wall0 = time.perf_counter()
    log: list[dict] = []
    try:
        rows = runner.run(points, Progress(len(points)))
        grid_wall = time.perf_counter() - wall0
        limits = {} if args.no_thresholds else _thresholds(runner, rows, protocols, axes, seeds, args, log)
    finally:
        runner.close()
    all_rows = rows + log
    knee = knees(rows, protocols, axes)
    _write_csv(all_rows, keys, out / "axes.csv")
    result = {
        "scenario": base.name,
        "duration_s": base.duration_s,
        "axes": {k: v for k, v in axes},
        "protocols": protocols,
        "seeds": seeds,
        "runs": len(points),
        "jobs": jobs,
        "grid_wall_s": grid_wall,
        "thresholds": limits,
        "knees": knee,
        "rows": all_rows,
    }
    (out / "axes.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    written = [out / "axes.csv", out / "axes.json"]
    if not args.no_figures:
        written += _figures(rows, protocols, axes, out)
    print(table(rows, protocols, axes, limits))
    if knee:
        print(f"knees (the error {KNEE_FACTOR:g} times its value at the smallest) and the fitted growth past them:")
        print("\n".join(knee_lines(knee)))
    print(
        f"{len(points)} runs in {grid_wall:.1f} s on {jobs} processes" + (f", {len(log)} bisection runs" if log else "")
    )
    print(f"wrote {out}/: " + ", ".join(p.name for p in written))
    return 0


KNEE_FACTOR = 2.0  # the knee: where the error first reaches this many times its value at the axis's first


def knees(rows, protocols, axes) -> list[dict]:
    """Per protocol, numeric axis of three values or more and combination of the other axes,
    per metric (tail tracking, dh estimation): the error at the axis's smallest value (the
    reference: 0, the noise-free point, or a value small enough to stand for it, as a
    quantum must be > 0), the knee (the smallest value whose median error is KNEE_FACTOR
    times the reference or more) and the exponent ``q`` of ``error - reference ~ c value**q``
    fitted, least squares in log-log, over the values from the knee on (None with fewer
    than two)."""
    out = []
    for proto in protocols:
        for a, (key, values) in enumerate(axes):
            xs = sorted(values)
            if not _numeric(values) or len(xs) < 3:
                continue
            others = [v for b, (_, v) in enumerate(axes) if b != a]
            for combo in itertools.product(*others):
                at = {k: c for k, c in zip([k for b, (k, _) in enumerate(axes) if b != a], combo)}
                for metric in ("tracking_rms_tail", "unmatched_estimation_rms_tail"):
                    ys = []
                    for x in xs:
                        vals = list(combo)
                        vals.insert(a, x)
                        ys.append(median_of(_cell(rows, proto, vals), metric))
                    entry = {
                        "protocol": proto,
                        "axis": key,
                        "others": at,
                        "metric": metric,
                        "at_first": ys[0],
                        "first": xs[0],
                    }
                    entry.update(_knee(xs, ys))
                    out.append(entry)
    return out


def _knee(xs, ys) -> dict:
    y0 = ys[0]
    if not math.isfinite(y0) or y0 <= 0:
        return {"knee": None, "exponent": None, "c": None}
    knee = next((x for x, y in zip(xs[1:], ys[1:]) if not y < KNEE_FACTOR * y0), None)  # NaN (unstable) counts
    if knee is None:
        return {"knee": None, "exponent": None, "c": None}
    pts = [(x, y - y0) for x, y in zip(xs, ys) if x >= knee and math.isfinite(y) and y > y0]
    if len(pts) < 2:
        return {"knee": knee, "exponent": None, "c": None}
    q, logc = np.polyfit(np.log([p[0] for p in pts]), np.log([p[1] for p in pts]), 1)
    return {"knee": knee, "exponent": float(q), "c": float(math.exp(logc))}


def knee_lines(entries) -> list[str]:
    lines = []
    for e in entries:
        others = ", ".join(f"{k} {_fmt(v)}" for k, v in e["others"].items())
        name = "tracking" if e["metric"].startswith("tracking") else "dh estimation"
        if e["knee"] is None:
            what = "no knee on the grid"
        elif e["exponent"] is None:
            what = f"knee {_fmt(e['knee'])}"
        else:
            what = f"knee {_fmt(e['knee'])}, then + {e['c']:.3g} * value^{e['exponent']:.2f}"
        at = f"{e['at_first']:.3g} at {_fmt(e['first'])}"
        lines.append(f"  {e['protocol']} {name} over {e['axis']} ({others}): {at}, {what}")
    return lines


def _cell(rows, protocol, values):
    return [r for r in rows if r["protocol"] == protocol and r["values"] == list(values) and r["kind"] == "grid"]


def _thresholds(runner, rows, protocols, axes, seeds, args, log) -> dict:
    """Per protocol and numeric axis, the others at their first value: the largest value that
    keeps the median tail tracking RMS within the threshold (see the module's docstring)."""
    firsts = [v[0] for _, v in axes]
    out = {}
    for proto in protocols:
        for a, (key, values) in enumerate(axes):
            if not _numeric(values) or len(values) < 2:
                continue
            order = sorted(values)

            def at(v, firsts=firsts, a=a):
                return tuple(v if b == a else f for b, f in enumerate(firsts))

            scores = [(v, median_of(_cell(rows, proto, at(v)), "tracking_rms_tail")) for v in order]
            scores = [(v, math.inf if math.isnan(s) else s) for v, s in scores]
            threshold = args.threshold if args.threshold is not None else args.threshold_factor * scores[0][1]
            others_at = {k: firsts[b] for b, (k, _) in enumerate(axes) if b != a}
            entry = {"threshold": threshold, "at_first_value": scores[0][1], "others_at": others_at}
            if not math.isfinite(threshold):
                out[f"{proto}:{key}"] = {**entry, "largest_good": None, "note": "no finite error at the first value"}
                continue

            def make_point(v, s, proto=proto, at=at, key=key):
                return AxisPoint(proto, at(v), s, f"bisect-{key}")

            top = order[-1]
            beyond = [top * 2**i for i in range(1, 4)] if top > 0 else []
            tol = (order[-1] - order[0]) / 200 if order[-1] > order[0] else 0.0
            lim = _boundary(runner, scores, threshold, args.bisect_steps, tol, seeds, log, make_point, beyond)
            out[f"{proto}:{key}"] = {**entry, "largest_good": lim}
    return out


COLUMNS_AFTER = ("protocol", "seed", *KEYS, "wall_s", "kind")


def _write_csv(rows, keys, path: pathlib.Path) -> None:
    cols = [*keys, *COLUMNS_AFTER]
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})


def table(rows, protocols, axes, limits) -> str:
    """Per protocol, a line per grid point: the axes' values, the medians over the seeds of
    the tail tracking and dh-estimation RMS; then the thresholds."""
    keys = [k for k, _ in axes]
    lines = []
    for proto in protocols:
        lines.append(f"{proto}: median over seeds of the tail RMS")
        lines.append("  " + "".join(f"{k:>24}" for k in keys) + f"{'tracking':>12}{'dh estim.':>12}")
        for values in itertools.product(*(v for _, v in axes)):
            cell = _cell(rows, proto, values)
            tr, dh = median_of(cell, "tracking_rms_tail"), median_of(cell, "unmatched_estimation_rms_tail")
            shown = "".join(f"{_fmt(v):>24}" for v in values)
            lines.append(
                "  "
                + shown
                + ("    unstable" if math.isnan(tr) else f"{tr:>12.4g}")
                + ("" if math.isnan(dh) else f"{dh:>12.4g}")
            )
        for key, _ in axes:
            lim = limits.get(f"{proto}:{key}")
            if lim is None:
                continue
            good = lim.get("largest_good")
            if good is None:
                what = lim.get("note", "none (the first value already fails)")
            elif good["bound"] == "at least":
                what = f">= {good['value']:g} (nothing tried failed)"
            else:
                what = f"{good['value']:.4g} (first bad {good['first_bad']:g})"
            lines.append(f"  threshold {lim['threshold']:.4g} on {key}: largest tolerable value {what}")
    return "\n".join(lines)


def _fmt(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _figures(rows, protocols, axes, out: pathlib.Path) -> list[pathlib.Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for a, (key, values) in enumerate(axes):
        if not _numeric(values):
            continue
        xs = sorted(values)
        others = [v for b, (_, v) in enumerate(axes) if b != a]
        fig, axs = plt.subplots(1, 2, figsize=(11, 4.2), squeeze=False)
        for metric, ax in zip(("tracking_rms_tail", "unmatched_estimation_rms_tail"), axs[0]):
            for proto in protocols:
                for combo in itertools.product(*others):
                    ys = []
                    for x in xs:
                        vals = list(combo)
                        vals.insert(a, x)
                        ys.append(median_of(_cell(rows, proto, vals), metric))
                    name = ", ".join(_fmt(c) for c in combo)
                    ax.plot(xs, ys, marker="o", label=f"{proto} {name}".strip())
            positive = [x for x in xs if x > 0]
            if len(positive) >= 2:
                ax.set_xscale("symlog", linthresh=min(positive))
            ax.set_yscale("log")
            ax.set_xlabel(key)
            ax.set_ylabel(f"{'tail tracking' if metric.startswith('tracking') else 'tail dh estimation'} RMS (median)")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
        fig.tight_layout()
        path = out / f"axis_{key.replace('.', '_')}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    if len(axes) == 2 and len(protocols) >= 1:
        (k1, v1), (k2, v2) = axes
        med = np.array([[median_of(_cell(rows, protocols[0], (a, b)), "tracking_rms_tail") for b in v2] for a in v1])
        fig, ax = plt.subplots(figsize=(6, 4.5))
        im = ax.imshow(np.ma.masked_invalid(med), origin="lower", aspect="auto", cmap="viridis")
        ax.set_facecolor("#d62728")
        ax.set_xticks(range(len(v2)), [_fmt(b) for b in v2])
        ax.set_yticks(range(len(v1)), [_fmt(a) for a in v1])
        for i in range(len(v1)):
            for j in range(len(v2)):
                ax.text(j, i, "unstable" if np.isnan(med[i, j]) else f"{med[i, j]:.3g}", ha="center", va="center",
                        fontsize=8, color="white")  # fmt: skip
        ax.set_xlabel(k2)
        ax.set_ylabel(k1)
        ax.set_title(f"{protocols[0]}: tail tracking RMS, median over seeds")
        fig.colorbar(im, ax=ax)
        fig.tight_layout()
        path = out / "heatmap_axes.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    return written
