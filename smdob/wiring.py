"""The one place where a graph row becomes what flows over the network.

Follower i (0-based here, from 1 in keys and names) subscribes to exactly its graph row:
its own state, the states of its in-neighbours (``a_ij > 0``), the leader's state when
``b_i > 0`` (or, with the broadcast leader velocity, always), and with the estimated
leader velocity its in-neighbours' estimates.  From that one rule come

- :func:`subscriptions`: the keys a controller subscribes to;
- :func:`links`: every receiving edge of a run, each of which is one impairment channel
  in the virtual network and in the zenoh delay lines (:func:`make_channels`);
- :func:`flows`: which process sends which key to which, for the generated access control
  (:mod:`transport.security`);
- :func:`block_layout`: the block wire, for processes hosting many followers: one message a
  tick from the plant to each process with exactly the states its rows hear, one back with
  its commands, and one to each neighbouring process with the estimates its rows hear.

It knows the graph and the key layout, nothing of scenario files or processes' code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from transport import keys

if TYPE_CHECKING:  # imported where a run has [network] (3 ms of every process's start otherwise)
    from transport.impairment import Channel

RUN = "sim"  # the run id of the virtual paths (its keys are never on a network)


def subscriptions(graph, estimated: bool, run: str, i: int) -> list[tuple[str, str, int]]:
    """``(key, kind, agent)`` that follower ``i`` (0-based) subscribes to: exactly its graph row."""
    subs = [(keys.state(run, i + 1), "state", i + 1)]
    subs += [(keys.state(run, j + 1), "state", j + 1) for j in graph.in_neighbours(i)]
    if graph.pinned(i) or not estimated:
        subs.append((keys.leader(run), "leader", 0))
    if estimated:
        subs += [(keys.leader_estimate(run, j + 1), "leader_estimate", j + 1) for j in graph.in_neighbours(i)]
    return subs


@dataclass(frozen=True)
class Link:
    """One receiving edge: ``receiver`` is a follower (0-based) or -1 for the plant."""

    name: str  # "neighbour:2->1", "neighbour:2->1/w" (its estimate), "command:1->plant", ...
    edge: str  # the [network.edge] name: the name without "/w"
    channel: str  # sensor, neighbour, leader, command
    kind: str  # state, leader, leader_estimate, cmd
    key: str
    receiver: int
    sender: int  # 0-based follower, or -1 for the leader


def links(graph, estimated: bool, run: str = RUN) -> list[Link]:
    """Every link, in the order the channels' seeds are spawned (both virtual paths and the
    zenoh delay lines: one seed gives every path the same channels)."""
    out = []
    for i in range(graph.n):
        own = keys.state(run, i + 1)
        for key, kind, agent in subscriptions(graph, estimated, run, i):
            if kind == "leader":
                channel, edge = "leader", f"leader:0->{i + 1}"
            elif key == own:
                channel, edge = "sensor", f"sensor:{i + 1}->{i + 1}"
            else:
                channel, edge = "neighbour", f"neighbour:{agent}->{i + 1}"
            name = edge + ("/w" if kind == "leader_estimate" else "")
            out.append(Link(name, edge, channel, kind, key, i, agent - 1))
        edge = f"command:{i + 1}->plant"
        out.append(Link(edge, edge, "command", "cmd", keys.cmd(run, i + 1), -1, i))
    return out


def edge_names(graph, estimated: bool) -> list[str]:
    """The links' edges, ``channel:from->to`` with agents from 1 and the leader 0:
    ``sensor:i->i``, ``neighbour:j->i`` (a state and, estimated, an estimate),
    ``leader:0->i`` and ``command:i->plant``.  ``[network.edge."NAME"]`` overrides one."""
    return list(dict.fromkeys(lk.edge for lk in links(graph, estimated)))


def make_channels(all_links: list[Link], network) -> dict[str, Channel]:
    """One seeded channel per link: ``network.model(channel, edge)`` (its edge's override,
    else its channel's), seeds spawned from ``network.seed`` in link order."""
    from transport.impairment import Channel

    seeds = np.random.SeedSequence(network.seed).spawn(len(all_links))
    return {lk.name: Channel(lk.name, network.model(lk.channel, lk.edge), seed) for lk, seed in zip(all_links, seeds)}


def flows(
    graph, estimated: bool, run: str, procs: dict, blocks: dict | None = None
) -> dict[str, dict[str, dict[str, set]]]:
    """``{process: {peer: {"out": keys it publishes to peer, "in": keys it receives from peer}}}``
    for the processes ``procs`` of ``smdob run`` (``plant``, ``recorder`` and controllers
    with their ``agents``, from 1): each controller's subscriptions, its command to the
    plant and its telemetry to the recorder, and the plant's telemetry to the recorder.
    ``blocks`` (:func:`block_layout`): the block wire's keys instead of the per-follower ones."""
    host = {a - 1: name for name, spec in procs.items() for a in spec.get("agents", [])}
    out = {name: {peer: {"out": set(), "in": set()} for peer in procs if peer != name} for name in procs}

    def send(src, dst, key):
        if src != dst:
            out[src][dst]["out"].add(key)
            out[dst][src]["in"].add(key)

    if blocks is not None:
        for name, b in blocks.items():
            send("plant", name, keys.group_states(run, name))
            send(name, "plant", keys.group_cmds(run, name))
            for dst in b.est_out:
                send(name, dst, keys.group_estimates(run, name, dst))
    else:
        for i in range(graph.n):
            ctrl = host[i]
            for key, kind, agent in subscriptions(graph, estimated, run, i):
                send(host[agent - 1] if kind == "leader_estimate" else "plant", ctrl, key)
            send(ctrl, "plant", keys.cmd(run, i + 1))
    # the telemetry, on either wire, to the recorder, a monitor and a ROS 2 bridge (read-only: nothing out)
    for reader in [r for r in ("recorder", "monitor", "bridge") if r in procs]:
        send("plant", reader, keys.plant_telemetry(run))
        for i in range(graph.n):
            send(host[i], reader, keys.telemetry(run, i + 1))
            if reader == "monitor" and blocks is None:  # the block wire has no per-follower states
                send("plant", "monitor", keys.state(run, i + 1))
    return out


def telemetry_batch(rate_hz: float, senders: int = 1) -> int:
    """Ticks per telemetry message: about 100 messages a second from a process whose
    ``senders`` followers each send their own, but at least 4 a second from each (a
    process hosting 50 followers at 100 Hz sent 5000 a second, a third of its puts)."""
    return max(1, min(int(round(rate_hz * senders / 100.0)), int(rate_hz // 4)))


def group_name(agents: list[int]) -> str:
    """A controller process's name from its followers (numbered from 1): ``controller-1-2-3``
    for up to four, ``controller-1-to-25`` for a longer run of consecutive ones, and
    ``controller-7-and-12-more`` otherwise (a name that lists 100 followers is too long for
    a file name)."""
    if len(agents) <= 4:
        return "controller-" + "-".join(map(str, agents))
    if agents == list(range(agents[0], agents[0] + len(agents))):
        return f"controller-{agents[0]}-to-{agents[-1]}"
    return f"controller-{agents[0]}-and-{len(agents) - 1}-more"


def groups_of(n: int, per_process: int) -> list[list[int]]:
    """The followers (0-based) of each controller process: consecutive runs of ``per_process``."""
    return [list(range(s, min(s + per_process, n))) for s in range(0, n, per_process)]


@dataclass(frozen=True)
class Block:
    """What one controller process hears and sends on the block wire (followers 0-based).

    Its rows' subscriptions (:func:`subscriptions`) are the whole of it: ``states`` is the
    union of its rows' own and in-neighbours' states, ``leader`` whether a row hears the
    leader, ``est_in[p]`` the followers of process ``p`` whose estimates a row here hears;
    nothing outside the rows reaches the process.  ``est_out[p]``: the followers here whose
    estimates a row of ``p`` hears."""

    name: str
    agents: tuple[int, ...]
    states: tuple[int, ...]
    leader: bool
    est_in: dict
    est_out: dict


def block_layout(graph, estimated: bool, groups: list[list[int]]) -> dict[str, Block]:
    """``{process name: Block}`` for controller processes hosting ``groups`` (0-based followers)."""
    name_of = {i: group_name([a + 1 for a in g]) for g in groups for i in g}
    hears: dict[str, dict[str, set]] = {name_of[g[0]]: {} for g in groups}  # receiver -> sender -> followers
    for g in groups:
        me = name_of[g[0]]
        for i in g:
            for j in graph.in_neighbours(i) if estimated else ():
                if name_of[j] != me:
                    hears[me].setdefault(name_of[j], set()).add(j)
    out = {}
    for g in groups:
        me = name_of[g[0]]
        states = sorted({*g, *(j for i in g for j in graph.in_neighbours(i))})
        out[me] = Block(
            me,
            tuple(g),
            tuple(states),
            any(graph.pinned(i) or not estimated for i in g),
            {src: tuple(sorted(js)) for src, js in sorted(hears[me].items())},
            {dst: tuple(sorted(h[me])) for dst, h in sorted(hears.items()) if me in h},
        )
    return out


def connect_one_way(procs: dict) -> None:
    """Each process connects to those before it in ``procs``' order, and the later ones to it:
    one side of each pair.  When both connect, the two opens race for the one link zenoh keeps
    per pair of peers; it refuses the loser (an ERROR, "close message (reason INVALID) in
    response to an OpenSyn"), and the loser's connector retries that endpoint every
    ``connect/retry`` period for the whole run.  A restarted process reconnects both ways: it
    connects to those before it, and the connectors of those after it retry until it is back."""
    names = list(procs)
    for at, name in enumerate(names):
        procs[name]["connect"] = [ep for other in names[:at] for ep in procs[other]["listen"]]
