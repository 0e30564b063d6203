"""What a sweep writes: results.csv, the heatmaps and curves, and the headline table."""

from __future__ import annotations

import csv
import pathlib

import numpy as np

COLUMNS = (
    "protocol",
    "delay_ms",
    "drop",
    "jitter_ms",
    "seed",
    "stable",
    "tracking_rms_tail",
    "tracking_max_tail",
    "unmatched_estimation_rms_tail",
    "diverged_at_s",
    "realised_loss",
    "realised_delay_p50_ms",
    "realised_delay_p99_ms",
    "stale_fraction",
    "idle_fraction",
    "plant_fallback_fraction",
    "wall_s",
    "kind",
    "twin_tracking_rms_tail",
    "twin_ratio",
)


def write_csv(rows: list[dict], path: pathlib.Path) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in COLUMNS})


def medians(rows, protocol, delays, drops, jitter):
    """(len(delays), len(drops)) arrays: median tail RMS over seeds (NaN if a seed is unstable), min, max."""
    med, lo, hi = (np.full((len(delays), len(drops)), np.nan) for _ in range(3))
    for a, d in enumerate(delays):
        for b, p in enumerate(drops):
            cell = [
                r
                for r in rows
                if r["protocol"] == protocol
                and r["delay_ms"] == d
                and r["drop"] == p
                and r["jitter_ms"] == jitter
                and r["kind"] == "grid"
            ]
            if cell and all(r["stable"] and r["tracking_rms_tail"] is not None for r in cell):
                vals = [r["tracking_rms_tail"] for r in cell]
                med[a, b], lo[a, b], hi[a, b] = np.median(vals), min(vals), max(vals)
    return med, lo, hi


def write_figures(rows, protocols, delays, drops, jitter, out: pathlib.Path) -> list[pathlib.Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for proto in protocols:
        med, _, _ = medians(rows, proto, delays, drops, jitter)
        fig, ax = plt.subplots(figsize=(6, 4.5))
        shown = np.ma.masked_invalid(med)
        im = ax.imshow(
            shown,
            origin="lower",
            aspect="auto",
            cmap="viridis",
            norm=matplotlib.colors.LogNorm()
            if np.nanmin(np.where(med > 0, med, np.nan), initial=np.inf) < np.inf and np.isfinite(med).sum() > 1
            else None,
        )
        ax.set_facecolor("#d62728")  # masked (unstable) cells show red
        ax.set_xticks(range(len(drops)), [f"{p:g}" for p in drops])
        ax.set_yticks(range(len(delays)), [f"{d:g}" for d in delays])
        for a in range(len(delays)):
            for b in range(len(drops)):
                txt = "unstable" if np.isnan(med[a, b]) else f"{med[a, b]:.3g}"
                light = not np.isnan(med[a, b]) and im.norm(med[a, b]) > 0.6  # viridis is light up there
                ax.text(b, a, txt, ha="center", va="center", fontsize=8, color="black" if light else "white")
        ax.set_xlabel("drop rate (every channel)")
        ax.set_ylabel("delay [ms]")
        ax.set_title(f"{proto}: tail tracking RMS, median over seeds")
        fig.colorbar(im, ax=ax)
        fig.tight_layout()
        path = out / f"heatmap_{proto}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    for name, xs, along in (("error_vs_delay", delays, "delay"), ("error_vs_drop", drops, "drop")):
        fig, axes = plt.subplots(1, len(protocols), figsize=(5 * len(protocols), 4), squeeze=False, sharey=True)
        for ax, proto in zip(axes[0], protocols):
            med, lo, hi = medians(rows, proto, delays, drops, jitter)
            others = drops if along == "delay" else delays
            for c, other in enumerate(others):
                y, yl, yh = (a[:, c] if along == "delay" else a[c, :] for a in (med, lo, hi))
                label = f"drop {other:g}" if along == "delay" else f"delay {other:g} ms"
                (line,) = ax.plot(xs, y, marker="o", label=label)
                ax.fill_between(xs, yl, yh, color=line.get_color(), alpha=0.15)
            ax.set_yscale("log")
            ax.set_xlabel("delay [ms]" if along == "delay" else "drop rate")
            ax.set_title(proto)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
        axes[0][0].set_ylabel("tail tracking RMS (median, seeds' range)")
        fig.tight_layout()
        path = out / f"{name}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    return written


def headline(rows, protocols, delays, drops, jitter, limits) -> str:
    lines = []
    for proto in protocols:
        med, _, _ = medians(rows, proto, delays, drops, jitter)
        lines.append(f"{proto}: median tail tracking RMS (rows: delay ms, columns: drop rate)")
        lines.append("  delay \\ drop " + "".join(f"{p:>10g}" for p in drops))
        for a, d in enumerate(delays):
            cells = "".join(f"{'unstable':>10}" if np.isnan(v) else f"{v:>10.4g}" for v in med[a])
            lines.append(f"  {d:>12g} " + cells)
        lim = limits.get(proto, {})
        if lim.get("threshold") is None:
            lines.append(f"  thresholds: n/a ({lim.get('note', 'no threshold')})")
        else:
            lines.append(
                f"  threshold {lim['threshold']:.4g}: largest tolerable delay {_fmt_limit(lim['max_delay_ms'], ' ms')}"
                f", critical drop rate {_fmt_limit(lim['critical_drop'], '')}"
            )
    return "\n".join(lines)


def _fmt_limit(lim, unit):
    if lim is None:
        return "none (the smallest grid value already fails)"
    if lim["bound"] == "at least":
        return f">= {lim['value']:g}{unit} (nothing tried failed)"
    return f"{lim['value']:.4g}{unit}"
