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
from ...scenario.network import network_part
from ...wiring import RUN, edge_names, links, make_channels


def virtual_network(sc: Scenario) -> VirtualNetwork:
    """Every link of ``sc`` as an edge of a virtual network, with its seeded channel (ideal
    channels without a ``[network]``: a ``[clocks]`` run)."""
    all_links = links(sc.graph, sc.estimated, RUN)
    network = sc.network
    if network is None:
        network = network_part({}, edge_names(sc.graph, sc.estimated))
    chans = make_channels(all_links, network)
    return VirtualNetwork(
        sc.rate_hz,
        [("plant" if lk.receiver < 0 else f"controller-{lk.receiver + 1}", lk.key, chans[lk.name]) for lk in all_links],
    )


def simulate_network_reference(sc: Scenario) -> Trajectories:
    """The same run as :func:`simulate_network`, message by message through the networked
    controllers' own code; for tests (about 10x slower).  With ``[clocks]``, what ``smdob
    sim`` runs: each controller steps at its own clock's instants (:class:`Instants`), and
    the trajectories carry each follower's :class:`plant_sim.hardware.ClockRecord` report."""
    with np.errstate(over="ignore", invalid="ignore"):
        return _reference(sc)


class Instants:
    """Follower i's sample instants in plant tick k (``[k, k + 1)``, in periods): ``(k,)``
    without ``[clocks]``; else those of its clock
    (:meth:`plant_sim.hardware.ClockModel.instants`), from 0 to the end of the run."""

    def __init__(self, sc: Scenario, i: int):
        self.clock = sc.clocks
        if self.clock is None:
            return
        count = int(np.ceil(sc.ticks / self.clock.stretch(i))) + 2  # a late clock's instants only come later
        self.at = self.clock.instants(i, sc.rate_hz, count)
        self.bounds = np.searchsorted(self.at, np.arange(sc.ticks + 1, dtype=np.float64), side="left")

    def of(self, k: int):
        """``(j, t_j / T)`` of each instant in tick k."""
        if self.clock is None:
            return ((k, float(k)),)
        lo, hi = self.bounds[k], self.bounds[k + 1]
        return tuple(zip(range(lo, hi), self.at[lo:hi].tolist()))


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
    instants = [Instants(sc, i) for i in range(n)]
    records = None if sc.clocks is None else [sc.clocks.record(i, rate, ticks) for i in range(n)]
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
        _controllers(vnet, followers, k, rate, rec, instants, records)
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
    tr = with_exogenous(
        sc, rec["x"], rec["v"], rec["vr"], rec["u"], rec["sliding"], rec.get("dh_hat"), rec.get("w"), k, wall0
    )
    if records is not None:
        tr.clocks = {str(i + 1): r.report() for i, r in enumerate(records)}
    return tr


def _controllers(vnet: VirtualNetwork, followers: list[Follower], k: int, rate: float, rec: dict, instants, records):
    """Every follower's instants of tick k: first every start (at its first instant), then
    every step, at each instant on the newest messages (a start must not see a neighbour's
    step; an estimate a step sends is usable from tick k + 1, a command from the first tick
    at or after its instant).  A tick's last step is recorded."""
    views, now = {}, [instants[f.i].of(k) for f in followers]
    for f in followers:
        if not now[f.i]:
            continue  # a slow clock's missing period: no instant in this tick
        me = f"controller-{f.i + 1}"
        got = {key: vnet.latest(me, key) for key in f.state_keys()}
        if any(msg is None for msg in got.values()):
            continue
        views[f.i] = got
        vnet.t = now[f.i][0][1] / rate
        f.start_estimate(vnet, got[f.own_key], got.get(f.leader_key))
    vnet.deliver(k)  # the starts, within their tick
    for f in followers:
        me = f"controller-{f.i + 1}"
        if f.i not in views:
            continue
        got = views[f.i]
        own, leader = got[f.own_key], got.get(f.leader_key)
        for period, at in now[f.i]:  # its clock's period j and instant t_j / T
            t = vnet.t = at / rate
            est = {j: vnet.latest(me, key) for j, key in f.est_keys.items()}
            if any(msg is None for msg in est.values()):
                continue
            ages = {key: t - msg.t for key, msg in got.items()}
            ages.update({f.est_keys[j]: t - msg.t for j, msg in est.items()})
            if records is not None:
                records[f.i].note(period, own.tick, at)
            if f.idle_now(ages):
                continue
            w_used = f.lve.w[0].copy() if f.estimated else None
            f.step(vnet, k, own, {j: got[key] for j, key in f.nbr_keys.items()}, leader, est, ages=ages)
            f.tel.clear()  # recorded here instead
            rec["vr"][k, f.i], rec["sliding"][k, f.i] = f.proto.command[0], f.proto.sliding[0]
            if "dh_hat" in rec:
                rec["dh_hat"][k, f.i] = f.proto.dh_hat[0]
            if w_used is not None:
                rec["w"][k, f.i] = w_used
