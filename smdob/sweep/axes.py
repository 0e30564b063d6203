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
- with ``--against KEY=VALUE`` (``KEY`` one of the axes), each point's median errors over
  those of the point with ``KEY`` at ``VALUE`` and the other axes equal, in the table and in
  ``axes.json`` (``--axis controller.precision=double,float --against
  controller.precision=double``: the float core against the double one);
- per protocol and numeric axis (the others at their first value), the threshold: the
  largest value whose median tail tracking RMS stays within ``--threshold`` (default
  ``--threshold-factor`` times the error at the axis's first value), bisected between the
  last good grid value and the first bad one, as the network grid's thresholds are.
"""

from __future__ import annotations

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

from ..nodes import bytecode
from ..results.metrics import summarize
from ..scenario import ScenarioError, load, load_text, parse_value
from .axes_report import (
    KEYS,
    KNEE_FACTOR,
    cell,
    figures,
    knee_lines,
    knees,
    median_of,
    numeric,
    ratios,
    table,
    write_csv,
)
from .grid import PROTOCOLS
from .thresholds import boundary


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


def parse_against(text: str | None, axes) -> tuple[int, object] | None:
    """``--against KEY=VALUE``: the index of axis ``KEY`` and the value, one of its own; a
    one-line error naming the option otherwise."""
    if text is None:
        return None
    key, sep, value = text.partition("=")
    key = key.strip()
    names = [k for k, _ in axes]
    if not sep or key not in names:
        raise ScenarioError(f"--against {text!r}: expected KEY=VALUE with KEY one of the axes ({', '.join(names)})")
    a = names.index(key)
    want = parse_value(value.strip())
    found = [v for v in axes[a][1] if repr(v) == repr(want)]
    if not found:
        raise ScenarioError(f"--against {text!r}: {want!r} is not a value of --axis {key}")
    return a, found[0]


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


def _checked(args):
    """The sweep's scenario, protocols, seeds and axes, every value checked now (one line
    naming the key, not in a worker)."""
    axes = parse_axes(args.axis)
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
    for key, values in axes:
        sections.add(key.split(".")[0])
        for v in values:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    load(args.scenario, [*args.overrides, _setting(key, v)])
                except ScenarioError as exc:
                    raise ScenarioError(f"--axis {key}={v!r}: {exc}") from None
    return base, axes, protocols, seeds, sections


def run_axes(args) -> int:
    import os

    from .pool import Progress

    base, axes, protocols, seeds, sections = _checked(args)
    against = parse_against(args.against, axes)
    keys = [k for k, _ in axes]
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
    ratio = ratios(rows, protocols, axes, against)
    write_csv(all_rows, keys, out / "axes.csv")
    result = {
        "scenario": base.name, "duration_s": base.duration_s, "axes": {k: v for k, v in axes},
        "protocols": protocols, "seeds": seeds, "runs": len(points), "jobs": jobs, "grid_wall_s": grid_wall,
        "thresholds": limits, "knees": knee, "against": args.against, "ratios": ratio, "rows": all_rows,
    }  # fmt: skip
    (out / "axes.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    written = [out / "axes.csv", out / "axes.json"]
    if not args.no_figures:
        written += figures(rows, protocols, axes, out)
    print(table(rows, protocols, axes, limits, against))
    if knee:
        print(f"knees (the error {KNEE_FACTOR:g} times its value at the smallest) and the fitted growth past them:")
        print("\n".join(knee_lines(knee)))
    print(
        f"{len(points)} runs in {grid_wall:.1f} s on {jobs} processes" + (f", {len(log)} bisection runs" if log else "")
    )
    print(f"wrote {out}/: " + ", ".join(p.name for p in written))
    return 0


def _thresholds(runner, rows, protocols, axes, seeds, args, log) -> dict:
    """Per protocol and numeric axis, the others at their first value: the largest value that
    keeps the median tail tracking RMS within the threshold (see the module's docstring)."""
    firsts = [v[0] for _, v in axes]
    out = {}
    for proto in protocols:
        for a, (key, values) in enumerate(axes):
            if not numeric(values) or len(values) < 2:
                continue
            order = sorted(values)

            def at(v, firsts=firsts, a=a):
                return tuple(v if b == a else f for b, f in enumerate(firsts))

            scores = [(v, median_of(cell(rows, proto, at(v)), "tracking_rms_tail")) for v in order]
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
            lim = boundary(runner, scores, threshold, args.bisect_steps, tol, seeds, log, make_point, beyond)
            out[f"{proto}:{key}"] = {**entry, "largest_good": lim}
    return out
