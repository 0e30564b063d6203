"""The five figures of Section 4 of "A Novel Disturbance Observer for Multiagent
Tracking Control with Matched and Unmatched Uncertainties", redrawn from a run.

- Figure 2, unmatched uncertainties estimation error: ``dh_hat - dh`` (Theorem 11 only);
- Figure 3, each agent state: followers' positions with the leader's (dashed black);
- Figure 4, state tracking errors: ``x_i - x0``;
- Figure 5, sliding manifolds: ``alpha_i`` of eq. (30);
- Figure 6, saturation input: the applied ``u`` of eq. (20), with its bounds.

Only the valid part of a run is drawn (``ticks_run`` ticks; the rest is NaN when a
run diverged).  Long runs are thinned with a min/max envelope per bucket, so that
extremes and the chattering band stay visible at any length.  Past ``BAND_AGENTS``
followers a line per agent says nothing (and its legend runs off the plot): the figure
draws the median over the followers, the band from their 5th to 95th percentile, and
the worst follower (the largest RMS of the signal drawn), named.
"""

from __future__ import annotations

import pathlib
import warnings

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..scenario import Scenario  # noqa: E402
from .metrics import per_agent_rms  # noqa: E402
from .trajectories import Trajectories  # noqa: E402

MAX_POINTS = 4000
BAND_AGENTS = 10  # more followers than this: quantile bands, not a line each
SMOOTH_S = 0.1  # running mean drawn over the chattering of Figures 2 and 5
FIGSIZE = (8.0, 4.5)
DPI = 120

FILES = {
    2: "fig2_unmatched_estimation_error.png",
    3: "fig3_states.png",
    4: "fig4_tracking_errors.png",
    5: "fig5_sliding_manifolds.png",
    6: "fig6_saturated_inputs.png",
}
CAPTIONS = {
    2: "Unmatched uncertainties estimation error",
    3: "Each agent state",
    4: "State tracking errors",
    5: "Sliding manifolds",
    6: "Saturation input",
}


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Thin a 1-D series to at most ``max_points`` points, keeping each bucket's min and max.

    Each bucket of consecutive samples contributes its minimum and its maximum, in
    time order, so the global extremes (and any chattering band) survive; the first
    and last samples are kept so the line spans the whole time range.
    """
    t, y = np.asarray(t), np.asarray(y)
    n = y.shape[0]
    if n <= max_points:
        return t, y
    buckets = max(1, (max_points - 2) // 2)  # room for the first and last samples
    size = -(-n // buckets)  # ceil(n / buckets)
    rows = -(-n // size)
    idx = np.minimum(np.arange(rows * size), n - 1).reshape(rows, size)  # pad with the last sample
    block = y[idx]
    i_min = idx[np.arange(rows), block.argmin(axis=1)]
    i_max = idx[np.arange(rows), block.argmax(axis=1)]
    keep = np.stack([np.minimum(i_min, i_max), np.maximum(i_min, i_max)], axis=1).ravel()
    keep = np.unique(np.concatenate(([0], keep, [n - 1])))  # sorted, so still in time order
    return t[keep], y[keep]


def bands(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS // 2):
    """``(t, p5, median, p95)`` over the followers (axis 1 of ``y``, shape ``(T, n)``),
    thinned to at most ``max_points`` buckets: each bucket's lowest 5th percentile,
    middle median and highest 95th percentile, so that the band never hides an excursion
    of the 5-95 % range."""
    lo, mid, hi = np.full((3, y.shape[0]), np.nan)
    whole = np.isfinite(y).all(axis=1)  # the usual row: one vectorised partition for all
    if whole.any():
        lo[whole], mid[whole], hi[whole] = np.percentile(y[whole], [5.0, 50.0, 95.0], axis=1)
    partial = ~whole & np.isfinite(y).any(axis=1)  # rows with gaps (a networked run, a divergence)
    if partial.any():
        lo[partial], mid[partial], hi[partial] = np.nanpercentile(y[partial], [5.0, 50.0, 95.0], axis=1)
    n = t.shape[0]
    if n <= max_points:
        return t, lo, mid, hi
    size = -(-n // max_points)
    rows = n // size
    cut = rows * size
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        lo_b = np.nanmin(lo[:cut].reshape(rows, size), axis=1)
        hi_b = np.nanmax(hi[:cut].reshape(rows, size), axis=1)
    centre = np.arange(rows) * size + size // 2
    return t[centre], lo_b, mid[centre], hi_b


def worst(y: np.ndarray) -> int:
    """The follower (axis 1) with the largest RMS of ``y`` over the samples it has."""
    rms = per_agent_rms(y[:, :, None])
    return int(np.argmax(np.where(np.isfinite(rms), rms, -np.inf)))


def moving_mean(t: np.ndarray, y: np.ndarray, window_s: float) -> np.ndarray:
    """Centred running mean of ``y`` over ``window_s`` seconds (NaN samples ignored)."""
    if y.size < 2:
        return y.astype(float)
    dt = float(np.median(np.diff(t)))
    w = max(1, int(round(window_s / dt)))
    ok = np.isfinite(y)
    csum = np.concatenate(([0.0], np.cumsum(np.where(ok, y, 0.0))))
    ccnt = np.concatenate(([0], np.cumsum(ok)))
    lo = np.clip(np.arange(y.size) - w // 2, 0, y.size)
    hi = np.clip(lo + w, 0, y.size)
    cnt = ccnt[hi] - ccnt[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, (csum[hi] - csum[lo]) / cnt, np.nan)


def _valid(tr: Trajectories) -> tuple[int, int]:
    """Rows to draw: (states, per-tick signals).  The final state row exists only for a full run."""
    ticks = tr.t.shape[0] - 1
    k = tr.ticks_run
    return (k + 1 if k >= ticks else k), k


def _bounds(sc: Scenario, c: int) -> list[float]:
    """Saturation bounds of component c (-u_min and u_max of eq. 20), or [] without saturation."""
    sat = sc.plant.saturation
    if not (hasattr(sat, "u_min") and hasattr(sat, "u_max")):
        return []
    shape = (sc.n, sc.m)
    lo = np.broadcast_to(-np.asarray(sat.u_min, dtype=float), shape)[:, c]
    hi = np.broadcast_to(np.asarray(sat.u_max, dtype=float), shape)[:, c]
    return sorted(set(np.unique(lo).tolist()) | set(np.unique(hi).tolist()))


def _draw(
    sc: Scenario,
    number: int,
    path: pathlib.Path,
    t: np.ndarray,
    series: np.ndarray | None,
    ylabel: str,
    leader: np.ndarray | None = None,
    bounds: bool = False,
    note: str = "",
    smooth_s: float | None = None,
) -> pathlib.Path:
    """One figure: a subplot row per component, a line per follower; save as PNG and close.

    ``smooth_s``: for chattering signals, draw the raw band faintly and a running mean
    over that many seconds on top, so that the agents can be told apart.
    """
    m = sc.m
    fig, axes = plt.subplots(m, 1, figsize=FIGSIZE, sharex=True, squeeze=False)
    try:
        for c, ax in enumerate(axes[:, 0]):
            if series is None:
                ax.text(0.5, 0.5, note, ha="center", va="center", transform=ax.transAxes, wrap=True)
                ax.set_xticks([])
                ax.set_yticks([])
                continue
            if series.shape[1] > BAND_AGENTS:
                _draw_bands(ax, t, series[:, :, c])
            for i in range(series.shape[1] if series.shape[1] <= BAND_AGENTS else 0):
                if smooth_s is None:
                    ax.plot(*envelope(t, series[:, i, c]), lw=0.8, label=f"agent {i + 1}")
                    continue
                (raw,) = ax.plot(*envelope(t, series[:, i, c]), lw=0.5, alpha=0.25)
                ax.plot(
                    *envelope(t, moving_mean(t, series[:, i, c], smooth_s)),
                    lw=1.2,
                    color=raw.get_color(),
                    label=f"agent {i + 1} ({smooth_s:g} s mean)",
                )
            if leader is not None:
                ax.plot(*envelope(t, leader[:, c]), "k--", lw=1.0, label="leader")
            if bounds:
                for j, b in enumerate(_bounds(sc, c)):
                    ax.axhline(b, color="0.3", ls=":", lw=1.0, label="saturation bound" if j == 0 else None)
            ax.set_ylabel(ylabel if m == 1 else f"{ylabel}\ncomponent {c + 1}")
            ax.grid(True, alpha=0.3)
            if c == 0:
                ax.legend(loc="upper right", fontsize="small", ncol=2)
        if series is not None:
            axes[-1, 0].set_xlabel("t [s]")
        fig.suptitle(f"Figure {number}: {CAPTIONS[number]} (protocol {sc.protocol.protocol})")
        fig.tight_layout()
        fig.savefig(path, dpi=DPI)
    finally:
        plt.close(fig)
    return path


def _draw_bands(ax, t: np.ndarray, y: np.ndarray) -> None:
    """The followers of one component as a band, a median and the worst follower."""
    tb, lo, mid, hi = bands(t, y)
    ax.fill_between(tb, lo, hi, color="tab:blue", alpha=0.25, lw=0, label=f"5-95 % of {y.shape[1]} followers")
    ax.plot(tb, mid, color="tab:blue", lw=1.0, label="median")
    k = worst(y)
    ax.plot(*envelope(t, y[:, k]), color="tab:red", lw=0.6, alpha=0.8, label=f"worst: agent {k + 1}")


def write_figures(sc: Scenario, tr: Trajectories, out_dir: pathlib.Path) -> list[pathlib.Path]:
    """Draw Figures 2-6 of the paper from a run into ``out_dir``; return the five PNG paths."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ks, kt = _valid(tr)
    ts, tt = tr.t[:ks], tr.t[:-1][:kt]
    paths = []
    if tr.dh_hat is None:
        note = f"No unmatched-uncertainty estimate for protocol '{sc.protocol.protocol}'\n(only theorem11 has one)"
        paths.append(_draw(sc, 2, out_dir / FILES[2], tt, None, "", note=note))
    else:
        err = tr.dh_hat[:kt] - tr.dh[:-1][:kt]
        paths.append(_draw(sc, 2, out_dir / FILES[2], tt, err, "dh_hat - dh", smooth_s=SMOOTH_S))
    paths.append(_draw(sc, 3, out_dir / FILES[3], ts, tr.x[:ks], "x", leader=tr.x0[:ks]))
    paths.append(_draw(sc, 4, out_dir / FILES[4], ts, tr.x[:ks] - tr.x0[:ks, None, :], "x - x0"))
    paths.append(_draw(sc, 5, out_dir / FILES[5], tt, tr.sliding[:kt], "alpha", smooth_s=SMOOTH_S))
    paths.append(_draw(sc, 6, out_dir / FILES[6], tt, tr.u[:kt], "u", bounds=True))
    return paths
