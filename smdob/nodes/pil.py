"""The real-time batch of a controller process whose follower's law is the firmware
(:class:`smdob.firmware.pil.FirmwareFollower`): the process's loop, its stale policy and
its catch-up as for any batch, each period's step sent to the board; and the launcher's part
of ``smdob run --pil I``: the process of its own, the checks, the command line."""

from __future__ import annotations

from .pack import Pack


class FirmwarePack(Pack):
    """A batch of one follower, stepped by its :class:`FirmwareFollower`.  A catch-up after
    a stall steps the board on the newest samples (``controller.catch_up = "newest"``)."""

    def load(self, latest: dict) -> None:
        super().load(latest)
        self._latest = latest

    def step(self, node, k: int, owns: list, ages: list, publish: bool = True) -> None:
        f = self.followers[0]
        self.tick = owns[0].tick
        if self.estimated and not f.has_stepped:  # the batch started the estimate
            f.lve.w[...] = self.w
        f.step(node, k, *f.messages(self._latest.__getitem__), publish=publish, ages=ages[0])
        if self.estimated:
            self.w[...] = f.lve.w
        self.has_stepped, self.bridging = True, False


def pil_groups(groups: list[list[int]], pil: int | None) -> list[list[int]]:
    """The controller processes' followers (0-based) with follower ``pil`` (from 1; None: no
    board) taken out into a process of its own, since its bridge steps one follower; the rest
    stay packed."""
    if pil is None:
        return groups
    i, out = pil - 1, []
    for g in groups:
        if i not in g:
            out.append(g)
            continue
        at = g.index(i)
        out += [part for part in (g[:at], [i], g[at + 1 :]) if part]
    return out


def check_pil(sc, pil: int, external, blocks: bool, faults) -> None:
    """ValueError, in one line, when follower ``pil`` (from 1) cannot be on the board in this
    run: out of range, an outside agent, on the block wire, a fault on its controller, or a
    graph row or dimension larger than the firmware's buffers."""
    if not 1 <= pil <= sc.n or pil in external or blocks:
        raise ValueError(f"--pil {pil}: a follower from 1 to {sc.n}, not --external, not --wire blocks")
    if any(target == f"controller-{pil}" for _, _, target in faults):
        raise ValueError(f"--pil {pil}: its controller's state is on the board; a fault cannot restart it")
    from ..firmware.law import law_config

    law_config(sc, pil - 1, "float")


def pil_argv(sc, info, pil: int, pil_link: str, external, blocks, faults, out_dir, nice: int) -> list[str]:
    """What follower ``pil``'s controller process adds to its command line to bridge to the
    firmware (built into the run's folder), after checking the run allows it.  The process
    starts at the launcher's priority: the emulator, standing for a processor of its own,
    keeps it, while the bridge steps down by ``nice`` to the run's once its board runs."""
    check_pil(sc, pil, external, blocks is not None, faults)
    from ..firmware.build import ToolMissing, build

    try:
        elf = build("float", out_dir / "firmware").elf
    except ToolMissing as exc:
        raise ValueError(f"--pil: {exc}") from None
    info["processes"][f"controller-{pil}"]["pil"] = f"qemu mps2-an386 (Cortex-M4F), float firmware, {pil_link}"
    return ["--pil", str(elf), "--pil-link", pil_link, "--pil-nice", str(nice)]
