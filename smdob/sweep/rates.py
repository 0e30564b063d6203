"""``smdob sweep SCENARIO --rates 100,200,500,1000 --schemes euler,substeps,implicit``:
the observers' accuracy against the control rate, per discretisation, in process.

Every (scheme, rate) runs the scenario twice in virtual time: as it is, and with
``plant.saturation = false``.  The outputs:

- ``rates.csv`` and ``rates.json``: one row per (scheme, rate): the unmatched estimation
  RMS (the scenario as it is), the tail tracking RMS without and with saturation, the
  share of clipped commands, and what one protocol step of the scenario's followers
  costs (us, median over blocks, on the inputs recorded in the run of the scenario as
  it is, timed in this process after the pool: :mod:`smdob.sim.step_cost`);
- ``error_vs_rate.png``: estimation and tracking error against rate, log-log, a line
  per scheme;
- the table on stdout.
"""

from __future__ import annotations

import csv
import json
import multiprocessing
import pathlib
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor

from controller.params import SCHEMES

from ..results.metrics import summarize
from ..scenario import ScenarioError, load
from ..sim.runner import simulate
from ..sim.step_cost import inputs_of, scheme_step_time

COLUMNS = (
    "scheme",
    "rate_hz",
    "dh_estimation_rms",
    "tracking_rms_no_saturation",
    "tracking_rms_saturation",
    "clipped",
    "stable",
    "step_us",
)


def parse_rates(text: str) -> list[float]:
    try:
        rates = [float(r) for r in text.split(",") if r.strip()]
    except ValueError:
        raise ScenarioError(f"--rates: expected comma-separated rates in Hz, got {text!r}") from None
    if not rates or any(not r > 0 for r in rates):
        raise ScenarioError(f"--rates: every rate must be a number > 0, got {text!r}")
    return sorted(set(rates))


def parse_schemes(text: str) -> list[str]:
    schemes = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in schemes if s not in SCHEMES]
    if not schemes or bad:
        raise ScenarioError(f"--schemes: expected some of {', '.join(SCHEMES)}, got {text!r}")
    return list(dict.fromkeys(schemes))


def _case(path: str, overrides: list[str], scheme: str, rate: float, saturated: bool) -> dict:
    """One run: the summary figures a row needs, and (the scenario as it is) the protocol's
    inputs recorded from it, for the step's cost timed afterwards in the parent alone."""
    extra = [f"controller.scheme={scheme}", f"controller.rate_hz={rate!r}"]
    if not saturated:
        extra.append("plant.saturation=false")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = load(path, [*overrides, *extra])
    tr = simulate(sc)
    s = summarize(sc, tr)
    return {
        "dh": s["unmatched_estimation_rms_tail"],
        "tracking": s["tracking_rms_tail"],
        "clipped": s.get("saturation_fraction"),
        "stable": s["stable"],
        "inputs": inputs_of(sc, tr, min(500, sc.ticks // 2), sc.duration_s / 3) if saturated else None,
    }


def run_rates(args) -> int:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        base = load(args.scenario, list(args.overrides))
    for w in caught:
        print(f"smdob: warning: {w.message}", file=sys.stderr)
    rates = parse_rates(args.rates) if args.rates else [base.rate_hz]
    schemes = parse_schemes(args.schemes) if args.schemes else [base.protocol.scheme]
    for scheme in schemes:
        for rate in (rates[0], rates[-1]):  # a bad combination fails here, in one line
            load(args.scenario, [*args.overrides, f"controller.scheme={scheme}", f"controller.rate_hz={rate!r}"])
    out = pathlib.Path(args.out or f"runs/rates-{base.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScenarioError(f"--out {out}: cannot create the output folder ({exc.strerror})") from None
    cases = [(s, r, sat) for s in schemes for r in rates for sat in (True, False)]
    jobs = max(1, min(args.jobs or multiprocessing.cpu_count() or 1, len(cases)))
    print(f"smdob sweep: {len(cases)} runs of {base.duration_s:g} s ({base.name}) on {jobs} processes", file=sys.stderr)
    wall0 = time.perf_counter()
    results = _run_cases(str(args.scenario), list(args.overrides), cases, jobs)
    rows = [_row(base, args, scheme, rate, results) for scheme in schemes for rate in rates]
    result = {"scenario": base.name, "duration_s": base.duration_s, "wall_s": time.perf_counter() - wall0, "rows": rows}
    written = _write(rows, result, out, args.no_figures)
    print(table(rows))
    print(f"wrote {out}/: " + ", ".join(p.name for p in written))
    return 0


def _run_cases(path: str, overrides: list[str], cases: list[tuple], jobs: int) -> dict:
    if jobs == 1:
        return {c: _case(path, overrides, *c) for c in cases}
    ctx = multiprocessing.get_context("spawn")  # no numba state crosses a fork
    with ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
        futures = {c: pool.submit(_case, path, overrides, *c) for c in cases}
        return {c: f.result() for c, f in futures.items()}


def _row(base, args, scheme: str, rate: float, results: dict) -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = load(args.scenario, [*args.overrides, f"controller.scheme={scheme}", f"controller.rate_hz={rate!r}"])
    sat, free = results[(scheme, rate, True)], results[(scheme, rate, False)]
    cost = scheme_step_time(sc, sc.protocol, sat["inputs"], sc.n)
    return {
        "scheme": scheme,
        "rate_hz": rate,
        "dh_estimation_rms": sat["dh"],
        "tracking_rms_no_saturation": free["tracking"],
        "tracking_rms_saturation": sat["tracking"],
        "clipped": sat["clipped"],
        "stable": bool(sat["stable"] and free["stable"]),
        "step_us": cost * 1e6,
    }


def _fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def table(rows: list[dict]) -> str:
    head = "| scheme | rate | dh estimation RMS | tracking RMS, no saturation | tracking RMS, saturation |"
    head += " commands clipped | step [us] |"
    lines = [head, "|" + "---|" * 7]
    for r in rows:
        lines.append(
            f"| {r['scheme']} | {r['rate_hz']:g} Hz | {_fmt(r['dh_estimation_rms'], '.3g')} "
            f"| {_fmt(r['tracking_rms_no_saturation'], '.3g')} | {_fmt(r['tracking_rms_saturation'], '.3g')} "
            f"| {_fmt(None if r['clipped'] is None else 100 * r['clipped'], '.0f')} % | {r['step_us']:.1f} |"
            + ("" if r["stable"] else " unstable")
        )
    return "\n".join(lines)


def _write(rows: list[dict], result: dict, out: pathlib.Path, no_figures: bool) -> list[pathlib.Path]:
    with open(out / "rates.csv", "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    (out / "rates.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    written = [out / "rates.csv", out / "rates.json"]
    if not no_figures:
        written.append(_figure(rows, out / "error_vs_rate.png"))
    return written


def _figure(rows: list[dict], path: pathlib.Path) -> pathlib.Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharex=True)
    panels = (
        ("dh_estimation_rms", "unmatched estimation RMS (tail)"),
        ("tracking_rms_no_saturation", "tracking RMS, no saturation (tail)"),
    )
    for ax, (key, title) in zip(axes, panels):
        for scheme in dict.fromkeys(r["scheme"] for r in rows):
            pts = [(r["rate_hz"], r[key]) for r in rows if r["scheme"] == scheme and r[key]]
            if pts:
                ax.plot(*zip(*pts), marker="o", label=scheme)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("control rate [Hz]")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
