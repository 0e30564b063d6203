"""The report of ``smdob sweep --axis`` (:mod:`.axes`): the knees and fitted exponents, the
printed table, ``axes.csv`` and the figures."""

from __future__ import annotations

import csv
import itertools
import math
import pathlib

import numpy as np

KEYS = ("stable", "tracking_rms_tail", "tracking_max_tail", "unmatched_estimation_rms_tail", "diverged_at_s")
KNEE_FACTOR = 2.0  # the knee: where the error first reaches this many times its value at the axis's first
COLUMNS_AFTER = ("protocol", "seed", *KEYS, "wall_s", "kind")


def median_of(rows, key: str):
    """Median of ``key`` over the rows (seeds); NaN when a run is unstable or has none."""
    if not rows or any(not r["stable"] or r.get(key) is None for r in rows):
        return math.nan
    return float(np.median([r[key] for r in rows]))


def numeric(values) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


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
            if not numeric(values) or len(xs) < 3:
                continue
            others = [v for b, (_, v) in enumerate(axes) if b != a]
            for combo in itertools.product(*others):
                at = {k: c for k, c in zip([k for b, (k, _) in enumerate(axes) if b != a], combo)}
                for metric in ("tracking_rms_tail", "unmatched_estimation_rms_tail"):
                    ys = []
                    for x in xs:
                        vals = list(combo)
                        vals.insert(a, x)
                        ys.append(median_of(cell(rows, proto, vals), metric))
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


def cell(rows, protocol, values):
    return [r for r in rows if r["protocol"] == protocol and r["values"] == list(values) and r["kind"] == "grid"]


def write_csv(rows, keys, path: pathlib.Path) -> None:
    cols = [*keys, *COLUMNS_AFTER]
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})


METRICS = ("tracking_rms_tail", "unmatched_estimation_rms_tail")


def ratios(rows, protocols, axes, against) -> list[dict]:
    """With ``against = (axis index, value)``: per protocol and grid point, its median tail
    tracking and dh-estimation RMS over those of the point with that axis at that value and
    the others equal (NaN where either is unstable or has none); [] without."""
    if against is None:
        return []
    a, ref = against
    out = []
    for proto in protocols:
        for values in itertools.product(*(v for _, v in axes)):
            base = list(values)
            base[a] = ref
            entry = {"protocol": proto, "values": list(values)}
            for metric in METRICS:
                num, den = median_of(cell(rows, proto, values), metric), median_of(cell(rows, proto, base), metric)
                entry[metric] = num / den if den > 0 else math.nan
            out.append(entry)
    return out


def table(rows, protocols, axes, limits, against=None) -> str:
    """Per protocol, a line per grid point: the axes' values, the medians over the seeds of
    the tail tracking and dh-estimation RMS (and with ``against``, their :func:`ratios`);
    then the thresholds."""
    keys = [k for k, _ in axes]
    ratio = {(r["protocol"], repr(r["values"])): r for r in ratios(rows, protocols, axes, against)}
    lines = []
    for proto in protocols:
        lines.append(f"{proto}: median over seeds of the tail RMS")
        head = "  " + "".join(f"{k:>24}" for k in keys) + f"{'tracking':>12}{'dh estim.':>12}"
        if against is not None:
            at = f"/ at {_fmt(against[1])}"
            head += f"{'tracking ' + at:>22}{'dh estim. ' + at:>22}"
        lines.append(head)
        for values in itertools.product(*(v for _, v in axes)):
            runs = cell(rows, proto, values)
            tr, dh = median_of(runs, "tracking_rms_tail"), median_of(runs, "unmatched_estimation_rms_tail")
            shown = "".join(f"{_fmt(v):>24}" for v in values)
            line = (
                "  "
                + shown
                + ("    unstable" if math.isnan(tr) else f"{tr:>12.4g}")
                + (f"{'':>12}" if math.isnan(dh) else f"{dh:>12.4g}")
            )
            r = ratio.get((proto, repr(list(values))))
            if r is not None:
                line += "".join(f"{r[k]:>22.4f}" for k in METRICS)
            lines.append(line.rstrip())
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


def figures(rows, protocols, axes, out: pathlib.Path) -> list[pathlib.Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for a, (key, values) in enumerate(axes):
        if not numeric(values):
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
                        ys.append(median_of(cell(rows, proto, vals), metric))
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
        med = np.array([[median_of(cell(rows, protocols[0], (a, b)), "tracking_rms_tail") for b in v2] for a in v1])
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
