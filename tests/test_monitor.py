"""``smdob monitor``'s view (smdob.nodes.monitor.View), fed samples as zenoh's callbacks would,
on simulated time: a follower is STALE by the run's time, not the monitor's, so that a stall of
the monitor marks nobody; ``--once`` has its frame as soon as every follower is known; a run
that is over is said in one line."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import zenoh

from smdob.nodes.monitor import SETTLE_S, View, run_monitor
from transport import keys
from transport.messages import Message, encode

RUN, RATE, N = "mon-test", 100.0, 3
VIEW = {"n": N, "m": 1, "rate_hz": RATE, "duration_s": 10.0, "saturation": [[[-5.0]] * N, [[10.0]] * N]}


class _Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _sample(key: str, msg: Message):
    return SimpleNamespace(key_expr=key, payload=SimpleNamespace(to_bytes=lambda: encode(msg)))


def _plant(view: View, tick: int) -> None:
    z = np.zeros((1, N, 1))
    arrays = {"ticks": np.array([float(tick)]), "x": z, "v": z, "x0": np.zeros((1, 1)), "v0": np.zeros((1, 1)),
              "u": z, "fallback": np.zeros((1, N))}  # fmt: skip
    view.on_sample(_sample(keys.plant_telemetry(RUN), Message("plant", 0, 0, tick, tick / RATE, 0, arrays)))


def _follower(view: View, i: int, tick: int) -> None:
    arrays = {"ticks": np.array([float(tick)]), "vr": np.zeros((1, 1)), "sliding": np.zeros((1, 1))}
    view.on_sample(_sample(keys.telemetry(RUN, i), Message("telemetry", i, 0, tick, tick / RATE, 0, arrays)))


def _token(view: View, name: str, kind=zenoh.SampleKind.PUT) -> None:
    view.on_token(SimpleNamespace(key_expr=f"{keys.prefix(RUN)}/alive/{name}", kind=kind))


def _status(view: View) -> list[str]:
    return [row[1] for row in view.rows()[1]]


def test_stale_is_judged_in_run_time_so_a_stalled_monitor_marks_nobody():
    clock = _Clock()
    view = View(VIEW, RUN, clock)
    for name in ("plant", "controller-1", "controller-2", "controller-3"):
        _token(view, name)
    _plant(view, 500)
    for i in (1, 2, 3):
        _follower(view, i, 500)
    assert _status(view) == ["ok", "ok", "ok"]
    clock.now += 5.0  # the monitor itself held up: nothing came meanwhile
    assert _status(view) == ["ok", "ok", "ok"]
    _plant(view, 700)  # 2 s of run later, follower 2 is 1.5 s behind, follower 3 within 1 s
    _follower(view, 1, 700)
    _follower(view, 2, 550)
    _follower(view, 3, 620)
    assert _status(view) == ["ok", "STALE", "ok"]
    _token(view, "controller-1", zenoh.SampleKind.DELETE)  # its controller gone: at once
    assert _status(view) == ["STALE", "STALE", "ok"]


def test_once_has_its_frame_when_every_follower_is_heard_or_has_no_controller_for_a_moment():
    clock = _Clock()
    view = View(VIEW, RUN, clock)
    for name in ("plant", "controller-1", "controller-3"):  # controller-2 never came
        _token(view, name)
    assert not view.complete()
    _plant(view, 10)
    _follower(view, 1, 10)
    _follower(view, 3, 10)
    assert not view.complete()  # controller-2's token may be on its way
    clock.now += SETTLE_S
    assert view.complete() and _status(view) == ["ok", "STALE", "ok"]
    _token(view, "controller-2")
    assert not view.complete()  # there after all: its telemetry is waited for
    _follower(view, 2, 12)
    assert view.complete()


def test_a_run_that_is_over_is_said_in_one_line(tmp_path, capsys):
    run_json = tmp_path / "run.json"
    run_json.write_text(json.dumps({"run": RUN, "monitor": {"connect": [], "view": VIEW}}))
    (tmp_path / "summary.json").write_text("{}")
    assert run_monitor(run_json, once=True, timeout=30.0) == 1
    out, err = capsys.readouterr()
    assert out == "" and err == f"smdob monitor: run {RUN} is over: its outputs are in {tmp_path}/\n"
