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
