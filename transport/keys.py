"""Key expressions of a run: ``smdob/<run>/...``.  Followers are numbered from 1 (as in
the paper); no key here is a wildcard over agents, except the recorder's.  The block wire
(many followers a process) adds a process's keys, ``smdob/<run>/group/<process>/...``.
"""

from __future__ import annotations

import re

_RUN = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def check_run(run: str) -> str:
    if not isinstance(run, str) or not _RUN.match(run):
        raise ValueError(f"run id {run!r}: use 1-64 letters, digits, '-' or '_'")
    return run


def prefix(run: str) -> str:
    return f"smdob/{check_run(run)}"


def state(run: str, agent: int) -> str:
    return f"{prefix(run)}/agent/{agent}/state"


def cmd(run: str, agent: int) -> str:
    return f"{prefix(run)}/agent/{agent}/cmd"


def leader_estimate(run: str, agent: int) -> str:
    return f"{prefix(run)}/agent/{agent}/leader_estimate"


def telemetry(run: str, agent: int) -> str:
    return f"{prefix(run)}/agent/{agent}/telemetry"


def leader(run: str) -> str:
    return f"{prefix(run)}/leader/state"


def plant_telemetry(run: str) -> str:
    return f"{prefix(run)}/plant/telemetry"


def group_states(run: str, group: str) -> str:
    """The block of states a controller process ``group`` (its name) hears, from the plant
    (the block wire: :func:`smdob.wiring.block_layout`)."""
    return f"{prefix(run)}/group/{_group(group)}/states"


def group_cmds(run: str, group: str) -> str:
    """The block of commands of process ``group``'s followers, to the plant."""
    return f"{prefix(run)}/group/{_group(group)}/cmds"


def group_estimates(run: str, sender: str, receiver: str) -> str:
    """The block of leader-velocity estimates process ``sender`` sends process ``receiver``:
    those of its followers that a follower of ``receiver`` hears."""
    return f"{prefix(run)}/group/{_group(sender)}/estimates/{_group(receiver)}"


_GROUP = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def _group(name: str) -> str:
    if not isinstance(name, str) or not _GROUP.match(name):
        raise ValueError(f"process name {name!r}: use 1-64 letters, digits, '-' or '_'")
    return name


def all_telemetry(run: str) -> list[str]:
    """The recorder's subscriptions: every follower's telemetry and the plant's."""
    return [f"{prefix(run)}/agent/*/telemetry", plant_telemetry(run)]


_GROUP_KEY = re.compile(r"^smdob/[^/]+/group/([A-Za-z0-9_-]+)/(states|cmds|estimates/[A-Za-z0-9_-]+)$")
_AGENT_KEY = re.compile(r"^smdob/[^/]+/agent/(\d+)/(state|cmd|leader_estimate|telemetry)$")


def parse(key: str) -> tuple[str, int]:
    """``(kind, agent)`` for a key of this module: kind as in transport.messages (a block's
    agent is 0: its followers are in the message)."""
    m = _AGENT_KEY.match(key)
    if m:
        return m.group(2), int(m.group(1))
    m = _GROUP_KEY.match(key)
    if m:
        return m.group(2).partition("/")[0], 0
    if key.endswith("/leader/state"):
        return "leader", 0
    if key.endswith("/plant/telemetry"):
        return "plant", 0
    raise ValueError(f"not a key of a run: {key!r}")
