"""The controller as Cortex-M4F firmware under QEMU (firmware/, smdob/firmware/): the
same bits as the host's float build of the core, and bad frames counted and answered.

Without the ARM toolchain and QEMU these tests skip, saying how to install them; with
SMDOB_REQUIRE_HOST_TOOLS=1 (as CI sets it) they fail instead."""

from __future__ import annotations

import pathlib
import shutil
import struct

import numpy as np
import pytest
from hosts import need

from smdob.firmware import frames
from smdob.firmware.build import INSTALL
from smdob.firmware.law import HostLaw, record_steps
from smdob.scenario import load
from smdob.sim.runner import simulate

TOOLS = ("arm-none-eabi-gcc", "arm-none-eabi-size", "qemu-system-arm")


def require_tools() -> None:
    missing = [t for t in TOOLS if shutil.which(t) is None]
    if missing:
        need(f"{', '.join(missing)} not installed: {INSTALL}")


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    require_tools()
    from smdob.firmware.build import build

    out = tmp_path_factory.mktemp("firmware")
    return {p: build(p, out) for p in ("float", "double")}


def test_the_firmwares_composition_of_the_core_is_the_controllers_step_bit_for_bit():
    # the double build of law_step's calls, on the inputs of a run, gives that run's commands
    sc = load("scenarios/paper.toml", ["duration_s=1.0"])
    tr = simulate(sc, 1)
    for i in range(sc.n):
        steps = record_steps(sc, tr, i, "double")
        host = HostLaw(steps.config)
        out = np.array([host.step(steps.payload(k)) for k in range(len(steps))])
        np.testing.assert_array_equal(out[:, 0], tr.vr[:, i])
        np.testing.assert_array_equal(out[:, 1], tr.sliding[:, i])
        np.testing.assert_array_equal(out[:, 2], tr.dh_hat[:, i])


def test_the_float_firmware_steps_bit_equal_to_the_hosts_float_build_for_every_protocol_and_scheme(images):
    from smdob.bench.firmware import PROTOCOLS, SCHEMES, step_costs

    costs = step_costs(images["float"], seconds=10.0)  # 10,000 steps each, at 1 kHz
    assert [(c.protocol, c.scheme) for c in costs] == [(p, s) for p in PROTOCOLS for s in SCHEMES]
    assert all(c.steps == 10_000 for c in costs)
    assert [c for c in costs if not c.equal] == []


def test_a_replay_that_differs_from_the_host_by_one_bit_is_caught(images):
    from smdob.firmware.board import Board, fnv1a_blocks
    from smdob.firmware.law import FirmwareLaw

    sc = load("scenarios/paper.toml", ["duration_s=0.5"])
    steps = record_steps(sc, simulate(sc, 1), 1, "float")
    host = HostLaw(steps.config)
    out = np.array([host.step(steps.payload(k)) for k in range(len(steps))])
    out.view(np.uint32)[300, 0, 0] ^= 1  # one ulp of one command, in the fourth block
    with Board(images["float"], count=False, records=steps.records.tobytes()) as board:
        FirmwareLaw(board, steps.config)
        got = board.replay(len(steps), steps.stride, 100)
    mine = fnv1a_blocks(out, 100)
    assert len(got.hashes) == len(mine) == 5
    assert [k for k in range(len(mine)) if mine[k] != got.hashes[k]] == [3]


@pytest.mark.parametrize("link", ["uart", "ethernet"])
def test_bad_frames_are_counted_and_answered_and_the_next_good_frame_is_served(images, link):
    from smdob.firmware.board import Board

    with Board(images["float"], count=False, link=link) as board:
        good = frames.frame(frames.HELLO, b"")
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        cases = [
            (bytes(bad_crc), 1),  # checksum
            (frames.SYNC + b"S" + struct.pack("<H", 60000), 2),  # too long
            (frames.frame(b"Z", b""), 3),  # unknown type
            (frames.frame(frames.CALIBRATE, b"\x01"), 4),  # wrong length
            (frames.frame(frames.STEP, bytes(8)), 5),  # a step before any configuration
            (frames.frame(frames.CONFIG, bytes([9, 1, 0, 0]) + bytes(200)), 6),  # no protocol 9
        ]
        for n, (data, code) in enumerate(cases, start=1):
            board.send(b"\x00\x13garbage" + data)  # bytes before a frame are skipped
            kind, payload = board.reply()
            assert kind == frames.ERROR and payload[0] == code, (code, kind, payload)
            assert struct.unpack_from("<I", payload, 2)[0] == n  # counted
            assert board.hello().bad == n  # and served the next frame
        info = board.hello()
        assert (info.real_size, info.bad) == (4, len(cases))


def test_answers_the_host_stopped_waiting_for_are_dropped_and_a_foreign_packet_skipped(images):
    """A step the board answers only after a long calibration loop sent before it outlasts the
    host's timeout (a TimeoutError); the next step's answer, after the calibration's, the late
    step's and a packet of another EtherType on the link, is that step's own (by the sequence
    number it carries back), equal to the host's float law stepped twice."""
    import socket

    from smdob.firmware.board import Board
    from smdob.firmware.law import FirmwareLaw

    sc = load("scenarios/paper.toml", ["duration_s=0.05"])
    steps = record_steps(sc, simulate(sc, 1), 1, "float")
    host = HostLaw(steps.config)
    with Board(images["float"], count=False, link="ethernet") as board:
        law = FirmwareLaw(board, steps.config)
        np.testing.assert_array_equal(law.step(steps.payload(0)), host.step(steps.payload(0)))
        board.send(frames.frame(frames.CALIBRATE, struct.pack("<I", 20_000_000)))  # 40 M instructions first
        board.sock.settimeout(0.002)
        with pytest.raises(TimeoutError):
            law.step(steps.payload(1))
        host.step(steps.payload(1))  # the board steps it after the loop: its answer is on the way
        board.sock.settimeout(10.0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
            other.sendto(bytes(12) + b"\x08\x00" + bytes(46), board.sock.getsockname())  # an IPv4 frame
        np.testing.assert_array_equal(law.step(steps.payload(2)), host.step(steps.payload(2)))
        assert law.late == 2  # the calibration's answer and step 1's
        assert board.hello().steps == 3


def test_the_double_firmware_runs_the_law_and_says_its_size(images):
    from smdob.firmware.board import Board
    from smdob.firmware.law import FirmwareLaw

    sc = load("scenarios/paper.toml", ["duration_s=0.05", "controller.protocol=none"])
    steps = record_steps(sc, simulate(sc, 1), 0, "double")
    host = HostLaw(steps.config)
    with Board(images["double"], count=False) as board:
        assert board.info.real_size == 8
        law = FirmwareLaw(board, steps.config)
        for k in range(len(steps)):  # no exp or log in this protocol: the same bits as the host's
            np.testing.assert_array_equal(law.step(steps.payload(k)), host.step(steps.payload(k)))


def test_firmware_build_and_report_from_the_command_line(images, tmp_path, capsys):
    import json

    from smdob.cli.entry import main

    assert main(["firmware", "report", "--precision", "float", "--seconds", "0.2", "--json", "--out",
                 str(tmp_path)]) == 0  # fmt: skip
    rep = json.loads(capsys.readouterr().out)
    assert rep["precision"] == "float" and len(rep["steps"]) == 9
    assert 0 < rep["flash_bytes"] <= 32 * 1024 and 0 < rep["ram_bytes"] <= 8 * 1024
    assert main(["firmware", "report", "--precision", "float", "--seconds", "500", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "--seconds 500" in err and "\n" not in err, err
    assert all(s["equal"] and s["mean"] > 0 for s in rep["steps"])


def test_a_lockstep_run_with_follower_2_on_the_firmware_steps_it_as_the_hosts_float_build_would(images, tmp_path):
    """The bridge hands the board the samples of each tick as a controller would use them:
    follower 2's recorded commands are the host's float law on that run's own samples, and
    every other follower's are the double law's; the board refused no frame."""
    import json
    import subprocess
    import sys
    import types

    root = pathlib.Path(__file__).resolve().parent.parent
    out = tmp_path / "pil"
    argv = [sys.executable, "-m", "smdob.cli", "run", str(root / "scenarios" / "paper.toml"), "--lockstep",
            "--pil", "2", "--duration", "0.3", "--no-figures", "--out", str(out)]  # fmt: skip
    r = subprocess.run(argv, cwd=root, capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stdout + r.stderr
    sc = load(out / "scenario.json")
    net = np.load(out / "trajectories.npz")
    tr = types.SimpleNamespace(**{k: net[k] for k in ("x", "v", "x0", "v0", "vr", "w")})
    for i, precision in ((0, "double"), (1, "float"), (2, "double"), (3, "double")):
        steps = record_steps(sc, tr, i, precision)
        host = HostLaw(steps.config)
        mine = np.array([host.step(steps.payload(k)) for k in range(len(steps))])
        np.testing.assert_array_equal(mine[:, 0].astype(np.float64), net["vr"][:, i], err_msg=f"follower {i + 1}")
    pil = json.loads((out / "reports" / "controller-2.json").read_text())["steps"]["2"]["pil"]
    # one step for each state the plant published, ticks 0 to 300 (the last command goes unused)
    assert pil["frames_refused"] == 0 and pil["steps"] == net["x"].shape[0] == 301


def test_a_lockstep_run_in_float_with_follower_2_on_the_firmware_is_smdob_sim_in_float_bit_for_bit(images, tmp_path):
    """With controller.precision = "float" every follower steps the float law, follower 2 on
    the board and the others on the host's float build: the run is the in-process float run,
    every recorded array bit for bit (the issue asks 1e-6). With four followers a process the
    board's follower gets a process of its own, the others stay packed around it."""
    import json
    import subprocess
    import sys

    root = pathlib.Path(__file__).resolve().parent.parent
    out = tmp_path / "pil-float"
    argv = [sys.executable, "-m", "smdob.cli", "run", str(root / "scenarios" / "paper.toml"), "--lockstep",
            "--pil", "2", "--duration", "0.3", "--set", "controller.precision=float", "--no-figures",
            "--agents-per-process", "4", "--out", str(out)]  # fmt: skip
    r = subprocess.run(argv, cwd=root, capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stdout + r.stderr
    procs = json.loads((out / "run.json").read_text())["processes"]
    controllers = {name: p["agents"] for name, p in procs.items() if p["role"] == "controller"}
    assert controllers == {"controller-1": [1], "controller-2": [2], "controller-3-4": [3, 4]}
    assert "pil" in procs["controller-2"]
    sc = load(out / "scenario.json")
    assert sc.protocol.precision == "float"
    ours, net = simulate(sc), np.load(out / "trajectories.npz")
    for name in ("x", "v", "x0", "v0", "vr", "u", "sliding", "dh_hat", "w"):
        assert np.array_equal(net[name], getattr(ours, name)), name
    assert not np.array_equal(net["vr"], simulate(load(root / "scenarios" / "paper.toml", ["duration_s=0.3"])).vr)


@pytest.mark.parametrize(
    "extra, says",
    [
        (["--pil", "5"], "--pil 5: a follower from 1 to 4"),
        (["--pil", "2", "--external", "2"], "not --external"),
        (["--pil", "2", "--agents-per-process", "2", "--wire", "blocks"], "not --wire blocks"),
        (["--pil", "2", "--fault", "kill:controller-2@1"], "a fault cannot restart it"),
        (["--pil", "2", "--set", "graph.generate.agents=20", "--set", "graph.generate.neighbours=10"], "neighbours"),
    ],
)
def test_a_run_the_board_cannot_join_is_one_line_and_status_2_before_anything_is_written(tmp_path, capsys, extra, says):
    """No emulator is needed to refuse: the checks come before the board's probe and before the
    run's folder exists."""
    from smdob.cli.entry import main

    scenario = "scenarios/ring1000.toml" if "graph.generate.agents=20" in extra else "scenarios/paper.toml"
    out = tmp_path / "run"
    assert main(["run", scenario, "--duration", "0.1", "--no-figures", "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert says in err and "\n" not in err and "Traceback" not in err, err
    assert not out.exists()
