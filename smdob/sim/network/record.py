"""A virtual network's record as ``summary.json`` says it and ``network.npz`` stores it."""

from __future__ import annotations

import numpy as np

from transport.impairment import log_table

from ...scenario import Scenario


def describe(model) -> dict:
    return {
        "delay_s": model.delay_s,
        "jitter_s": model.jitter_s,
        "jitter": model.jitter,
        "loss": model.loss,
        "burst": None
        if model.burst is None
        else {
            "p": model.burst.p,
            "r": model.burst.r,
            "loss_good": model.burst.loss_good,
            "loss_bad": model.burst.loss_bad,
            "stationary_loss": model.burst.stationary_loss,
        },
        "duplicate": model.duplicate,
        "reorder": model.reorder,
    }


def report(sc: Scenario, record: dict, age_quantiles: bool = True) -> dict:
    """What summary.json says about the network: per link and per follower.  Without
    ``age_quantiles`` (a sweep's row, which does not use them) each link's ``age_used_s`` is
    left out: they are a third of the report's time."""
    k = record["ticks_run"]
    out_links = {}
    for lk in record["links"]:
        ch = record["channels"][lk.name]
        entry = {**ch.realised(), "configured": describe(ch.model)}
        if lk.name in record["age_s"]:
            a = record["age_s"][lk.name][:k]
            a = a[record["active"][:k, lk.receiver] & ~np.isnan(a)]
            if age_quantiles:
                p50, p99 = np.percentile(a, [50, 99]) if a.size else (None, None)  # one partition
                entry["age_used_s"] = {"p50": float(p50), "p99": float(p99), "max": float(a.max())} if a.size else None
            entry["stale_fraction"] = float((a > record["timeout_s"]).mean()) if a.size else None
        out_links[lk.name] = entry
    followers = {
        str(i + 1): {
            "start_tick": int(record["start_tick"][i]),
            "idle_ticks": int(record["idle"][:k, i].sum()),
            "plant_fallback_ticks": int(record["fallback"][:k, i].sum()),
        }
        for i in range(sc.n)
    }
    return {
        "seed": sc.network.seed,
        "stale": {"timeout_s": sc.stale.timeout_s, "policy": sc.stale.policy},
        "links": out_links,
        "followers": followers,
    }


def event_table(record: dict) -> dict[str, np.ndarray]:
    """Every channel's log in one table (``link`` indexes ``link_names``), and per link
    the sample used at each tick: join the two on ``(link, seq)``."""
    out = log_table(record["channels"][lk.name] for lk in record["links"])
    k = record["ticks_run"]
    used_names = list(record["used"])
    out["used_link_names"] = np.array(used_names)
    out["used_seq"] = np.stack([record["used"][nm][:k] for nm in used_names], axis=1)
    out["used_age_s"] = np.stack([record["age_s"][nm][:k] for nm in used_names], axis=1)
    out["cmd_used_seq"] = record["cmd_used"][:k]
    out["plant_fallback"] = record["fallback"][:k]
    out["idle"] = record["idle"][:k]
    return out
