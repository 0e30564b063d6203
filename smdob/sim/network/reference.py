"""The reference path of the virtual network: message by message through the networked
controllers' own code (:class:`smdob.follower.Follower`) over a
:class:`transport.virtual.VirtualNetwork` that stands in for zenoh.  Slow and plain; the
fast path is held equal to it, bit for bit."""

from __future__ import annotations

import time

import numpy as np

from transport import keys
from transport.virtual import VirtualNetwork

from ...follower import Follower
from ...results.trajectories import Trajectories, with_exogenous
from ...scenario import Scenario, build_plant
from ...wiring import RUN, links, make_channels


def virtual_network(sc: Scenario) -> VirtualNetwork:
    """Every link of ``sc`` as an edge of a virtual network, with its seeded channel."""
    all_links = links(sc.graph, sc.estimated, RUN)
    chans = make_channels(all_links, sc.network)
    return VirtualNetwork(
        sc.rate_hz,
        [("plant" if lk.receiver < 0 else f"controller-{lk.receiver + 1}", lk.key, chans[lk.name]) for lk in all_links],
    )


def simulate_network_reference(sc: Scenario) -> Trajectories:
    """The same run as :func:`simulate_network`, message by message through the networked
    controllers' own code; for tests (about 10x slower)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return _reference(sc)


def _reference(sc: Scenario) -> Trajectories:
    wall0 = time.perf_counter()
    n, m, ticks, rate = sc.n, sc.m, sc.ticks, sc.rate_hz
    cmd_timeout = sc.guard.command_timeout_s
    vnet = virtual_network(sc)
    plant = build_plant(sc)
    followers = [Follower(sc, RUN, i) for i in range(n)]
    safe = np.full((n, m), sc.guard.safe_command)
    theorem11 = sc.protocol.protocol == "theorem11"
    rec = {
        name: np.full((ticks + 1 if name in ("x", "v") else ticks, n, m), np.nan)
        for name in (
            "x",
            "v",
            "vr",
            "u",
            "sliding",
            *(["dh_hat"] if theorem11 else []),
            *(["w"] if sc.estimated else []),
        )
    }
    bound = sc.divergence_bound
    k = 0
    for k in range(ticks):
        vnet.t = k / rate
        x0, v0 = plant.leader_state()
        rec["x"][k], rec["v"][k] = plant.x, plant.v
        vnet.publish(keys.leader(RUN), "leader", 0, k, vnet.t, {"x0": x0, "v0": v0})
        xm, vm = plant.measured()  # the sensors' readings, sent as the plant process sends them
        for i in range(n):
            vnet.publish(keys.state(RUN, i + 1), "state", i + 1, k, vnet.t, {"x": xm[i], "v": vm[i]})
        vnet.deliver(k)
        views = {}
        for f in followers:  # first every start, then every step:
            me = f"controller-{f.i + 1}"  # a start must not see a neighbour's step
            got = {key: vnet.latest(me, key) for key in f.state_keys()}
            if any(msg is None for msg in got.values()):
                continue
            views[f.i] = got
            f.start_estimate(vnet, got[f.own_key], got.get(f.leader_key))
        vnet.deliver(k)  # the starts, within their tick
        for f in followers:
            me = f"controller-{f.i + 1}"
            if f.i not in views:
                continue
            got = views[f.i]
            own, leader = got[f.own_key], got.get(f.leader_key)
            est = {j: vnet.latest(me, key) for j, key in f.est_keys.items()}
            if any(msg is None for msg in est.values()):
                continue
            ages = {key: k / rate - msg.t for key, msg in got.items()}
            ages.update({f.est_keys[j]: k / rate - msg.t for j, msg in est.items()})
            if f.idle_now(ages):
                continue
            w_used = f.lve.w[0].copy() if f.estimated else None
            f.step(vnet, k, own, {j: got[key] for j, key in f.nbr_keys.items()}, leader, est, ages=ages)
            f.tel.clear()  # recorded here instead
            rec["vr"][k, f.i], rec["sliding"][k, f.i] = f.proto.command[0], f.proto.sliding[0]
            if theorem11:
                rec["dh_hat"][k, f.i] = f.proto.dh_hat[0]
            if w_used is not None:
                rec["w"][k, f.i] = w_used
        vnet.deliver(k)  # commands of this tick, if they arrive now
        held = safe.copy()
        for f in followers:
            edge = vnet.edge("plant", f.cmd_key)
            if edge.latest is not None and not k / rate - edge.arrival > cmd_timeout:
                held[f.i] = edge.latest.arrays["vr"]
        plant.step(held)
        rec["u"][k] = plant.u
        if k % 64 == 63 and not (np.abs(plant.x).max() <= bound and np.abs(plant.v).max() <= bound):
            k += 1
            break
    else:
        k = ticks
    if k == ticks:
        rec["x"][k], rec["v"][k] = plant.x, plant.v
    return with_exogenous(
        sc, rec["x"], rec["v"], rec["vr"], rec["u"], rec["sliding"], rec.get("dh_hat"), rec.get("w"), k, wall0
    )
