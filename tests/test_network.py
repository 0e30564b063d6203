"""The networked system with real processes over zenoh on loopback (issue 3).

Each test launches ``smdob run`` as a subprocess (never a fork: zenoh sessions are not
fork-safe) and reads what it leaves: run.json, the processes' reports, summary.json
and the trajectories.  Waits are on files and exit statuses, bounded by timeouts.
"""

from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from gauge import HostGauge
from hosts import certificates

from smdob.nodes.launcher import RUN_NICE
from smdob.nodes.pack import in_process
from smdob.results.metrics import summarize
from smdob.scenario import CATCH_UP_S, build, load
from smdob.sim.runner import simulate
from transport.session import _ephemeral_low, free_port

pytestmark = pytest.mark.realtime  # run alone (pyproject.toml markers)

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
HARDWARE = ROOT / "scenarios" / "hardware.toml"
# The real-process tests whose subject is not the rate run at RT_HZ.  On a 2-core host the
# six processes (plant, four controllers, recorder) hold 200 Hz with margin (0.0-0.1 % of
# deadlines missed, 1.45 cores), 250 Hz barely (0.5-1.3 %), 500 Hz and 1 kHz not (17-23 %
# and 60-66 %, CPU saturated; the zenoh traffic alone takes 1.8 cores at 1 kHz): measured
# with ``smdob run --set controller.rate_hz=R`` and ``smdob bench --network``.  At 1 kHz
# their tracking would depend on the machine's load; a shared host can be slow enough for
# even 200 Hz to miss, and the tracking checks then skip, naming the misses.  Not 100 Hz
# either: there a refused 1e9 command holds the safe command for a whole 10 ms period, long
# enough for the run under malformed messages to leave the saturated basin with real time held.
RT_HZ = 200
RT = ["--set", f"controller.rate_hz={RT_HZ}"]


def _smdob(*args, timeout=180):
    return subprocess.run(
        [sys.executable, "-m", "smdob.cli", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )


def _started_as_it_should(report: dict) -> None:
    """A restarted controller's report: the law in the C core, with no numba loaded."""
    assert report["numba_loaded"] is False, report["numba_loaded"]


def _why(out) -> dict:
    """What a failed tracking check needs to be understood: each follower's tail RMS, what
    the plant held and missed, and each controller's steps, misses and start (from exec)."""
    out = pathlib.Path(out)
    summary = json.loads((out / "summary.json").read_text())
    why = {"tail_rms": [f["tracking_rms_tail"] for f in summary["followers"]]}  # None: diverged
    for rep in sorted((out / "reports").glob("*.json")):
        r = json.loads(rep.read_text())
        t = r.get("timing", {})
        row = {"missed": t.get("deadline_miss_fraction"), "wall_s": t.get("wall_s")}
        for key in ("fallback_ticks", "resumed_from_tick", "start_s", "steps", "plant_outages"):
            if key in r:
                row[key] = r[key]
        why[rep.stem] = row
    return why


def _tracks(summary: dict, bound: float, out, gauge: HostGauge) -> None:
    """The run stayed stable, held real time and tracked within ``bound`` (tail RMS).
    Where real time did not hold (a process over 5 % misses), the comparison says nothing
    about the code: under saturation a follower starved of its commands for a second can
    leave Theorem 11's basin (docs/results.md, section 5).  The test is skipped then if the
    host's gauge, measured beside the run, says other work or a stall took the host, naming
    both; on a free host a run that misses its deadlines is the project's failure."""
    if summary.get("real_time_ok") is False:
        _not_in_real_time(summary, gauge)
    assert summary["stable"], _why(out)
    assert summary["tracking_rms_tail"] <= bound, (summary["tracking_rms_tail"], bound, _why(out))


def _not_in_real_time(summary: dict, gauge: HostGauge) -> None:
    """A run whose processes missed their deadlines: skipped on a busy host, else failed."""
    misses = {k: v.get("deadline_miss_fraction") for k, v in summary["timing"]["processes"].items()}
    worst = f"{summary['timing']['worst_process']} missed {100 * summary['timing']['worst_miss_fraction']:.1f} %"
    gauge.did_not_hold(f"real time did not hold ({worst})", f"; misses {misses}")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is not alive either
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _expected_subscriptions(run: str, i: int, adjacency, pinning) -> set[str]:
    """Follower i's graph row, written out from the paper's matrices (1-based keys)."""
    p = f"smdob/{run}"
    keys = {f"{p}/agent/{i + 1}/state"}
    keys |= {f"{p}/agent/{j + 1}/state" for j in range(len(adjacency)) if adjacency[i][j] > 0}
    if pinning[i] > 0:
        keys.add(f"{p}/leader/state")
    keys |= {f"{p}/agent/{j + 1}/leader_estimate" for j in range(len(adjacency)) if adjacency[i][j] > 0}
    return keys


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("lockstep")
    r = _smdob("run", str(PAPER), "--lockstep", "--duration", "1", "--out", str(out), "--no-figures")
    assert r.returncode == 0, r.stdout + r.stderr
    return out


def test_lockstep_over_zenoh_reproduces_smdob_sim_exactly(lockstep_run):
    sc = load(lockstep_run / "scenario.json")
    ours = simulate(sc)
    net = np.load(lockstep_run / "trajectories.npz")
    for name in ("x", "v", "x0", "v0", "vr", "u", "sliding", "dh_hat", "w"):
        assert np.array_equal(net[name], getattr(ours, name)), name


@pytest.mark.parametrize("per_process", ["1", "2"])
def test_lockstep_over_zenoh_with_the_float_core_reproduces_smdob_sim_with_it_exactly(per_process, tmp_path):
    """controller.precision = "float": every controller process steps the law on the float
    build, the samples rounded to float32 as they enter (one follower a process, and two
    packed), and computes what the in-process batch computes on it, bit for bit."""
    out = tmp_path / "float"
    r = _smdob(
        "run", str(PAPER), "--lockstep", "--duration", "1", "--agents-per-process", per_process,
        "--set", "controller.precision=float", "--out", str(out), "--no-figures",
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    sc = load(out / "scenario.json")
    assert sc.protocol.precision == "float"
    ours, double = simulate(sc), simulate(load(PAPER, ["duration_s=1"]))
    net = np.load(out / "trajectories.npz")
    for name in ("x", "v", "x0", "v0", "vr", "u", "sliding", "dh_hat", "w"):
        assert np.array_equal(net[name], getattr(ours, name)), name
    assert not np.array_equal(net["vr"], double.vr)  # the float build was on in the processes
    assert np.all(net["vr"] == net["vr"].astype(np.float32))  # and its commands are float32 values


@pytest.mark.parametrize("per_process", ["1", "2"])
def test_lockstep_over_zenoh_with_the_hardware_model_reproduces_smdob_sim_exactly(per_process, tmp_path):
    """The plant process reads the sensors and drives the actuators as the in-process plant
    does, with the same draws: noise, counts, a delayed reading, lagging drives; with one
    follower a controller process and with two."""
    out = tmp_path / "hardware"
    r = _smdob(
        "run", str(HARDWARE), "--lockstep", "--duration", "1", "--agents-per-process", per_process,
        "--out", str(out), "--no-figures",
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    sc = load(out / "scenario.json")
    assert sc.plant.sensors is not None and sc.plant.actuators is not None
    # lockstep steps on the plant's ticks: the scenario's [clocks] does not apply, and it says so
    assert sc.clocks is not None and "clocks: not applied in lockstep" in r.stderr
    assert json.loads((out / "summary.json").read_text())["clocks"] is None
    ours = simulate(build({k: v for k, v in sc.raw.items() if k != "clocks"}))
    ideal = simulate(load(PAPER, ["duration_s=1"]))
    net = np.load(out / "trajectories.npz")
    for name in ("x", "v", "x0", "v0", "vr", "u", "sliding", "dh_hat", "w"):
        assert np.array_equal(net[name], getattr(ours, name)), name
    assert not np.array_equal(net["vr"], ideal.vr)  # the model was on in the processes


def test_each_controllers_clock_drifts_its_sampling_as_in_virtual_time(tmp_path):
    """[clocks] in the processes: over 3 s at 100 Hz, clocks 20000 ppm slow and fast drift
    their controllers' sampling by 6 periods against the plant's ticks, one 10000 ppm slow by
    3, an ideal one not at all; each report says so, as the virtual run of the same scenario
    does (docs/results.md has the 60 s, 50 ppm figure at 1 kHz).  100 Hz: six processes on
    two shared cores keep its deadlines more often than 200 Hz's."""
    ppm, rate = [20000.0, -20000.0, 0.0, 10000.0], 100
    out = tmp_path / "clocks"
    clocks = ["--set", f"clocks.ppm={ppm}", "--set", "clocks.jitter_s=5e-4", "--set", "clocks.seed=3"]
    r = _smdob("run", str(PAPER), "--duration", "3", "--set", f"controller.rate_hz={rate}", *clocks, "--out", str(out),
               "--no-figures")  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stable"], _why(out)
    if summary["real_time_ok"] is False:
        misses = {k: v.get("deadline_miss_fraction") for k, v in summary["timing"]["processes"].items()}
        pytest.skip(f"real time did not hold on this host this time: {misses}")
    virtual = simulate(load(out / "scenario.json")).clocks
    period = 1 / rate
    for i in range(1, 5):
        real, want = summary["clocks"][str(i)], virtual[str(i)]
        report = json.loads((out / "reports" / f"controller-{i}.json").read_text())["clock"]
        assert report == real and real["ppm"] == ppm[i - 1]
        assert abs(want["drift_s"] - want["model_drift_s"]) < 0.05 * period  # the jitter's part
        assert abs(real["drift_s"] - want["drift_s"]) < 0.5 * period, (i, real, want)
        assert abs(real["missing_periods"] - want["missing_periods"]) <= 1, (i, real, want)
        assert abs(real["own_ticks"] - want["own_ticks"]) <= 2, (i, real, want)
        assert real["instants"] >= 0.95 * real["own_ticks"], (i, real)  # its loop held its deadlines
    assert virtual["1"]["missing_periods"] >= 5 and virtual["2"]["missing_periods"] <= -5
    assert virtual["3"]["missing_periods"] == 0 and virtual["4"]["missing_periods"] >= 2


def test_a_run_writes_recording_mcap_with_every_key_and_the_recorded_counts(lockstep_run):
    """Issue 13: ``recording.mcap`` read back with the mcap reader: every key of the run is a
    channel with a JSON schema, and each holds one message per row the recorder received
    (counted here from ``recording.msgpack``, decoded independently); ``smdob replay`` of the
    MCAP gives the run's own trajectories."""
    from mcap.reader import make_reader

    from transport import keys as k
    from transport.messages import decode
    from transport.recording import read_recording

    info = json.loads((lockstep_run / "run.json").read_text())
    run, sc = info["run"], load(lockstep_run / "scenario.json")
    rows: dict[str, int] = {}
    for key, _arrival, payload in read_recording(lockstep_run / "recording.msgpack"):
        kind, agent = k.parse(key)
        msg = decode(payload, kind=kind, agent=agent)
        n_rows = len(msg.arrays["ticks"])
        if kind == "plant":
            for name in [k.leader(run), k.plant_telemetry(run), *(k.state(run, a) for a in range(1, sc.n + 1))]:
                rows[name] = rows.get(name, 0) + n_rows
        else:
            for name in (k.cmd(run, agent), k.telemetry(run, agent), k.leader_estimate(run, agent)):
                rows[name] = rows.get(name, 0) + n_rows
    with open(lockstep_run / "recording.mcap", "rb") as fh:
        summary = make_reader(fh).get_summary()
    counts = summary.statistics.channel_message_counts
    table = {ch.topic: counts.get(cid, 0) for cid, ch in summary.channels.items()}
    assert table == rows and len(table) == 2 + 4 * sc.n
    for ch in summary.channels.values():
        assert ch.message_encoding == "json" and summary.schemas[ch.schema_id].encoding == "jsonschema", ch.topic
    assert table[k.state(run, 1)] == sc.ticks + 1 and table[k.cmd(run, 3)] == sc.ticks  # lockstep: every tick once
    r = _smdob("replay", str(lockstep_run / "recording.mcap"), "--out", str(lockstep_run / "replay"), "--no-figures")
    assert r.returncode == 0, r.stdout + r.stderr
    net, back = np.load(lockstep_run / "trajectories.npz"), np.load(lockstep_run / "replay" / "trajectories.npz")
    for name in ("x", "v", "x0", "v0", "vr", "u", "sliding", "dh_hat", "w"):
        assert np.array_equal(back[name], net[name], equal_nan=True), name


def test_each_controller_subscribes_to_exactly_its_graph_row(lockstep_run):
    info = json.loads((lockstep_run / "run.json").read_text())
    run = info["run"]
    adjacency = [[0, 0.2, 0, 0.3], [0.2, 0, 0.3, 0], [0, 0.2, 0, 0.3], [0.3, 0, 0.2, 0]]  # eq. (37)
    pinning = [0.3, 0, 0, 0.3]
    controllers = {n: p for n, p in info["processes"].items() if p["role"] == "controller"}
    assert sorted(controllers) == ["controller-1", "controller-2", "controller-3", "controller-4"]
    for name, spec in controllers.items():
        (agent,) = spec["agents"]
        expected = _expected_subscriptions(run, agent - 1, adjacency, pinning)
        assert set(spec["subscribed"][str(agent)]) == expected, name
        report = json.loads((lockstep_run / "reports" / f"{name}.json").read_text())
        assert set(report["subscribed"]) == expected, name
        assert set(report["received"]) == expected, name  # what actually arrived
        assert all(report["received"][k] > 0 for k in expected)
        assert not any("*" in k for k in report["subscribed"])


def test_real_time_run_tracks_within_twice_the_in_process_error(tmp_path):
    with HostGauge(RT_HZ) as gauge:
        r = _smdob("run", str(PAPER), "--duration", "5", *RT, "--out", str(tmp_path), "--no-figures")
    assert r.returncode == 0, r.stdout + r.stderr
    # a healthy run logs no ERROR: one side of each pair connects, so no open is refused
    errors = [line for log in sorted((tmp_path / "logs").glob("*.log")) for line in log.open() if " ERROR " in line]
    assert errors == [], errors[:3]
    summary = json.loads((tmp_path / "summary.json").read_text())
    sc = load(PAPER, ["duration_s=5", f"controller.rate_hz={RT_HZ}"])
    reference = summarize(sc, simulate(sc))
    timing = summary["timing"]
    misses = {k: v["deadline_miss_fraction"] for k, v in timing["processes"].items()}
    if not summary["real_time_ok"]:
        # the run says that real time did not hold, naming the worst process; whether that is
        # the host's doing or the project's, the gauge measured beside the run tells
        assert "real time did not hold" in r.stderr and timing["worst_process"], r.stderr
        _not_in_real_time(summary, gauge)
    assert summary["stable"], misses
    assert summary["tracking_rms_tail"] <= 2 * reference["tracking_rms_tail"], (
        summary["tracking_rms_tail"],
        reference["tracking_rms_tail"],
        misses,
        timing["fallback_ticks"],
    )
    assert set(timing["processes"]) >= {"plant", "controller-1", "controller-4", "recorder"}
    # the observers' clock kept up with the plant's: every period was stepped (a controller
    # that stepped once per loop iteration, or only on new samples, falls behind here)
    plant_ticks = timing["plant_ticks"]
    assert plant_ticks == 5 * RT_HZ
    for i in range(1, 5):
        steps = timing["processes"][f"controller-{i}"]["steps"][str(i)]
        accounted = steps["stepped"] + steps["lost"]  # lost: beyond a 1 s stall, if any
        assert accounted >= 0.95 * plant_ticks, (i, steps, plant_ticks)
        # after the plant's last sample, at most controller.stale_timeout_s (0.1 s) of steps:
        # then the own measurement is stale and the controller holds
        assert accounted <= plant_ticks + 0.105 * RT_HZ, (i, steps, plant_ticks)
    assert timing["sensor_to_command_latency_s"]["p50"] < 2 / RT_HZ  # within two periods
    assert all(rej == {} for rej in timing["rejected"].values())
    assert summary["real_time_ok"], timing["worst_process"]


def test_a_run_at_1khz_says_whether_real_time_held(tmp_path):
    """Issue 10: at 1 kHz this host's processes may or may not keep their deadlines; either
    way the run says which, in summary.json and on the terminal, naming the worst process."""
    r = _smdob("run", str(PAPER), "--duration", "3", "--out", str(tmp_path), "--no-figures")
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    timing = summary["timing"]
    misses = {
        k: v["deadline_miss_fraction"]
        for k, v in timing["processes"].items()
        if v.get("deadline_miss_fraction") is not None
    }
    worst = max(misses, key=misses.get)
    assert summary["real_time_ok"] == (misses[worst] <= 0.05), (summary["real_time_ok"], misses)
    assert worst in json.dumps(timing["worst_process"]), (timing["worst_process"], misses)
    warned = "real time did not hold" in r.stderr
    assert warned == (not summary["real_time_ok"]), r.stderr
    if warned:
        assert worst in r.stderr


def _start(out, *args):
    proc = subprocess.Popen(
        [sys.executable, "-m", "smdob.cli", "run", str(PAPER), "--out", str(out), "--no-figures", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        stdin=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # wait for the processes to start ticking
        info = out / "run.json"
        if info.exists():
            spec = json.loads(info.read_text())  # replaced atomically by the launcher
            if (
                all("pid" in p for p in spec["processes"].values())
                and (out / "recording.msgpack").exists()
                and (out / "recording.msgpack").stat().st_size > 10_000
            ):
                return proc, spec
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    proc.kill()
    raise AssertionError(f"run did not start: {proc.communicate()}")


def test_killed_controller_makes_the_plant_fall_back_and_count_it(tmp_path):
    proc, spec = _start(tmp_path, "--duration", "4", *RT)
    os.kill(spec["processes"]["controller-2"]["pid"], signal.SIGKILL)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1 and "controller-2 exited early" in err
    summary = json.loads((tmp_path / "summary.json").read_text())
    fallback = summary["timing"]["fallback_ticks"]
    assert fallback[1] > RT_HZ  # the dead follower's commands stopped for seconds
    assert summary["transport"]["exit_codes"]["controller-2"] == -signal.SIGKILL


def test_sigterm_stops_the_whole_run_within_2s_and_leaves_no_process(tmp_path):
    proc, spec = _start(tmp_path, "--duration", "60")
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=30)
    pids = [p["pid"] for p in spec["processes"].values()]
    # every process of the run is gone within 2 s of the signal (the outputs are written after)
    stopped = json.loads((tmp_path / "summary.json").read_text())["transport"]
    assert stopped["interrupted"] and stopped["killed"] == []
    assert stopped["stop_s"] < 2.0  # every child gone within 2 s
    assert not any(_alive(pid) for pid in pids)
    assert time.monotonic() - t0 < 30
    assert (tmp_path / "trajectories.npz").exists()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["ticks_run"] > 0  # the recording so far was readable


def test_an_impaired_zenoh_run_agrees_with_its_virtual_twin(tmp_path):
    """``smdob sweep --transport zenoh``: one grid point (80 ms, 20 % loss on every link,
    no saturation, where the network makes the error 7x that of an ideal one) over real
    processes, with the same seeded channels in the receivers' delay lines.  At RT_HZ,
    where real time keeps its deadlines here (at 1 kHz the loops miss 20-30 % of them and
    the ratio wandered from 1.04 to 1.85 between runs near the stability edge).
    Measured: the zenoh run's tail RMS is 1.08-1.14 times its twin's at 100 Hz, 1.06-1.07
    at 200 Hz; the test allows 0.7-1.5 (an unimpaired run, at 0.14, fails it).  Every drop is one the delay lines
    injected: the realised loss is the configured one and zenoh rejected nothing."""
    r = _smdob(
        "sweep",
        str(PAPER),
        "--set",
        "duration_s=6",
        "--set",
        "metrics.tail_s=3",
        "--set",
        "plant.saturation=false",
        "--set",
        f"controller.rate_hz={RT_HZ}",
        "--delay-ms",
        "0,80",
        "--drop",
        "0.2",
        "--seeds",
        "1",
        "--no-thresholds",
        "--no-figures",
        "--transport",
        "zenoh",
        "--zenoh-points",
        "80:0.2",
        "--out",
        str(tmp_path),
        timeout=240,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    res = json.loads((tmp_path / "results.json").read_text())
    (z,) = [row for row in res["rows"] if row["kind"] == "zenoh"]
    ideal = next(row for row in res["rows"] if row["kind"] == "grid" and row["delay_ms"] == 0)
    assert z["stable"] and 0.7 <= z["twin_ratio"] <= 1.5, z
    assert z["twin_tracking_rms_tail"] > 3 * ideal["tracking_rms_tail"]  # the point is impaired
    assert abs(z["realised_loss"] - 0.2) < 0.02
    reports = [json.loads(p.read_text()) for p in (pathlib.Path(z["run_dir"]) / "reports").glob("*.json")]
    lines = [rp for rp in reports if "network" in rp]
    assert len(lines) == 5  # the plant and four controllers
    for rp in lines:
        assert not rp["rejected"], rp["rejected"]
        for name, link in rp["network"]["links"].items():
            assert link["delay_p50_s"] == pytest.approx(0.080, abs=1e-5), name


def _run_under_attack(out: pathlib.Path, run_args, attacks, seconds: float) -> list[dict]:
    """``smdob run`` for ``seconds`` and, once its run.json exists (before any process
    starts), one ``tests/intruder.py`` per argument list of ``attacks(out)``, side by side;
    returns what each intruder printed."""
    run = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "smdob.cli",
            "run",
            str(PAPER),
            "--duration",
            str(seconds),
            "--out",
            str(out),
            "--no-figures",
            *run_args,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        stdin=subprocess.DEVNULL,
    )
    intruders: list[subprocess.Popen] = []
    try:
        deadline = time.monotonic() + 60
        while not (out / "run.json").exists():
            assert time.monotonic() < deadline and run.poll() is None
            time.sleep(0.05)
        intruders += [
            subprocess.Popen(
                [sys.executable, str(ROOT / "tests" / "intruder.py"), str(out), *args],
                cwd=ROOT,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for args in attacks(out)
        ]
        printed = [p.communicate(timeout=60) for p in intruders]
        stdout, stderr = run.communicate(timeout=120)
    finally:
        for p in [run, *intruders]:
            if p.poll() is None:
                p.kill()
    assert run.returncode == 0, stdout + stderr
    for p, (_, err) in zip(intruders, printed):
        assert p.returncode == 0, err
    return [json.loads(text) for text, _ in printed]


def test_a_run_under_a_stream_of_malformed_messages_keeps_tracking(tmp_path):
    """Issue 5: an outside session (``tests/intruder.py``) publishes garbage on the run's keys
    for 3 s: random bytes, truncated, NaN, wrong agent, wrong kind, and commands of 1e9.
    Nothing crashes, every process counts what it refused by reason, the plant holds the
    safe command for each oversized one, and the run still tracks within 2x the in-process
    error.  At RT_HZ: at 1 kHz a 2-core machine misses 20-60 % of the deadlines, and a stall
    can push a follower out of Theorem 11's basin under saturation, which would say nothing
    about the decoders."""
    with HostGauge(RT_HZ) as gauge:
        (attack,) = _run_under_attack(
            tmp_path,
            [
                "--access-control",
                "off",  # so that the garbage gets in
                "--set",
                f"controller.rate_hz={RT_HZ}",
            ],  # see the docstring
            lambda out: [["--seconds", "3", "--rate", "100", "--after-ready"]],
            seconds=6,
        )
    sent = attack["sent"]
    assert min(sent.values()) > 25, sent
    reports = {p.stem: json.loads(p.read_text()) for p in (tmp_path / "reports").glob("*.json")}
    refused = {name: rp["rejected"] for name, rp in reports.items()}
    for i in range(1, 5):
        assert sum(refused[f"controller-{i}"].values()) > 0, refused
    assert {"malformed", "non_finite", "agent", "kind"} <= set().union(*map(set, refused.values())), refused
    assert sum(reports["plant"]["refused_commands"]) > 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    sc = load(PAPER, ["duration_s=6", f"controller.rate_hz={RT_HZ}"])
    ref = summarize(sc, simulate(sc))
    _tracks(summary, 2 * ref["tracking_rms_tail"], tmp_path, gauge)


def test_access_control_keeps_an_intruder_out(tmp_path):
    """Issue 5: with the generated access control (the default), two outside sessions try
    for 2 s to command every follower (a plausible 7.0), to publish states far from the
    truth (x = 100) and to subscribe to everything: one without credentials, one with the
    recorder's stolen password.  Neither receives a sample, the plant takes commands from
    one sender lifetime per follower and the controllers states from one, both attempts
    are in the processes' logs, and the run tracks within 2x the in-process error."""

    def attacks(out):
        stolen = next(
            line for line in (out / "security" / "credentials.txt").read_text().split() if line.startswith("recorder:")
        )
        return [
            ["--mode", "forge", "--seconds", "2", "--rate", "100", "--after-listening", *extra]
            for extra in ([], ["--credentials", stolen])
        ]

    with HostGauge(RT_HZ) as gauge:
        results = _run_under_attack(
            tmp_path,
            RT,
            attacks,
            seconds=6,
        )
    info = json.loads((tmp_path / "run.json").read_text())
    assert info["access_control"]
    for res in results:
        assert res["sent"]["forged_command"] > 100 and res["received"] == 0, res
    reports = {p.stem: json.loads(p.read_text()) for p in (tmp_path / "reports").glob("*.json")}
    cmd_keys = [k for k in reports["plant"]["origins"] if k.endswith("/cmd")]
    assert len(cmd_keys) == 4 and all(reports["plant"]["origins"][k] == 1 for k in cmd_keys)
    for i in range(1, 5):
        origins = reports[f"controller-{i}"]["origins"]
        assert all(n == 1 for k, n in origins.items()), origins
    logs = "".join(p.read_text(errors="replace") for p in (tmp_path / "logs").glob("*.log"))
    assert "did not match any configured ACL subject" in logs  # the stolen password
    assert "UsrPwd extension - Recv InitSyn. Expected extension" in logs  # no credentials
    summary = json.loads((tmp_path / "summary.json").read_text())
    sc = load(PAPER, ["duration_s=6", f"controller.rate_hz={RT_HZ}"])
    ref = summarize(sc, simulate(sc))
    _tracks(summary, 2 * ref["tracking_rms_tail"], tmp_path, gauge)


def _follower_error(out, i):
    d = np.load(out / "trajectories.npz")
    return d["t"], np.abs(d["x"][:, i, 0] - d["x0"][:, 0])


def test_a_killed_controller_restarted_resumes_its_observers_with_saturation_on(tmp_path):
    """Issues 5 and 14: controller-2 gets SIGKILL 2 s into the run (saturation on) and is
    restarted 0.1 s later.  The plant holds follower 2 on the safe command until the new
    process's first command, counting it.  The new process resumes from its last snapshot
    (at most 0.1 s of run old), the law in the C core (no numba), and steps the periods
    from it to its first sample: its leader-velocity estimate goes on from where it was,
    and its unmatched estimate is not the zero of a fresh start.  How far the follower is
    knocked out depends on how long the new process takes to start: ``smdob bench
    --restart`` measures it; here the run must stay stable."""
    with HostGauge(RT_HZ) as gauge:
        r = _smdob(
            "run",
            str(PAPER),
            "--duration",
            "8",
            *RT,
            "--fault",
            "kill:controller-2@2",
            "--fault",
            "restart:controller-2@2.1",
            "--out",
            str(tmp_path),
            "--no-figures",
            timeout=240,
        )
    assert r.returncode == 0, r.stdout + r.stderr
    info = json.loads((tmp_path / "run.json").read_text())
    assert [f["action"] for f in info["faults"]] == ["kill", "restart"]
    assert info["restart_from"] == "snapshot"
    assert all(0.0 <= f["late_s"] < 60.0 for f in info["faults"]), info["faults"]  # after its time, said by how much
    assert len(info["processes"]["controller-2"]["restarts"]) == 1
    summary = json.loads((tmp_path / "summary.json").read_text())
    if summary["real_time_ok"] is False:  # the others' fallbacks and the crossing are then the host's
        _not_in_real_time(summary, gauge)
    plant = json.loads((tmp_path / "reports" / "plant.json").read_text())
    # the watchdog falls back 0.05 s after the last command, the restart comes 0.1 s after the
    # kill: at least 0.05 s on the safe command however fast the start
    held = 0.1
    fell_back = plant["fallback_ticks"]
    assert fell_back[1] > held * RT_HZ and max(fell_back[i] for i in (0, 2, 3)) < 0.2 * RT_HZ
    again = json.loads((tmp_path / "reports" / "controller-2-restart1.json").read_text())
    _started_as_it_should(again)
    resumed = again["resumed_from_tick"]
    assert resumed is not None and (2.0 - 0.25) * RT_HZ <= resumed <= 2.05 * RT_HZ, again
    d = np.load(tmp_path / "trajectories.npz")
    t, w, dh_hat = d["t"][:-1], d["w"][:, 1, 0], d["dh_hat"][:, 1, 0]
    before = np.flatnonzero(~np.isnan(w) & (t < 2.0))[-1]
    after = np.flatnonzero(~np.isnan(w) & (t > 2.1))[0]
    # it crossed the gap from the snapshot to its first sample (controller.bridge = catch_up),
    # stepping the periods between; a start slower than the catch-up cap (a loaded host) anchors
    gap, bridged = round(t[after] * RT_HZ) - resumed, again["bridged"]
    caught = gap <= CATCH_UP_S * RT_HZ
    assert bridged == ({"how": "catch_up", "periods": gap} if caught else {"how": "anchor", "periods": 1}), (
        bridged, gap)  # fmt: skip
    crossed = bridged["periods"] - 1  # stepped, while the plant held follower 2 on the safe command
    # Once it runs, the new controller steps every tick (or idles on a late sample): its steps
    # after the crossing, its idle ticks and the plant's fallback ticks for follower 2 cover
    # the 6 s after the kill.
    steps = again["steps"]["2"]
    covered = steps["stepped"] - crossed + steps["idle"] + plant["fallback_ticks"][1]
    assert covered >= 0.95 * 6 * RT_HZ, (steps, crossed, plant["fallback_ticks"])
    beta = load(PAPER, []).leader_velocity.beta
    # Cao-Ren moves w by beta per second of steps: from the last row recorded before the
    # kill to the snapshot, then across the gap, then one step
    assert abs(w[after] - w[before]) <= beta * (abs(resumed / RT_HZ - t[before]) + (crossed + 2) / RT_HZ) + 1e-9
    assert dh_hat[after] != 0.0  # a fresh start's first unmatched estimate is exactly 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stable"], summary
    # it started ahead of the running processes and joined them at its first command
    first = json.loads((tmp_path / "reports" / "controller-1.json").read_text())["niceness"]
    own = os.getpriority(os.PRIO_PROCESS, 0)  # the launcher's: this process's
    assert again["niceness"]["at_start"] == own, again["niceness"]  # not the run's
    run_nice = min(19, own + RUN_NICE)  # (capped, were pytest itself nice)
    assert first["at_start"] == first["now"] == again["niceness"]["now"] == run_nice, (first, again["niceness"])


def test_a_restarted_plant_is_noticed_and_nothing_winds_up(tmp_path):
    """The plant gets SIGKILL 2 s in and is restarted 0.5 s later from its last snapshot
    (the agents' physical state is kept).  The controllers see its liveliness token go,
    hold while their measurements are stale (no step: their integrators do not move)
    and resume on the new plant's samples; the run tracks within 2x the in-process error."""
    with HostGauge(RT_HZ) as gauge:
        r = _smdob(
            "run",
            str(PAPER),
            "--duration",
            "8",
            *RT,
            "--fault",
            "kill:plant@2",
            "--fault",
            "restart:plant@2.5",
            "--out",
            str(tmp_path),
            "--no-figures",
            timeout=240,
        )
    assert r.returncode == 0, r.stdout + r.stderr
    plant = json.loads((tmp_path / "reports" / "plant-restart1.json").read_text())
    assert plant["resumed_from_tick"] >= 1.9 * RT_HZ and plant["ticks"] == 8 * RT_HZ
    for i in range(1, 5):
        rp = json.loads((tmp_path / "reports" / f"controller-{i}.json").read_text())
        steps = rp["steps"][str(i)]
        assert rp["plant_outages"] >= 2  # the fault, and the end of the run
        assert steps["idle"] >= 0.4 * RT_HZ  # the outage: at least 0.5 s held
        # no windup: the periods stepped are the plant's 8 s, plus up to 0.1 s it simulates
        # again from its snapshot, plus 0.1 s (the stale timeout) after each of its two
        # endings: about 8.32 s (measured 8321 at 1 kHz).  Stepping through the outage would
        # add about 1.6 s.
        assert steps["stepped"] + steps["lost"] <= 8.4 * RT_HZ, (i, steps)
    summary = json.loads((tmp_path / "summary.json").read_text())
    sc = load(PAPER, ["duration_s=8", f"controller.rate_hz={RT_HZ}"])
    ref = summarize(sc, simulate(sc))
    _tracks(summary, 2 * ref["tracking_rms_tail"], tmp_path, gauge)


def test_a_silent_neighbour_is_dropped_and_the_others_keep_tracking(tmp_path):
    """Follower 2's samples stop reaching follower 1 for good (an absorbing burst loss on
    that link, injected in controller-1's delay line).  Under the stale policy's ``drop``
    follower 1 renormalises onto its other inputs; the run tracks within 1.5x its virtual
    twin and controller-1 counted the stale inputs."""
    over = [
        "--set",
        f'network.edge."neighbour:2->1".burst.p={2 / RT_HZ}',  # about 0.5 s in
        "--set",
        f"controller.rate_hz={RT_HZ}",
        "--set",
        'network.edge."neighbour:2->1".burst.r=0.0',
        "--set",
        "network.seed=3",
    ]
    with HostGauge(RT_HZ) as gauge:
        r = _smdob("run", str(PAPER), "--duration", "6", *over, "--out", str(tmp_path), "--no-figures", timeout=240)
    assert r.returncode == 0, r.stdout + r.stderr
    rp = json.loads((tmp_path / "reports" / "controller-1.json").read_text())
    assert rp["steps"]["1"]["stale_inputs"] > 2 * RT_HZ
    assert rp["network"]["links"]["neighbour:2->1"]["loss_rate"] > 0.5
    from smdob.sim.network import simulate_network

    sc = load(PAPER, ["duration_s=6", *[o for o in over if o != "--set"]])
    twin = summarize(sc, simulate_network(sc)[0])
    summary = json.loads((tmp_path / "summary.json").read_text())
    _tracks(summary, 1.5 * twin["tracking_rms_tail"], tmp_path, gauge)


def test_a_recorder_stopped_with_sigterm_leaves_all_it_got_on_disk(tmp_path):
    """SIGTERM to the recorder 2 s in: it drains, flushes and closes; the run goes on.
    Every frame it counted is in the file, readable, and the telemetry reaches 2 s."""
    from transport.recording import read_recording

    r = _smdob(
        "run",
        str(PAPER),
        "--duration",
        "4",
        *RT,
        "--fault",
        "term:recorder@2",
        "--out",
        str(tmp_path),
        "--no-figures",
        timeout=240,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    rec = json.loads((tmp_path / "reports" / "recorder.json").read_text())
    frames = list(read_recording(tmp_path / "recording.msgpack"))
    assert rec["frames"] == len(frames) > 100
    plant = json.loads((tmp_path / "reports" / "plant.json").read_text())
    assert plant["ticks"] == 4 * RT_HZ  # the run went on
    t, e = _follower_error(tmp_path, 0)
    known = t[np.isfinite(e)]
    assert 1.9 <= known.max() < 3.0, known.max()


def _certificates(d: pathlib.Path) -> pathlib.Path:
    """A throwaway CA and one certificate for localhost (``node.key``, ``node.pem``), as
    ``smdob run --tls DIR`` takes them."""
    return certificates(d, {"node": ["DNS:localhost", "IP:127.0.0.1"]})


@pytest.mark.parametrize("how", ["tls", "usrpwd"])
def test_across_hosts_configurations_keep_an_outsider_out(how, tmp_path):
    """The two configurations README: "Across hosts" documents, on loopback: mutual TLS
    (``smdob run --tls DIR``, certificates made here with openssl) and user/password
    authentication (``docs/zenoh/usrpwd.json5`` as given, its dictionary beside it).  The
    run tracks within 2x the in-process error; an outside session without the certificate
    or the password receives nothing and none of its forged messages is taken."""
    if how == "tls":
        args = ["--tls", str(_certificates(tmp_path / "tls")), *RT]
    else:
        cfg = json.loads(
            "\n".join(
                line
                for line in (ROOT / "docs" / "zenoh" / "usrpwd.json5").read_text().splitlines()
                if not line.strip().startswith("//")
            )
        )
        (tmp_path / "credentials.txt").write_text("smdob:change-me\n")
        cfg["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(tmp_path / "credentials.txt")
        (tmp_path / "usrpwd.json5").write_text(json.dumps(cfg))
        args = ["--zenoh-config", str(tmp_path / "usrpwd.json5"), "--access-control", "off", *RT]
    out = tmp_path / "run"
    with HostGauge(RT_HZ) as gauge:
        (res,) = _run_under_attack(
            out, args, lambda _: [["--mode", "forge", "--seconds", "1.5", "--rate", "100"]], seconds=4
        )
    assert res["sent"]["forged_command"] > 100 and res["received"] == 0, res
    info = json.loads((out / "run.json").read_text())
    assert all(
        ep.startswith("tls/" if how == "tls" else "tcp/")
        for spec in info["processes"].values()
        for ep in spec["listen"]
    )
    plant = json.loads((out / "reports" / "plant.json").read_text())
    assert all(n == 1 for n in plant["origins"].values()), plant["origins"]
    summary = json.loads((out / "summary.json").read_text())
    sc = load(PAPER, ["duration_s=4", f"controller.rate_hz={RT_HZ}"])
    ref = summarize(sc, simulate(sc))
    _tracks(summary, 2 * ref["tracking_rms_tail"], out, gauge)


def test_a_free_port_is_below_the_ephemeral_range_where_no_outgoing_connection_takes_it(tmp_path):
    import socket

    ports = [free_port() for _ in range(50)]
    assert all(10000 <= p < _ephemeral_low() for p in ports)
    for p in ports[:5]:  # and it is free: a listener binds it
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", p))
    fake = tmp_path / "range"
    fake.write_text("40000\t60999\n")
    assert _ephemeral_low(str(fake)) == 40000
    assert _ephemeral_low(str(tmp_path / "missing")) == 32768


@pytest.mark.parametrize("wire", ["agents", "blocks"])
def test_twelve_followers_packed_one_process_per_core_track_as_in_process(wire, tmp_path):
    """Issue 12: ``--agents-per-process auto`` packs consecutive followers, one controller
    process per core; each hosted follower still subscribes to its graph row only (on the
    block wire: its process's blocks carry exactly the rows' samples), and the run tracks
    within 1.5x of smdob sim."""
    ring = ROOT / "scenarios" / "ring1000.toml"
    setting = ["graph.generate.agents=12", "controller.rate_hz=50", "metrics.tail_s=3"]
    with HostGauge(50) as gauge:
        r = _smdob(
            "run", str(ring), *[a for s in setting for a in ("--set", s)], "--duration", "6",
            "--agents-per-process", "auto", "--wire", wire, "--out", str(tmp_path), "--no-figures", timeout=240,
        )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    info = json.loads((tmp_path / "run.json").read_text())
    assert info["wire"] == wire
    controllers = {k: v for k, v in info["processes"].items() if v["role"] == "controller"}
    k = -(-12 // (os.cpu_count() or 1))
    assert [v["agents"] for v in controllers.values()] == [list(range(s, min(s + k, 13))) for s in range(1, 13, k)]
    sc = load(ring, [*setting, "duration_s=6"])
    for spec in controllers.values():
        for a in spec["agents"]:
            row = {f"{info['prefix']}/agent/{j + 1}/state" for j in sc.graph.in_neighbours(a - 1)}
            assert row <= set(spec["subscribed"][str(a)]), (a, spec["subscribed"][str(a)])
            states = {key for key in spec["subscribed"][str(a)] if "/agent/" in key and key.endswith("/state")}
            assert states == row | {f"{info['prefix']}/agent/{a}/state"}
            leader = f"{info['prefix']}/leader/state" in spec["subscribed"][str(a)]
            assert leader == sc.graph.pinned(a - 1)  # estimated v0: only the pinned hear the leader
    for name, spec in controllers.items():  # what each process did subscribe to: its rows,
        hosted = [a - 1 for a in spec["agents"]]  # but a hosted neighbour's estimate in process
        rows = {key for a in spec["agents"] for key in spec["subscribed"][str(a)]}
        local = in_process(sc, info["run"], hosted)
        assert local and local <= rows
        report = json.loads((tmp_path / "reports" / f"{name}.json").read_text())
        if wire == "agents":
            assert set(report["subscribed"]) == rows - local, name
            continue
        blocks = spec["blocks"]  # the blocks subscribed to, and what they carry: the rows' samples
        assert set(report["subscribed"]) == set(blocks["subscribed"]), name
        carried = {f"{info['prefix']}/agent/{a}/{'state' if key.endswith('/states') else 'leader_estimate'}"
                   for key, agents in blocks["subscribed"].items() for a in agents}  # fmt: skip
        if blocks["leader"]:
            carried.add(f"{info['prefix']}/leader/state")
        assert carried == rows - local, name
    summary = json.loads((tmp_path / "summary.json").read_text())
    ref = summarize(sc, simulate(sc))
    _tracks(summary, 1.5 * ref["tracking_rms_tail"], tmp_path, gauge)


@pytest.mark.parametrize("example", ["outside_agent.py", "outside_agent_polling.py"])
def test_an_outside_agent_replaces_controller_2_and_the_run_stays_stable(tmp_path, example):
    """Issue 13: ``--external 2`` starts everything but follower 2's controller and says in
    run.json how to join; each example (plain zenoh, msgpack and numpy, nothing of the
    project: one on callbacks, one polling channels) joins with the generated credentials,
    runs the none law, and the run stays stable with follower 2 commanded on (almost) every
    tick."""
    import ast

    agent = ROOT / "examples" / example
    imported = {
        (n.module if isinstance(n, ast.ImportFrom) else a.name).split(".")[0]
        for n in ast.walk(ast.parse(agent.read_text()))
        if isinstance(n, (ast.Import, ast.ImportFrom))
        for a in (n.names if isinstance(n, ast.Import) else [n])
    }
    assert not imported & {"smdob", "transport", "controller", "plant_sim"}, imported
    hz, seconds = 100, 4
    with HostGauge(hz) as gauge:  # the agent is a Python loop with sleeps: the host's to hold
        run = subprocess.Popen(
            [sys.executable, "-m", "smdob.cli", "run", str(PAPER), "--external", "2",
             "--set", f"controller.rate_hz={hz}", "--duration", str(seconds), "--out", str(tmp_path), "--no-figures"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 60
            info = None
            while info is None or "external" not in info:  # run.json is written before any process starts
                assert time.monotonic() < deadline and run.poll() is None, run.communicate()
                try:
                    info = json.loads((tmp_path / "run.json").read_text())
                except (FileNotFoundError, ValueError):
                    info = None
                time.sleep(0.05)
            joined = info["external"]["controller-2"]
            planned = info["processes"]["controller-2"]
            assert joined["zid"] == planned["zid"] and "pid" not in planned  # its identity, and not started
            outside = subprocess.run(
                [sys.executable, str(agent), str(tmp_path / "run.json"), "--agent", "2"],
                cwd=tmp_path, capture_output=True, text=True, timeout=120,
            )  # fmt: skip
            out, err = run.communicate(timeout=120)
        finally:
            if run.poll() is None:
                run.kill()
                run.wait()
    assert outside.returncode == 0, outside.stdout + outside.stderr
    assert run.returncode == 0, out + err
    assert "controller-2 is left to an outside process" in out
    steps = int(outside.stdout.split(" steps")[0].rsplit(" ", 1)[1])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stable"], summary
    fallback = summary["timing"]["fallback_ticks"]
    late = steps < 0.9 * hz * seconds or fallback[1] > 0.05 * hz * seconds
    if late and (busy := gauge.busy()) is not None:
        pytest.skip(f"the outside agent stepped {steps} of {hz * seconds} ticks, {fallback[1]} on the safe one: {busy}")
    assert steps >= 0.9 * hz * seconds, (outside.stdout, gauge.figures())
    assert fallback[1] <= 0.05 * hz * seconds, (fallback, gauge.figures())  # follower 2 was commanded
    assert "controller-2" not in summary["timing"]["processes"]  # nothing of ours ran as it


def test_a_run_whose_outside_agent_never_joins_says_whom_it_waits_for_and_fails_in_one_line(tmp_path):
    """``--external 2`` and nobody joins: the launcher names controller-2 on the terminal as
    soon as it has started the others, and within 2 s of the handshake's deadline (the time
    the first process gave up, from its report) ends with one line naming it, status 1, and no
    summary of a run that never ran."""
    ready = 8.0
    run = subprocess.Popen(
        [sys.executable, "-m", "smdob.cli", "run", str(PAPER), "--external", "2", "--ready-timeout", str(ready),
         "--set", f"controller.rate_hz={RT_HZ}", "--duration", "3", "--out", str(tmp_path), "--no-figures"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        first = run.stderr.readline()  # blocks until the launcher says it
        said_at = time.time()
        out, rest = run.communicate(timeout=ready + 60)
        ended_at = time.time()
    finally:
        if run.poll() is None:
            run.kill()
    assert first.startswith("smdob: waiting up to 8 s (--ready-timeout) for controller-2 to join"), first
    info = json.loads((tmp_path / "run.json").read_text())
    assert all("pid" in spec for name, spec in info["processes"].items() if name != "controller-2")
    assert run.returncode == 1, out + rest
    (line,) = rest.strip().splitlines()  # one line, naming controller-2 (and any process of ours
    # a loaded host started too late to be seen: it did not join in time either)
    head, named = "smdob: the start-up handshake timed out after 8 s: ", f" never joined; see {tmp_path}/logs/"
    assert line.startswith(head) and line.endswith(named), line
    assert "controller-2 (outside)" in line.removeprefix(head).removesuffix(named).split(", "), line
    assert "tracking" not in out  # no summary table
    gave_up = min(
        report["gave_up_wall"]
        for f in (tmp_path / "reports").glob("*.json")
        if "gave_up_wall" in (report := json.loads(f.read_text()))
    )
    assert said_at < gave_up - ready / 2, (said_at, gave_up)  # at once, long before the deadline
    assert ended_at - gave_up <= 2.0, (ended_at, gave_up)


def test_a_process_that_cannot_start_fails_the_run_at_once_naming_it(tmp_path):
    """TLS files that are no keys: every process fails to open its session.  The run does not
    wait out the others' handshake: it ends at once with one line naming the first process
    that exited, whose log says why in one line."""
    tls = tmp_path / "tls"
    tls.mkdir()
    for name in ("ca.pem", "node.key", "node.pem"):
        (tls / name).write_text("not a key\n")
    t0 = time.monotonic()
    r = _smdob("run", str(PAPER), "--tls", str(tls), "--duration", "2", "--out", str(tmp_path / "run"), "--no-figures")
    assert r.returncode == 1 and time.monotonic() - t0 < 20, r.stdout + r.stderr
    (line,) = r.stderr.strip().splitlines()
    name = line.removeprefix("smdob: ").split(" exited with status 1 before the run started")[0]
    assert name in ("plant", "controller-1", "controller-2", "controller-3", "controller-4", "recorder"), line
    said = (tmp_path / "run" / "logs" / f"{name}.log").read_text()
    assert f"smdob {name.split('-')[0]}: its zenoh session did not open: " in said and "Traceback" not in said, said


def test_the_monitor_shows_a_killed_controller_stale_within_a_second_and_may_put_nothing(tmp_path):
    """Issue 13: ``smdob monitor`` joins a running run read-only (its own credentials; its
    access-control table allows no put at all) and shows follower 2 as STALE within 1 s of
    its controller being killed."""
    hz, plain = 100, None
    run = subprocess.Popen(
        [sys.executable, "-m", "smdob.cli", "run", str(PAPER), "--set", f"controller.rate_hz={hz}", "--duration", "9",
         "--fault", "kill:controller-2@7", "--out", str(tmp_path), "--no-figures"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / "run.json").exists():
            assert time.monotonic() < deadline and run.poll() is None, run.communicate()
            time.sleep(0.05)
        # one monitor at a time (the run's monitor identity is one zenoh id): first one frame,
        # then frames until the plant is gone; the kill comes 7 s into the run, after both have
        # started (two monitors one after the other can take more than 5 s on a loaded host)
        once = _smdob("monitor", str(tmp_path), "--once", "--timeout", "30", timeout=60)
        plain = subprocess.Popen(
            [sys.executable, "-m", "smdob.cli", "monitor", str(tmp_path), "--plain", "--every", "0.1"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL,
        )  # fmt: skip
        frames_out, _ = plain.communicate(timeout=120)
        out, err = run.communicate(timeout=120)
    finally:
        for p in (run, plain):
            if p is not None and p.poll() is None:
                p.kill()
    assert once.returncode == 0, once.stdout + once.stderr
    lines = once.stdout.splitlines()
    assert "tick" in lines[0] and [r.split()[0] for r in lines[2:]] == ["1", "2", "3", "4"], once.stdout
    info = json.loads((tmp_path / "run.json").read_text())
    kill = next(f["wall_time"] for f in info["faults"] if f["action"] == "kill")
    shown, before = None, set()
    for frame in frames_out.split("--- ")[1:]:
        wall, *rows = frame.splitlines()
        status = {r.split()[0]: r.split()[1] for r in rows[2:] if r.strip()}
        if float(wall) > kill and status.get("2") == "STALE":
            shown = float(wall)
            break
        if float(wall) < kill - 0.1:
            before.add(status.get("2"))
    # it was seen fine before the kill (a loaded host may delay the monitor's first tokens, or
    # stall the monitor itself past 1 s, which shows STALE too: only the kill must show within 1 s)
    assert "ok" in before, frames_out[:1500]
    assert shown is not None and shown - kill <= 1.0, (shown, kill, frames_out[-800:])
    monitor_acl = json.loads((tmp_path / "security" / "monitor.json5").read_text())["access_control"]
    assert not [r for r in monitor_acl["rules"] if "egress" in r["flows"] and "put" in r["messages"]], monitor_acl
