"""``smdob run --external I``: follower I's controller left to an outside process.

The run is planned and secured as usual (controller-I keeps its name, endpoints, zenoh id,
credentials and access-control table), but nothing is started for it. What the outside
process needs to join is written to ``run.json`` under ``external`` and printed: the
endpoints, the key prefix, its zenoh configuration (credentials and zenoh id), its
liveliness names and the peers it must see, the keys it may subscribe to and publish, and
the numbers of the ``none`` law with the leader-velocity estimator (its graph row, gains,
drift coefficients, saturation bounds) and when the run ends, for an agent that knows nothing else of the project
(``examples/outside_agent.py``; the wire format is ``docs/protocol.md``).
"""

from __future__ import annotations

import numpy as np

from transport import keys

from ..scenario import Scenario, ScenarioError


def parse_external(text: str, n: int, per_process: int, lockstep: bool) -> list[int]:
    """``--external 2`` or ``2,3`` as follower numbers (from 1), or a one-line error."""
    if not text:
        return []
    try:
        agents = sorted({int(a) for a in text.split(",")})
    except ValueError:
        raise ScenarioError(f"--external {text}: expected follower numbers, e.g. 2 or 2,3") from None
    if not all(1 <= a <= n for a in agents):
        raise ScenarioError(f"--external {text}: followers are numbered 1 to {n}")
    if per_process != 1:
        raise ScenarioError("--external: needs --agents-per-process 1 (an outside agent is one follower's controller)")
    if lockstep:
        raise ScenarioError("--external: real time only (lockstep waits for every message of every tick)")
    return agents


def join_info(sc: Scenario, info: dict, agent: int, config_path, scenario_path) -> dict:
    """What an outside process needs to run follower ``agent``'s controller in this run."""
    name, run, i = f"controller-{agent}", info["run"], agent - 1
    spec = info["processes"][name]
    a, b, bc = (c[i].tolist() for c in sc.plant.dynamics.coefficients(sc.n, sc.m))
    lo, hi = (bound[i] for bound in sc.plant.saturation.bounds((sc.n, sc.m)))
    bounded = bool(np.isfinite(lo).all() and np.isfinite(hi).all())
    row = {str(j + 1): sc.graph.weight(i, j) for j in sc.graph.in_neighbours(i)}
    p = sc.protocol
    return {
        "name": name,
        "agent": agent,
        "run": run,
        "prefix": keys.prefix(run),
        "listen": spec["listen"],
        "connect": spec["connect"],
        "zenoh_config": str(config_path) if config_path else None,
        "zid": spec.get("zid"),
        "liveliness": {"declare": [f"{keys.prefix(run)}/alive/{name}", f"{keys.prefix(run)}/ready/{name}"],
                       "wait_for_alive": [f"{keys.prefix(run)}/alive/{e}" for e in spec["expect"]]},
        "subscribe": spec["subscribed"][str(agent)],
        "publish": [keys.cmd(run, agent), keys.telemetry(run, agent),
                    *([keys.leader_estimate(run, agent)] if sc.estimated else [])],
        "scenario": str(scenario_path),
        "rate_hz": sc.rate_hz,
        "duration_s": sc.duration_s,
        "end_tick": sc.ticks,  # the plant's final states carry this tick: the run is over
        "m": sc.m,
        "command_timeout_s": sc.guard.command_timeout_s,
        "law": {
            "in_neighbours": row,  # a_ij by follower number j
            "pinning": float(sc.graph.pinning[i]),  # b_i
            "eta": p.eta,
            "k": p.k,
            "drift": {"a": a, "b": b, "bc": bc},  # f(x, v) = (b - bc x^2) v - a x, per component
            "saturation": [lo.tolist(), hi.tolist()] if bounded else None,  # u = clip(vr, lo, hi), eq. (20)
            "leader_velocity": sc.leader_velocity.mode,
            "beta": sc.leader_velocity.beta,
        },
    }  # fmt: skip


def monitor_view(sc: Scenario) -> dict:
    """What ``smdob monitor`` needs of the scenario, so that it attaches without loading one
    (a scenario pulls in the control law and the plant models)."""
    lo, hi = sc.plant.saturation.bounds((sc.n, sc.m))
    bounded = bool(np.isfinite(lo).all() and np.isfinite(hi).all())
    return {
        "n": sc.n, "m": sc.m, "rate_hz": sc.rate_hz, "duration_s": sc.duration_s,
        "saturation": [lo.tolist(), hi.tolist()] if bounded else None,  # eq. (20) per follower, or none
    }  # fmt: skip
