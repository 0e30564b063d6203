"""Processor in the loop: a follower whose law is the firmware on the emulated board.

:class:`FirmwareFollower` is :class:`smdob.follower.Follower` with its step sent to the
board: the controller process around it keeps everything ``docs/protocol.md`` asks of a
controller (its graph row's subscriptions, the handshake, the estimate before the
command, telemetry), and the board computes the step from the same samples, in float."""

from __future__ import annotations

import pathlib
import time

import numpy as np

from ..follower import Follower, Publisher
from ..scenario import Scenario
from . import frames
from .board import Board
from .build import Image
from .law import FirmwareLaw, encode_step, law_config

ROUND_TRIPS_KEPT = 4096
# the rates a real-time run with the board in the loop can take, highest first
PIL_RATES = (1000.0, 500.0, 250.0, 200.0, 100.0, 50.0, 20.0, 10.0)


def board_rate(sc: Scenario, i: int, link: str = "ethernet", steps: int = 50) -> tuple[float, float] | None:
    """The highest rate of :data:`PIL_RATES` (the scenario's own first), at most the scenario's,
    whose step round trips to the board of follower ``i``'s law, a period apart as in a run,
    take at most half a period (median of ``steps``): ``(rate, median seconds)``, or None.
    The steps are on zero states: the link's time, which is most of it.  Spaced a period apart
    the board and the host idle between steps, and waking them costs more than a step does
    back to back."""
    import statistics
    import tempfile

    from .build import build

    cfg = law_config(sc, i, "float")
    rates = [sc.rate_hz, *(r for r in PIL_RATES if r < sc.rate_hz)]
    with tempfile.TemporaryDirectory(prefix="smdob-pil-") as folder:
        with Board(build("float", pathlib.Path(folder)), count=False, link=link) as board:
            law = FirmwareLaw(board, cfg)
            zeros = np.zeros(cfg.m)
            d = cfg.d
            payload = encode_step(cfg, 0, zeros, zeros, zeros, zeros, np.zeros(2), cfg.weights, cfg.weights,
                                  np.zeros((d, cfg.m)), np.zeros((d, cfg.m)), np.zeros((d, cfg.m)))  # fmt: skip
            for rate in rates:
                times, due = [], time.perf_counter()
                for _ in range(steps):
                    due += 1.0 / rate
                    t0 = time.perf_counter()
                    law.step(payload)
                    times.append(time.perf_counter() - t0)
                    time.sleep(max(0.0, due - time.perf_counter()))
                median = statistics.median(times)
                if median <= 0.5 / rate:
                    return rate, median
    return None


class FirmwareFollower(Follower):
    """``reply_timeout_s``: how long a step waits for the board's answer (real time: a period;
    None: the board's own 10 s, for lockstep, where every tick waits anyway).  In real time a
    step the board does not answer in time, or answers with an error or a bad frame, is
    counted by reason and publishes nothing, so the plant holds the last command (as for a
    controller that misses its deadline); a late answer is dropped when it comes."""

    def __init__(
        self, sc: Scenario, run: str, i: int, elf: pathlib.Path, link: str = "ethernet", telemetry_every=None,
        reply_timeout_s: float | None = None,
    ):  # fmt: skip
        super().__init__(sc, run, i, telemetry_every)
        self.cfg = law_config(sc, i, "float")
        # uncounted: -icount halves the emulator's speed; smdob firmware report counts instead
        self.board = Board(Image("float", pathlib.Path(elf), pathlib.Path(elf).parent), count=False, link=link)
        self.law = FirmwareLaw(self.board, self.cfg)
        if reply_timeout_s is not None:
            self.board.sock.settimeout(reply_timeout_s)
        self.lenient = reply_timeout_s is not None
        self.failed = {"timeout": 0, "refused": 0, "bad_frame": 0}
        self.first = True
        self.trips = np.zeros(ROUND_TRIPS_KEPT)  # the latest steps' round trips, for the report
        self.trip_count = 0

    def step(
        self, node: Publisher, k: int, own, nbr, leader, est, publish: bool = True, ages: dict[str, float] | None = None
    ) -> None:
        """:meth:`Follower.step`, the law on the board."""
        rb, cfg = self.row, self.cfg
        stale = self.row_weights(ages)
        self.load_samples(nbr, leader, est)
        x, v = own.arrays["x"], own.arrays["v"]
        flags, w_start = 0, None
        if self.first:  # the protocol's start (controller.init = measured) and the estimate's
            flags = frames.STEP_START if self.sc.protocol.init == "measured" else 0
            if self.estimated:
                flags |= frames.STEP_SET_ESTIMATE
                w_start = self.lve.w[0]
            self.first = False
        payload = encode_step(cfg, flags, x, v, rb.x0, rb.v0, rb.pin, rb.wx, rb.ww, rb.nx, rb.nv, rb.nw, w_start)
        t0 = time.perf_counter()
        try:
            out = self.law.step(payload).astype(np.float64)  # a float's exact double
        except (TimeoutError, frames.FrameError) as exc:
            if not self.lenient:
                raise
            self.failed[_reason(exc)] += 1
            return
        self.trips[self.trip_count % ROUND_TRIPS_KEPT] = time.perf_counter() - t0
        self.trip_count += 1
        self.stale_inputs += stale
        self.has_stepped = True
        if self.estimated:
            v_ff = self.lve.w.copy()
            self.lve.w[0] = out[3]
            if publish:
                self.publish_estimate(node, k, self.lve.w[0])
        else:
            v_ff = rb.v0[None]
        if publish:
            dh_hat = out[2] if self.proto.dh_hat is not None else None
            self.publish_command(node, k, own, out[0], out[1], dh_hat, v_ff[0], ages, stale)

    def counts(self) -> dict:
        info = self.board.hello()
        return super().counts() | {
            "pil": {
                "board": f"qemu mps2-an386 (Cortex-M4F), float, {self.board.link}",
                "frames": info.frames,
                "frames_refused": info.bad,
                "steps": info.steps,
                "stack_used_bytes": info.stack_used,
                "round_trip_s": self.round_trips(),
                "steps_failed": dict(self.failed),
                "late_answers_dropped": self.law.late,
            }
        }

    def round_trips(self) -> dict:
        """Median and 99th percentile of the latest steps' round trips to the board."""
        kept = self.trips[: min(self.trip_count, ROUND_TRIPS_KEPT)]
        if not kept.size:
            return {"n": 0}
        p50, p99 = np.percentile(kept, [50, 99])
        return {"p50": float(p50), "p99": float(p99), "n": int(kept.size)}

    def close(self) -> None:
        self.board.close()


def _reason(exc: Exception) -> str:
    if isinstance(exc, TimeoutError):
        return "timeout"
    return "refused" if str(exc).startswith("the firmware refused") else "bad_frame"
