"""``smdob run --pil I`` in real time: the rate probe, the bridge stepping the board each period,
the emulator kept at the priority the bridge started with.

Without the ARM toolchain and QEMU the test skips, saying how to install them; with
SMDOB_REQUIRE_HOST_TOOLS=1 (as CI sets it) it fails instead."""

from __future__ import annotations

import json
import os
import pathlib
import re
import subprocess
import sys

import pytest
from test_firmware import require_tools

pytestmark = pytest.mark.realtime  # real processes on deadlines: run alone

ROOT = pathlib.Path(__file__).resolve().parent.parent


def test_a_real_time_run_with_follower_2_on_the_board_states_its_rate_and_steps_the_board(tmp_path):
    """What holds whatever the host's load: the run names the rate its probe found (at most the
    scenario's 100 Hz), the board stepped about once a period at that rate with no frame
    refused, the run's round trips are reported, and the bridge started at the launcher's
    niceness (which the emulator it starts inherits) and stepped down to the run's."""
    require_tools()
    out = tmp_path / "pil"
    argv = [sys.executable, "-m", "smdob.cli", "run", str(ROOT / "scenarios" / "paper.toml"), "--pil", "2",
            "--duration", "2", "--set", "controller.rate_hz=100", "--no-figures", "--out", str(out)]  # fmt: skip
    r = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stdout + r.stderr
    said = re.search(r"a period apart\), within half a period: this run: (\d+) Hz", r.stderr)
    assert said is not None, r.stderr
    rate = int(said.group(1))
    assert rate <= 100
    report = json.loads((out / "reports" / "controller-2.json").read_text())
    pil = report["steps"]["2"]["pil"]
    assert pil["frames_refused"] == 0 and pil["steps_failed"]["refused"] == pil["steps_failed"]["bad_frame"] == 0, pil
    assert rate <= pil["steps"] <= 2 * rate + 1, pil  # 2 s, catch-ups included
    trips = pil["round_trip_s"]
    assert trips["n"] == pil["steps"] - sum(pil["steps_failed"].values()) and 0 < trips["p50"] <= trips["p99"]
    ours = os.nice(0)
    assert report["niceness"] == {"at_start": ours, "now": min(19, ours + 19)}
    others = json.loads((out / "reports" / "controller-1.json").read_text())["niceness"]
    assert others["at_start"] == min(19, ours + 19)
