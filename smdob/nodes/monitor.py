"""``smdob monitor RUN_JSON``: a live, read-only view of a running run, in the terminal.

It joins the run as its ``monitor`` (generated credentials and zenoh id; the access control
lets it receive telemetry and states and put nothing), subscribes to every follower's
telemetry and the plant's, and watches the processes' liveliness tokens.  Per follower:
the tracking error ``max |x - x0|``, the applied command and whether it is clipped, the
plant's fallbacks, the controller's deadline misses and stale inputs, and its status
(``STALE`` as soon as its controller's liveliness token goes, or when its newest telemetry
is more than 1 s of run time behind the plant's, so that a stall of the monitor itself marks
nobody; ``fallback`` while the plant applies its safe command).  For the run: the plant's
tick, the time left, the plant's misses.  ``--once`` prints one frame as plain text as soon
as the plant and every follower whose controller is there have been heard (a follower with
no controller is waited for :data:`SETTLE_S` at most), and exits 0; it says in one line, and
exits 1, when the run is over or nothing of it is heard within ``--timeout``.  ``--plain``
prints a frame every ``--every`` seconds as plain text, for logs.
"""

from __future__ import annotations

import json
import pathlib
import sys
import threading
import time

import numpy as np
import zenoh

from transport import keys
from transport.messages import DecodeError, decode
from transport.session import make_config

SILENT_S = 1.0  # a follower whose telemetry is this much run time behind the plant's is stale
SETTLE_S = 1.0  # --once: how long after the plant's first telemetry a follower with no controller is waited for


class View:
    """What the monitor knows, updated from zenoh's callbacks, read by :meth:`rows`."""

    def __init__(self, view: dict, run: str, clock=time.monotonic):
        self.view, self.run, self.n, self.clock = view, run, int(view["n"]), clock
        sat = view.get("saturation")
        self.lo, self.hi = (np.asarray(sat[0]), np.asarray(sat[1])) if sat else (None, None)
        self.lock = threading.Lock()
        self.tick, self.plant_missed = None, None
        self.err, self.u, self.fallback = [np.nan] * self.n, [np.nan] * self.n, [False] * self.n
        self.fallbacks = [0] * self.n
        self.vr, self.clipped = [np.nan] * self.n, [False] * self.n
        self.missed, self.stale, self.heard = [None] * self.n, [0] * self.n, [0.0] * self.n
        self.last_tick: list[int | None] = [None] * self.n  # each follower's newest telemetry row's tick
        self.plant_heard: float | None = None  # when the plant's first telemetry came
        self.alive: set[str] = set()
        self.rejected = 0

    def on_sample(self, sample) -> None:
        key = str(sample.key_expr)
        try:
            kind, agent = keys.parse(key)
            msg = decode(sample.payload.to_bytes(), kind=kind, agent=agent)
        except (ValueError, DecodeError):
            with self.lock:
                self.rejected += 1
            return
        a, now = msg.arrays, self.clock()
        with self.lock:
            if kind == "plant":
                self.tick = int(a["ticks"][-1])
                self.plant_heard = now if self.plant_heard is None else self.plant_heard
                self.plant_missed = msg.scalars.get("missed", self.plant_missed)
                err = np.abs(a["x"][-1] - a["x0"][-1][None, :]).max(axis=1)
                for i in range(self.n):
                    self.err[i], self.u[i] = float(err[i]), float(a["u"][-1][i][0])
                    self.fallback[i] = bool(a["fallback"][-1][i] > 0)
                    self.fallbacks[i] += int((a["fallback"][:, i] > 0).sum())
            elif kind == "telemetry" and 1 <= agent <= self.n:
                i = agent - 1
                vr = a["vr"][-1]
                self.vr[i], self.heard[i], self.last_tick[i] = float(vr[0]), now, int(a["ticks"][-1])
                self.clipped[i] = self.lo is not None and bool(((vr < self.lo[i]) | (vr > self.hi[i])).any())
                self.stale[i] = int(a["stale"][-1]) if "stale" in a else 0
                self.missed[i] = msg.scalars.get("missed", self.missed[i])

    def on_token(self, sample) -> None:
        who = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.lock:
            (self.alive.add if sample.kind == zenoh.SampleKind.PUT else self.alive.discard)(who)

    def complete(self) -> bool:
        """The plant heard, and every follower: heard, or without a controller for
        :data:`SETTLE_S` since the plant's first telemetry (its token may come a little later)."""
        with self.lock:
            if self.tick is None:
                return False
            settled = self.clock() - self.plant_heard >= SETTLE_S
            return all(h > 0 or (settled and f"controller-{i + 1}" not in self.alive) for i, h in enumerate(self.heard))

    def rows(self) -> tuple[str, list[list[str]]]:
        """The run's line and one row per follower (strings), at this moment."""
        rate, duration = float(self.view["rate_hz"]), float(self.view["duration_s"])
        silent_ticks = SILENT_S * rate
        with self.lock:
            if self.tick is None:
                head = f"run {self.run}: waiting for the plant"
            else:
                left = max(0.0, duration - self.tick / rate)
                head = (f"run {self.run}: tick {self.tick} (t = {self.tick / rate:.2f} s), {left:.1f} s left, "
                        f"plant misses {self.plant_missed if self.plant_missed is not None else '-'}, "
                        f"malformed messages dropped {self.rejected}")  # fmt: skip
            out = []
            for i in range(self.n):
                name = f"controller-{i + 1}"
                behind = self.tick is not None and self.last_tick[i] is not None
                behind = behind and self.tick - self.last_tick[i] > silent_ticks  # in run time, as the plant goes on
                if self.heard[i] == 0.0 and name in self.alive:
                    status = "waiting"  # started, not heard yet
                elif name not in self.alive or behind:
                    status = "STALE"
                elif self.fallback[i]:
                    status = "fallback"
                else:
                    status = "ok"
                out.append([
                    str(i + 1), status, f"{self.err[i]:.3f}", f"{self.vr[i]:+.3f}", f"{self.u[i]:+.3f}",
                    "yes" if self.clipped[i] else "no", str(self.fallbacks[i]),
                    "-" if self.missed[i] is None else str(int(self.missed[i])), str(self.stale[i]),
                ])  # fmt: skip
        return head, out


HEADER = ["follower", "status", "|x - x0|", "vr", "u", "clipped", "fallbacks", "misses", "stale inputs"]


def plain(head: str, rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[c]) for r in rows)) if rows else len(h) for c, h in enumerate(HEADER)]
    lines = [head, "  ".join(h.rjust(w) for h, w in zip(HEADER, widths))]
    lines += ["  ".join(v.rjust(w) for v, w in zip(r, widths)) for r in rows]
    return "\n".join(lines)


def run_monitor(run_json, once: bool = False, plain_every: float | None = None, timeout: float = 10.0) -> int:
    info = json.loads(open(run_json, encoding="utf-8").read())
    mon = info["monitor"]
    run = info["run"]
    if (over := ended(pathlib.Path(run_json))) is not None:
        print(f"smdob monitor: run {run} is over: its outputs are in {over.parent}/", file=sys.stderr)
        return 1
    config = mon.get("zenoh_config") or info.get("zenoh_config")
    session = zenoh.open(make_config([], mon.get("connect", []), config))
    view = View(mon["view"], run)
    subs = [session.declare_subscriber(key, view.on_sample) for key in keys.all_telemetry(run)]
    subs.append(session.liveliness().declare_subscriber(f"{keys.prefix(run)}/alive/*", view.on_token, history=True))
    try:
        if once:
            deadline = time.monotonic() + timeout
            while not view.complete() and time.monotonic() < deadline:
                time.sleep(0.05)
            if view.tick is None:
                why = "is over" if ended(pathlib.Path(run_json)) else f"sent no plant telemetry within {timeout:g} s"
                print(f"smdob monitor: run {run} {why}", file=sys.stderr)
                return 1
            print(plain(*view.rows()), flush=True)
            return 0
        if plain_every is not None:
            return _plain_loop(view, plain_every)
        return _live(view)
    except KeyboardInterrupt:
        return 0
    finally:
        for s in subs:
            s.undeclare()
        session.close()


def ended(run_json: pathlib.Path) -> pathlib.Path | None:
    """The run's ``summary.json`` when the run it describes is over (written after this
    run.json: a reused output folder's older one does not count), else None."""
    summary = run_json.parent / "summary.json"
    try:
        return summary if summary.stat().st_mtime >= run_json.stat().st_mtime else None
    except OSError:
        return None


def _plain_loop(view: View, every: float) -> int:
    seen_plant = False
    while True:
        head, rows = view.rows()
        print(f"--- {time.time():.3f}\n{plain(head, rows)}", flush=True)
        seen_plant = seen_plant or view.tick is not None
        if seen_plant and "plant" not in view.alive:
            return 0  # the run is over
        time.sleep(every)


def _live(view: View) -> int:
    from rich.live import Live
    from rich.table import Table

    def table() -> Table:
        head, rows = view.rows()
        t = Table(title=head)
        for h in HEADER:
            t.add_column(h, justify="right")
        for r in rows:
            t.add_row(*r, style="bold red" if r[1] == "STALE" else ("yellow" if r[1] == "fallback" else None))
        return t

    seen_plant = False
    with Live(table(), refresh_per_second=4) as live:
        while True:
            time.sleep(0.25)
            live.update(table())
            seen_plant = seen_plant or view.tick is not None
            if seen_plant and "plant" not in view.alive:
                return 0
