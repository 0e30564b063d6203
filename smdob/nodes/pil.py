"""The real-time batch of a controller process whose follower's law is the firmware
(:class:`smdob.firmware.pil.FirmwareFollower`): the process's loop, its stale policy and
its catch-up as for any batch, each period's step sent to the board."""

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
