"""Checks of a networked run's options, made before any process or session starts: the
block wire asked for (``smdob run --wire``, ``--blocks K``), the plant's watchdog and the
controllers' clocks."""

from __future__ import annotations

import sys

from ..scenario import ScenarioError


def watchdog_warning(sc) -> str | None:
    """A real-time run whose plant watchdog (``plant.command_timeout_s``) is shorter than two
    control periods falls back to the safe command whenever a command comes a little late (at
    20 Hz the default 0.05 s is one period: 1000 followers fell back every few ticks): the
    warning that says so, or None."""
    periods = sc.guard.command_timeout_s * sc.rate_hz
    if periods >= 2.0:
        return None
    return (
        f"plant.command_timeout_s = {sc.guard.command_timeout_s:g} s is {periods:.2g} control period(s) at "
        f"{sc.rate_hz:g} Hz: the plant falls back to its safe command whenever a command is a little late "
        f"(give it 2 periods or more, e.g. --set plant.command_timeout_s={2.5 / sc.rate_hz:.3g})"
    )


def refuse_block_wire(option: str, lockstep: bool, network: bool) -> None:
    """The two runs the block wire cannot serve, refused in one line naming ``option``."""
    if lockstep:
        raise ScenarioError(f"{option}: the block wire is for real time (lockstep waits for each follower's key)")
    if network:
        raise ScenarioError(f"{option}: a [network] table needs a key per link (each has its own delay line)")


def wire_of(args) -> str:
    """``smdob run --wire``: auto is the block wire in real time when a process hosts several
    followers (a key per follower costs each such process a message per neighbour a tick), unless
    a follower is on the board (``--pil``), whose bridge speaks per follower."""
    wire = getattr(args, "wire", "auto")
    if wire == "auto":
        packed = not args.lockstep and args.agents_per_process > 1
        return "blocks" if packed and getattr(args, "pil", None) is None else "agents"
    if wire == "blocks":
        refuse_block_wire("--wire blocks", args.lockstep, False)  # [network]: run_networked, before this
    return wire


def block_wire(args, sc, agents: list[int] | None) -> dict | None:
    """``--blocks K``: the run's block wire (:func:`smdob.wiring.block_layout`, processes of K
    consecutive followers), checked in one line (status 2); None without the option."""
    per = getattr(args, "blocks", None)
    if per is None:
        return None
    from ..wiring import block_layout, groups_of

    if per < 1:
        raise ScenarioError(f"--blocks {per}: expected a number of followers a process, >= 1")
    refuse_block_wire("--blocks", getattr(args, "lockstep", False), sc.network is not None)
    groups = groups_of(sc.n, per)
    if agents is not None and agents not in groups:
        raise ScenarioError(
            f"--blocks {per}: followers {','.join(str(a + 1) for a in agents)} are not one process's "
            f"(processes host {per} consecutive followers: 1-{min(per, sc.n)}, ...)"
        )
    return block_layout(sc.graph, sc.estimated, groups)


def clocks_check(sc, per_process: int, lockstep: bool, auto: bool = False) -> int:
    """``[clocks]`` in a run of processes: a process hosting several followers has one clock,
    so theirs must be one (a ScenarioError otherwise; ``auto``, the packing chosen for the
    host, falls back to a process per follower instead); returns the followers a process.
    In lockstep the plant's ticks clock every step, so the table does not apply, which a
    warning says."""
    if sc.clocks is None:
        return per_process
    if lockstep:
        print(
            "smdob: warning: clocks: not applied in lockstep (the plant's ticks clock every controller's step); "
            'summary.json says "clocks": null',
            file=sys.stderr,
        )
        return per_process
    from ..wiring import groups_of

    for g in groups_of(sc.n, per_process):
        if not sc.clocks.shared(g):
            if auto:
                return 1
            names = ", ".join(str(i + 1) for i in g)
            raise ScenarioError(
                f"clocks: followers {names} share a controller process (--agents-per-process {per_process}), "
                "which has one clock, but their clocks differ"
            )
    return per_process
