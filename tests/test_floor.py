"""The zenoh floor (smdob.bench.floor): the run's traffic alone, in the run's processes.

The payloads are real messages of the keys they go on; a short floor at 100 Hz has every
process report its figures.  How many deadlines the loaded test machine misses is not
asserted; that the figures account for every planned tick is.
"""

from __future__ import annotations

import base64
import math
import pathlib

import pytest

from smdob.bench.floor import RECORDER_HZ, payloads, plan, run_floor
from smdob.scenario import load
from smdob.wiring import subscriptions, telemetry_batch
from transport import keys
from transport.messages import decode

pytestmark = pytest.mark.realtime  # run alone (pyproject.toml markers)

PAPER = pathlib.Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"


def test_every_payload_is_a_valid_message_of_its_key():
    sc = load(PAPER)
    data = payloads(sc, "t", 1000.0, 10.0)
    assert len(data) == 2 + 4 * sc.n  # leader, plant telemetry; state, cmd, estimate, telemetry each
    for key, payload in data.items():
        kind, agent = keys.parse(key)
        msg = decode(payload, kind=kind, agent=agent)
        if kind in ("telemetry", "plant"):
            assert msg.arrays["ticks"].shape == (telemetry_batch(1000.0),)


def test_the_plan_follows_the_graph():
    sc = load(PAPER)
    info = plan(sc, 1000.0, 1.0, per_process=3, run="t")
    procs = info["processes"]
    assert list(procs) == ["plant", "controller-1-2-3", "controller-4", "recorder"]
    for at, (name, spec) in enumerate(procs.items()):
        assert spec["expect"] == [other for other in procs if other != name]
        assert spec["connect"] == [procs[other]["listen"][0] for other in list(procs)[:at]]  # one side of each pair
    rows = [k for i in range(3) for k, _, _ in subscriptions(sc.graph, sc.estimated, "t", i)]
    assert procs["controller-1-2-3"]["subs"] == list(dict.fromkeys(rows))
    assert [k for k, _ in procs["controller-4"]["tick"]] == [keys.leader_estimate("t", 4), keys.cmd("t", 4)]
    assert [k for k, _ in procs["plant"]["tick"]] == [keys.leader("t")] + [keys.state("t", a) for a in range(1, 5)]
    assert base64.b64decode(procs["plant"]["batch"][0][1])


def test_a_short_floor_reports_from_every_process():
    sc = load(PAPER)
    res = run_floor(sc, 100.0, 1.5, per_process=2)
    names = ["plant", "controller-1-2", "controller-3-4", "recorder"]
    assert sorted(k for k in res if k != "cpu_total_per_s") == sorted(names)
    for name in names:
        r = res[name]
        rate = RECORDER_HZ if name == "recorder" else 100.0
        planned = round(1.5 * rate)
        assert r["rate_hz"] == rate and not r["stopped"]
        # every planned tick ran or was skipped by a stall, and a skipped tick counts as missed
        assert 0 < r["ticks"] <= planned <= r["ticks"] + r["missed"]
        # the fraction is over the ticks due: the plan's, or past them by a stall skipped at the end
        assert r["missed"] / (planned + r["missed"]) <= r["deadline_miss_fraction"] <= r["missed"] / planned
        assert r["cpu_per_s"] >= 0.0 and r["main_thread_cpu_per_s"] >= 0.0 and r["peak_rss_mib"] > 0.0
    assert math.isclose(res["cpu_total_per_s"], sum(res[n]["cpu_per_s"] for n in names))
    # every process was subscribed before any put: the traffic flowed
    assert sum(res["plant"]["received"].values()) > 0
    assert sum(res["recorder"]["received"].values()) > 0
