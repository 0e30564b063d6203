"""Issue 14: a restarted controller resumes its step objects (bridged across the gap),
refuses snapshots that are not its own, and can run its kernels without numba."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controller import StateError, make_protocol
from smdob.follower import Follower
from smdob.nodes.pack import Pack
from smdob.nodes.snapshots import (
    SnapshotError,
    controller_snapshot,
    load_controller_snapshot,
    scenario_digest,
)
from smdob.scenario import load
from smdob.sim.restart import recovery, recovery_of, simulate_restart

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"


def _stepped_protocol(sc, steps: int, seed: int):
    """A one-follower Theorem 11 protocol stepped on a smooth random trajectory; returns it
    and the last measurement it stepped on."""
    rng = np.random.default_rng(seed)
    shape = (1, sc.m)
    proto = make_protocol(sc.protocol, lambda x, v: np.zeros(shape), shape)
    a, w = rng.uniform(0.5, 2.0), rng.uniform(0.5, 3.0)
    x = np.zeros(shape)
    for k in range(steps):
        t = k / sc.rate_hz
        x = np.full(shape, a * np.sin(w * t))
        v = np.full(shape, a * w * np.cos(w * t))
        proto.step(x, v, 0.3 * x, 0.3 * v, np.zeros(shape))
    return proto, x, v


@pytest.mark.parametrize("scheme", ["euler", "implicit"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_bridge_carries_the_unmatched_estimate_across_a_jump_in_the_measurement(scheme, seed):
    """Restored and bridged, the first step on a measurement 0.7 away gives the unmatched
    estimate (eq. 26) the snapshot would have given on its own last sample: the observers'
    input sx is carried, not the jump.  Restored without the bridge, or started from
    scratch, it is not."""
    sc = load(PAPER, [f"controller.scheme={scheme}"])
    proto, x, v = _stepped_protocol(sc, 400, seed)
    snap, sliding = proto.snapshot(), proto.sliding.copy()
    shape = x.shape

    def fresh():
        return make_protocol(sc.protocol, lambda x, v: np.zeros(shape), shape)

    stale = fresh()  # what the snapshot gives on its own last sample again
    stale.restore(snap)
    stale.step(x, v, 0.3 * x, 0.3 * v, np.zeros(shape))
    bridged, plain, scratch = fresh(), fresh(), fresh()
    bridged.restore(snap)
    bridged.bridge(x, sliding)
    plain.restore(snap)
    jump = x + 0.7
    for p in (bridged, plain, scratch):
        p.step(jump, v, 0.3 * jump, 0.3 * v, np.zeros(shape))
    np.testing.assert_allclose(bridged.dh_hat, stale.dh_hat, rtol=0, atol=1e-12)
    assert abs(plain.dh_hat - stale.dh_hat).max() > 0.05
    assert abs(scratch.dh_hat).max() == 0.0 and abs(stale.dh_hat).max() > 1e-3


def test_a_bridged_restart_knocks_its_follower_out_less_than_one_from_scratch():
    """Virtual time, saturation on, 1 kHz: controller 2 down for 0.2 s (for 0.1 s, the
    watchdog's 50 ms hold leaves both back in their band at once).  Measured: peak 0.152
    against 0.350, back in its band at once against after 2.46 s."""
    sc = load(PAPER, ["duration_s=6", "controller.rate_hz=1000"])
    bridged = recovery(simulate_restart(sc, 2, 3.0, 3.2, "snapshot", bridge="anchor"))
    scratch = recovery(simulate_restart(sc, 2, 3.0, 3.2, "scratch"))
    assert bridged["peak"] <= 0.75 * scratch["peak"], (bridged, scratch)
    assert bridged["recovered"]
    assert scratch["back_in_band_s"] is None or bridged["back_in_band_s"] < scratch["back_in_band_s"]


def test_a_restart_that_catches_up_its_gap_recovers_sooner_than_one_that_anchors():
    """Virtual time, saturation on, 1 kHz: controller 2 down for 0.4 s from 3.05 s (about
    an exec'd restart's gap), resumed from the snapshot of 3.0 s.  Stepping the periods since
    the snapshot on the samples between (``controller.bridge = "catch_up"``) turns the
    follower round sooner than re-anchoring (``"anchor"``).  Measured: peak 0.397 against
    0.572, back in its band after 2.92 s against 3.76 s."""
    sc = load(PAPER, ["duration_s=8", "controller.rate_hz=1000"])
    caught = recovery(simulate_restart(sc, 2, 3.05, 3.45, "snapshot", bridge="catch_up"))
    anchored = recovery(simulate_restart(sc, 2, 3.05, 3.45, "snapshot", bridge="anchor"))
    assert caught["peak"] <= 0.8 * anchored["peak"], (caught, anchored)
    assert caught["recovered"] and not anchored["recovered"], (caught, anchored)
    default = recovery(simulate_restart(sc, 2, 3.05, 3.45, "snapshot"))  # the scenario's: catch_up
    assert default == caught


def test_the_virtual_plant_holds_a_dead_controllers_last_command_for_its_watchdog_timeout():
    """As the plant process does: the last command for ``plant.command_timeout_s`` after
    the kill (10 periods at 200 Hz), then the safe command until the restart."""
    sc = load(PAPER, ["duration_s=2", "controller.rate_hz=200", "plant.safe_command=0.25"])
    c = simulate_restart(sc, 2, 1.0, 1.5, "snapshot")["command"][:, 0]
    kill, back = 200, 300
    assert c[kill - 1] != 0.25
    np.testing.assert_array_equal(c[kill : kill + 10], c[kill - 1])
    np.testing.assert_array_equal(c[kill + 10 : back], 0.25)
    assert c[back] != 0.25  # commanded again


def test_without_a_fault_the_restart_simulator_is_the_in_process_run():
    """restart_from="none" steps every follower every tick: its error is smdob sim's (the
    straightforward engine, to the rounding of a batch split in two)."""
    from smdob.sim.runner import simulate

    sc = load(PAPER, ["duration_s=2", "controller.rate_hz=200"])
    r = simulate_restart(sc, 2, 1.0, 1.0, "none")
    tr = simulate(sc)
    want = np.abs(tr.x[:-1, 1] - tr.x0[:-1]).max(axis=-1)
    np.testing.assert_allclose(r["error"], want, rtol=0, atol=1e-9)


def test_an_outage_loses_only_the_commands():
    """restart_from="outage": the controller kept running and only its commands were lost.
    Empty, it is the run without a fault, to the bit; while it lasts the plant holds the last
    command and then applies the safe one, as for a kill, so follower 2 moves as it does
    under a kill; nothing is restored after it (no snapshot matters), and the commands that
    resume are a running controller's, not those of one resumed from its snapshot."""
    sc = load(PAPER, ["duration_s=2", "controller.rate_hz=200", "plant.safe_command=0.25"])
    none = simulate_restart(sc, 2, 1.0, 1.0, "none")
    empty = simulate_restart(sc, 2, 1.0, 1.0, "outage")
    np.testing.assert_array_equal(empty["error"], none["error"])
    out = simulate_restart(sc, 2, 1.0, 1.5, "outage")
    resumed = simulate_restart(sc, 2, 1.0, 1.5, "snapshot")
    c = out["command"][:, 0]
    np.testing.assert_array_equal(c[200:210], c[199])
    np.testing.assert_array_equal(c[210:300], 0.25)
    np.testing.assert_array_equal(c[:300], resumed["command"][:300, 0])  # follower 2's commands,
    np.testing.assert_array_equal(out["error"][:301], resumed["error"][:301])  # so its motion, alike
    assert c[300] != resumed["command"][300, 0]
    other = simulate_restart(sc, 2, 1.0, 1.5, "outage", snapshot_every_s=0.37)
    np.testing.assert_array_equal(other["error"], out["error"])
    assert not np.array_equal(simulate_restart(sc, 2, 1.0, 1.5, "snapshot", snapshot_every_s=0.37)["error"],
                              resumed["error"])  # fmt: skip
    with pytest.raises(ValueError, match="displace"):
        simulate_restart(sc, 2, 1.0, 1.5, "outage", displace=1.0)


def test_a_caught_up_restart_recovers_as_a_controller_that_never_stopped():
    """Virtual time, saturation on, 1 kHz: killed at 3.0 s, commanded again at 3.35 s (an
    exec'd restart's gap).  The catch-up recovers as the controller that kept running while
    only its commands were lost does, what a bridge across the gap aims at (measured: back
    in the band 2.09 s after the commands resume, against 2.24 s; peaks 0.60x both); the
    re-anchoring does not (3.14 s, 0.87x)."""
    sc = load(PAPER, ["duration_s=10", "controller.rate_hz=1000"])
    aim = recovery(simulate_restart(sc, 2, 3.0, 3.35, "outage"))
    caught = recovery(simulate_restart(sc, 2, 3.0, 3.35, "snapshot", bridge="catch_up"))
    anchored = recovery(simulate_restart(sc, 2, 3.0, 3.35, "snapshot", bridge="anchor"))
    assert abs(caught["back_in_band_s"] - aim["back_in_band_s"]) <= 0.2, (caught, aim)
    assert abs(caught["peak"] - aim["peak"]) <= 0.02 * aim["peak"], (caught, aim)
    assert anchored["back_in_band_s"] > aim["back_in_band_s"] + 0.5, (anchored, aim)


def _error(t, *pieces):
    """A follower's error: 0.1 before the kill at 3 s, then ``pieces`` of ``(from, to, value)``
    over 0.05 elsewhere."""
    e = np.where(t < 3.0, 0.1, 0.05)
    for lo, hi, value in pieces:
        e[(t >= lo) & (t < hi)] = value
    return e


def test_recovery_tells_the_restarts_bump_from_a_later_excursion():
    """Killed at 3 s, restarted at 3.1 s, the band is the largest error of the second before
    the kill (0.1).  Back from its bump at 3.5 s and out again at 7-7.1 s: back in the band
    4.0 s after the restart (not within 3 s), first back after 0.4 s.  A bump that never
    comes back has neither; one within the band, a first return of 0."""
    t = np.round(np.arange(0, 10, 0.01), 2)
    turn = recovery_of(t, _error(t, (3.0, 3.5, 0.3), (7.0, 7.1, 0.2)), 3.0, 3.1)
    assert (turn["band"], turn["peak"]) == (0.1, 0.3)
    assert turn["back_in_band_s"] == pytest.approx(4.0) and not turn["recovered"]
    assert turn["first_back_s"] == pytest.approx(0.4)
    slow = recovery_of(t, _error(t, (3.0, 6.5, 0.3)), 3.0, 3.1)
    assert slow["first_back_s"] == pytest.approx(3.4) == slow["back_in_band_s"]
    stuck = recovery_of(t, _error(t, (3.0, 10.0, 0.3)), 3.0, 3.1)
    assert stuck["first_back_s"] is None and stuck["back_in_band_s"] is None
    calm = recovery_of(t, _error(t, (7.0, 7.1, 0.2)), 3.0, 3.1)
    assert calm["first_back_s"] == 0.0 and calm["back_in_band_s"] == pytest.approx(4.0)
    later = recovery_of(t, _error(t, (3.0, 3.5, 0.2), (7.0, 7.1, 0.5)), 3.0, 3.1)  # larger, past the 3 s
    assert later["first_back_s"] == pytest.approx(0.4) and later["peak"] == 0.5
    before = recovery_of(t, _error(t, (3.0, 3.05, 0.3)), 3.0, 3.1)  # back before the restart
    assert before["first_back_s"] == before["back_in_band_s"] == 0.0


def test_recovery_counts_an_unrecorded_error_as_within_the_band_and_never_raises():
    """NaN rows (nobody recorded them): within the band for both figures, so the first
    return is never after the lasting one; a window with no finite error has none."""
    t = np.round(np.arange(0, 10, 0.01), 2)
    e = _error(t, (3.0, 3.5, 0.3))
    e[(t >= 3.3) & (t < 3.4)] = np.nan
    gap = recovery_of(t, e, 3.0, 3.1)
    assert gap["first_back_s"] == pytest.approx(0.2) == gap["back_in_band_s"] - 0.2
    e[t >= 3.1] = np.nan
    blank = recovery_of(t, e, 3.0, 3.1)
    assert blank["first_back_s"] is None and blank["back_in_band_s"] == 0.0


def _pack(sc, run="r-1", agents=(1,)):
    return Pack(sc, [Follower(sc, run, i, 10) for i in agents], local=True)


def test_a_pack_resumed_from_another_packs_state_has_its_observers_bridged():
    sc = load(PAPER, [])
    a = _pack(sc)
    a.x[:] = 0.4
    a.proto.zx[:] = 0.5
    a.proto.observer_x.eso.s_hat[:] = 0.05
    a.proto.observer_x.eso.a_hat[:] = -0.3
    state = a.state()
    b = _pack(sc)
    b.resume(state)
    assert b.has_stepped and all(f.has_stepped for f in b.followers)
    for name in ("s_hat", "a_hat"):
        np.testing.assert_array_equal(getattr(b.proto.observer_x.eso, name), getattr(a.proto.observer_x.eso, name))
    np.testing.assert_allclose(b.proto.zx, 0.5 - 0.4)  # sx, to which the next step adds the new x
    np.testing.assert_array_equal(b.lve.w, a.lve.w)


def test_a_pack_refuses_a_state_of_another_shape_and_stays_as_it_was():
    sc = load(PAPER, [])
    two = _pack(sc, agents=(0, 1)).state()
    one = _pack(sc)
    before = one.state()
    with pytest.raises(StateError):
        one.resume(two)
    assert not one.has_stepped
    for name in ("x", "sliding"):
        np.testing.assert_array_equal(one.state()[name], before[name])
    np.testing.assert_array_equal(one.lve.w, before["lve"]["w"])


@pytest.mark.parametrize(
    ("run", "agents", "digest", "says"),
    [
        ("other-run", [2], None, "run 'other-run'"),
        ("r-1", [3], None, "followers [3]"),
        ("r-1", [2], "0123456789abcdef", "scenario '0123456789abcdef'"),
    ],
)
def test_a_snapshot_of_another_run_follower_or_scenario_is_refused_in_one_line(tmp_path, run, agents, digest, says):
    sc = load(PAPER, [])
    mine = scenario_digest(sc.raw)
    path = tmp_path / "snap.bin"
    path.write_bytes(controller_snapshot(run, agents, digest or mine, 10, _pack(sc, agents=(1,)).state()))
    with pytest.raises(SnapshotError) as exc:
        load_controller_snapshot(path, "r-1", [2], mine)
    assert says in str(exc.value) and "\n" not in str(exc.value)
    assert load_controller_snapshot(path, run, agents, digest or mine)["tick"] == 10


def test_the_scenario_digest_is_sha256_of_its_sorted_compact_table():
    """The digest a snapshot carries, as ``hashlib`` computes it: the interpreter's own sha256
    that ``scenario_digest`` takes (without OpenSSL) gives what snapshots written before got."""
    import hashlib

    raw = {"name": "p", "graph": {"pinning": [0.3, 0.0]}, "duration_s": 2}
    text = b'{"duration_s":2,"graph":{"pinning":[0.3,0.0]},"name":"p"}'
    assert scenario_digest(raw) == hashlib.sha256(text).hexdigest()[:16]
    assert scenario_digest(load(PAPER, []).raw) != scenario_digest(load(PAPER, ["duration_s=2"]).raw)


@pytest.mark.parametrize("data", [b"", b"\x00garbage", b"\x81\xa6format\xa3abc"])
def test_something_else_is_not_a_controller_snapshot(tmp_path, data):
    path = tmp_path / "snap.bin"
    path.write_bytes(data)
    with pytest.raises(SnapshotError, match="not a controller snapshot"):
        load_controller_snapshot(path, "r-1", [2], "x")


def test_a_controller_given_a_foreign_snapshot_exits_2_with_one_line_before_joining(tmp_path):
    sc = load(PAPER, [])
    path = tmp_path / "snap.bin"
    path.write_bytes(controller_snapshot("another-run", [2], scenario_digest(sc.raw), 10, _pack(sc).state()))
    r = subprocess.run(
        [sys.executable, "-m", "smdob.cli", "controller", str(PAPER), "--agent", "2", "--run", "this-run",
         "--resume", str(path), "--expect", "plant", "--ready-timeout", "30"],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "refused" in lines[0] and "another-run" in lines[0], r.stderr


def test_the_restart_bench_gives_each_start_phase_its_own_length():
    from smdob.bench.restart import phase_medians

    marks = [
        {"imports": 0.4, "session": 0.5, "first_command": 0.6},
        {"imports": 0.6, "session": 0.9, "first_command": 1.0},
        {"imports": 0.5, "session": 0.6},  # a start that stopped at its handshake
    ]
    said = phase_medians(marks)
    assert said == "imports 0.500 (0.600), session 0.100 (0.300), first command 0.100 (0.100)", said


def test_the_restart_bench_prints_its_virtual_tables_without_real_runs(capsys):
    """``smdob bench --restart --runs 0`` at 100 Hz: the gap table with each policy, the
    outage among them, and the basin with the three restarts (an outage has no restart to
    displace the follower at)."""
    from smdob.bench.restart import BASIN_POLICIES, DISPLACEMENTS, GAP_POLICIES, GAPS, run_restart_bench

    assert run_restart_bench(PAPER, rate=100.0, runs=0, seconds=5.0) == 0
    out = capsys.readouterr().out
    assert out.count(" s from outage  : peak") == len(GAPS)
    assert sum(out.count(f" s from {name:8s}: peak") for name in ("snapshot", "anchored", "scratch")) == 3 * len(GAPS)
    assert out.count("  displaced ") == len(DISPLACEMENTS) * len(BASIN_POLICIES)
    assert len(GAP_POLICIES) == len(BASIN_POLICIES) + 1 and "real processes" not in out


def test_a_restarted_process_steps_down_every_thread_once():
    """A restarted controller starts ahead of the run's processes and steps down at its first
    command (``StartClock.started``).  Linux keeps a niceness per thread: the step must reach
    the threads started before it (zenoh's).  In a child, so that pytest keeps its priority."""
    code = (
        "import json, os, threading\n"
        "from transport.usage import StartClock\n"
        "clock = StartClock(3)\n"
        "go = threading.Event(); t = threading.Thread(target=go.wait); t.start()\n"
        "tids = [int(x) for x in os.listdir('/proc/self/task')]\n"
        "nice = lambda: [os.getpriority(os.PRIO_PROCESS, x) for x in tids]\n"
        "before = nice(); clock.started(); clock.started(); after = nice(); go.set()\n"
        "print(json.dumps([before, after, clock.niceness()]))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0, r.stderr
    before, after, said = json.loads(r.stdout)
    assert len(before) >= 2 and len(set(before)) == 1, before  # the main thread and the one started
    assert after == [min(19, n + 3) for n in before]
    assert said == {"at_start": before[0], "now": after[0]}


def test_a_run_that_did_not_start_is_a_counted_miss_and_the_bench_goes_on(monkeypatch, capsys):
    """``smdob bench --restart``: a run whose plant never got going (its report has no
    fallback count) is one FAILED line and a miss in its kind's count, not a traceback that
    loses the runs measured so far."""
    from smdob.bench import restart as bench

    good = {"with": "none", "fallback": 5, "peak": 0.1, "pre_max": 0.5, "band": 0.2, "back_in_band_s": 0.0,
            "recovered": True, "first_back_s": 0.0, "late_s": 0.0}  # fmt: skip

    def run(scenario, rate, seconds, out, faults, mode):
        if mode == "exec":
            raise RuntimeError("the plant's start failed (handshake timed out; it saw nobody), status 1")
        return dict(good)

    monkeypatch.setattr(bench, "_run", run)
    rows = bench.real_runs(PAPER, 1000.0, 2, 10.0, modes=("exec", "none"))
    for mode in ("exec", "none"):
        bench._summary(mode, [r for r in rows if r["with"] == mode], 1000.0)
    out = capsys.readouterr().out
    assert out.count("FAILED: the plant's start failed") == 2
    assert "restarted with exec: targets met (fallback <= 600, peak <= 1.5x, back within 3 s): 0 of 2" in out
    assert "2 of them did not run (counted as misses)" in out
    assert "no fault (the control): targets met (fallback <= 600, peak <= 1.5x, back within 3 s): 2 of 2" in out
