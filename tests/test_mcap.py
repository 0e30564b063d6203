"""Issue 13: a run as ``recording.mcap`` (one channel per key, a JSON schema each, one message
a tick), written by ``smdob sim --mcap`` in virtual time and by ``smdob run`` (tested with
real processes in tests/test_network.py), and read back by ``smdob replay``."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import numpy as np
from mcap.reader import make_reader

from smdob.cli.commands import sim_run_id
from smdob.results.mcap_io import mcap_from_trajectories
from smdob.results.replay import trajectories_from_mcap
from smdob.scenario import load
from smdob.sim.runner import simulate
from transport import keys

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"


def expected_topics(sc, run: str) -> set[str]:
    """Every key of a run, from the scenario (not from the writer)."""
    topics = {keys.leader(run), keys.plant_telemetry(run)}
    for a in range(1, sc.n + 1):
        topics |= {keys.state(run, a), keys.cmd(run, a), keys.telemetry(run, a)}
        if sc.estimated:
            topics.add(keys.leader_estimate(run, a))
    return topics


def channel_table(path) -> dict[str, tuple[str, str, str, int]]:
    """``{topic: (message encoding, schema name, schema encoding, count)}`` as the reader gives it."""
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    counts = summary.statistics.channel_message_counts
    return {
        ch.topic: (ch.message_encoding, summary.schemas[ch.schema_id].name, summary.schemas[ch.schema_id].encoding,
                   counts.get(cid, 0))
        for cid, ch in summary.channels.items()
    }  # fmt: skip


def test_sim_mcap_has_every_key_with_a_schema_and_replays_to_the_same_run(tmp_path):
    sc = load(PAPER, ["duration_s=2", "controller.rate_hz=200"])
    tr = simulate(sc)
    run = sim_run_id(sc)
    counts = mcap_from_trajectories(sc, tr, tmp_path / "recording.mcap", run)
    table = channel_table(tmp_path / "recording.mcap")
    assert set(table) == expected_topics(sc, run)
    assert all(
        enc == "json" and name.startswith("smdob.") and senc == "jsonschema" for enc, name, senc, _ in table.values()
    )
    assert {t: c for t, (_, _, _, c) in table.items()} == counts
    assert counts[keys.state(run, 1)] == sc.ticks + 1 and counts[keys.cmd(run, 4)] == sc.ticks
    back, stats = trajectories_from_mcap(sc, tmp_path / "recording.mcap", sc.ticks)
    assert stats["rejected"] == 0 and stats["frames"] == sum(counts.values())
    for name in ("x", "v", "x0", "v0", "vr", "u", "sliding", "dh_hat", "w"):
        np.testing.assert_array_equal(getattr(back, name), getattr(tr, name), err_msg=name)  # JSON floats round-trip
    with open(tmp_path / "recording.mcap", "rb") as fh:  # publish time = the tick's time, log time the same here
        _, ch, msg = next(
            m for m in make_reader(fh).iter_messages() if m[1].topic == keys.cmd(run, 2) and m[2].sequence == 7
        )
    assert json.loads(msg.data)["tick"] == 7 and msg.publish_time == msg.log_time == round(7 / sc.rate_hz * 1e9)


def test_replay_of_a_folder_without_a_recording_is_a_one_line_error(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "smdob.cli", "replay", str(tmp_path)], cwd=ROOT, capture_output=True, text=True
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "no recording.mcap or recording.msgpack" in r.stderr


def _frames(n: int, m: int, rows: int, rng) -> list:
    """Decoded-like telemetry of a run: a plant batch and each follower's, with awkward floats
    (negative zero, subnormals, huge and whole numbers) among random ones."""
    from transport.messages import Message

    def awkward(shape):
        a = rng.normal(size=shape) * 10.0 ** rng.integers(-300, 300, size=shape)
        a.flat[: min(4, a.size)] = [-0.0, 5e-324, 1.0, 1e300][: min(4, a.size)]
        return a

    ticks = np.arange(rows, dtype=float) + 7
    plant = {name: awkward((rows, n, m)) for name in ("x", "v", "u")}
    plant.update(
        ticks=ticks, x0=awkward((rows, m)), v0=awkward((rows, m)), fallback=(rng.random((rows, n)) < 0.3) * 1.0
    )
    frames = [("smdob/r/plant/telemetry", Message("plant", 0, 0, 7, 0.07, 10**18, plant))]
    for a in range(1, n + 1):
        tel = {name: awkward((rows, m)) for name in ("vr", "sliding", "dh_hat", "w")}
        tel.update(ticks=ticks, age_max=rng.random(rows), stale=rng.integers(0, 3, rows) * 1.0)
        frames.append((f"smdob/r/agent/{a}/telemetry", Message("telemetry", a, 0, 7, 0.07, 10**18 + a, tel)))
    return frames


def test_a_run_s_mcap_is_what_json_dumps_of_each_message_gives(tmp_path):
    """``mcap_from_messages`` writes its JSON itself: every message, its topic, times and
    sequence, equal to the dict of the module's doc through ``json.dumps`` (written here)."""
    from types import SimpleNamespace

    from smdob.results.mcap_io import mcap_from_messages

    n, m, rows, rate = 3, 2, 5, 100.0
    frames = _frames(n, m, rows, np.random.default_rng(4))
    mcap_from_messages(SimpleNamespace(n=n, rate_hz=rate), frames, tmp_path / "r.mcap", "r")
    want = []
    for _, msg in frames:
        a, last = msg.arrays, int(msg.arrays["ticks"][-1])
        for row, tk in enumerate(a["ticks"].astype(int).tolist()):
            log, head = msg.stamp_ns - (last - tk) * 10_000_000, {"tick": tk, "t": tk / rate}
            if msg.kind == "plant":
                want.append(
                    ("smdob/r/leader/state", log, {**head, "x0": a["x0"][row].tolist(), "v0": a["v0"][row].tolist()})
                )
                for i in range(n):
                    xv = {"x": a["x"][row, i].tolist(), "v": a["v"][row, i].tolist()}
                    want.append((f"smdob/r/agent/{i + 1}/state", log, {**head, **xv}))
                fb = [bool(f > 0) for f in a["fallback"][row]]
                want.append(("smdob/r/plant/telemetry", log, {**head, "u": a["u"][row].tolist(), "fallback": fb}))
                continue
            k = f"smdob/r/agent/{msg.agent}/"
            want.append((k + "cmd", log, {**head, "vr": a["vr"][row].tolist()}))
            tel = {**head, "sliding": a["sliding"][row].tolist(), "dh_hat": a["dh_hat"][row].tolist(),
                   "age_max": float(a["age_max"][row]), "stale": float(a["stale"][row])}  # fmt: skip
            want.append((k + "telemetry", log, tel))
            want.append((k + "leader_estimate", log, {**head, "w": a["w"][row].tolist()}))
    with open(tmp_path / "r.mcap", "rb") as fh:
        messages = make_reader(fh).iter_messages(log_time_order=False)  # in the order written
        got = [(ch.topic, msg.log_time, msg.publish_time, msg.data) for _, ch, msg in messages]
    assert len(got) == len(want) == rows * (2 + 4 * n)
    assert [(t, log) for t, log, _, _ in got] == [(t, log) for t, log, _ in want]
    for (topic, _, publish, data), (_, _, fields) in zip(got, want):
        assert data == json.dumps(fields, allow_nan=True).encode(), topic
        assert publish == round(fields["tick"] * 1e9 / rate)
