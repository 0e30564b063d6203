"""A run spread over four hosts, each process started by hand as the README says.

The hosts are Linux network namespaces (``tests/hosts.py``): the plant, two controller hosts
of two followers each, and the recorder, each with its own address on a bridge that only
they share.  ``smdob plan`` writes one folder per host; each process runs in its host's
namespace, in that folder, with the command the plan gives, and the recorder's folder is
replayed to the run's summary.  Once with user/password authentication and the generated
access control, beside the same run on loopback (``smdob run``), and once with mutual TLS as
well, where controller-2 is killed and started again from its snapshot.  Needs root and
``ip``; skips without them unless ``SMDOB_REQUIRE_HOST_TOOLS=1``.
"""

from __future__ import annotations

import json
import pathlib
import signal
import subprocess
import sys
import time

import pytest
from gauge import HostGauge
from hosts import Hosts, certificates

from smdob.nodes.launcher import RUN_NICE
from smdob.nodes.reports import real_time_verdict
from smdob.results.metrics import summarize
from smdob.scenario import load
from smdob.sim.runner import simulate
from smdob.wiring import subscriptions

pytestmark = pytest.mark.realtime  # run alone (pyproject.toml markers)

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
RT_HZ = 200  # what this 2-core host holds with margin (tests/test_network.py, RT_HZ)
SECONDS = 5
SETTINGS = ["--duration", str(SECONDS), "--set", f"controller.rate_hz={RT_HZ}"]
LAYOUT = {  # host -> the processes it runs
    "plant": ["plant"],
    "ctl-a": ["controller-1", "controller-2"],
    "ctl-b": ["controller-3", "controller-4"],
    "rec": ["recorder"],
}
KILL_AT, RESTART_AT = 1.5, 1.6  # seconds after the plant's first tick


@pytest.fixture
def hosts():
    with Hosts(list(LAYOUT)) as h:
        yield h


def _cli(*args, timeout=180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "smdob.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)  # fmt: skip


def _plan(hosts: Hosts, out: pathlib.Path, *extra: str) -> dict:
    where = [a for host, names in LAYOUT.items() for a in ("--host", f"{','.join(names)}={hosts.address[host]}")]
    r = _cli("plan", str(PAPER), "--out", str(out), *SETTINGS, *where, *extra)
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads((out / "run.json").read_text())


def _local(argv: list[str]) -> list[str]:
    """A plan's command (``smdob ...``) as this interpreter runs it, at the niceness smdob run
    gives its processes: the host is shared with this test's gauge, whose bare loop must
    stay ahead of the run's own CPU (tests/gauge.py), and the loopback run compared with is
    started so too."""
    assert argv[0] == "smdob"
    return ["nice", "-n", str(RUN_NICE), sys.executable, "-m", "smdob.cli", *argv[1:]]


def _run_by_hand(hosts: Hosts, info: dict, out: pathlib.Path, restart: str | None = None) -> dict:
    """Every process of ``info`` in its host's namespace and folder, as its command says; after
    the plant's last tick the others are stopped (SIGTERM), as a user does by hand.  With
    ``restart``, that process is killed KILL_AT s after the plant's first tick and started
    again at RESTART_AT with the plan's restart command.  Returns what the run left: each
    process's report, the plant's TCP peers while it ran, and the logs' text."""
    host_of = {name: host for host, names in LAYOUT.items() for name in names}
    folder = {name: out / spec["host"] for name, spec in info["processes"].items()}
    procs = {name: hosts.start(host_of[name], _local(spec["command"]), folder[name], folder[name] / f"{name}.log")
             for name, spec in info["processes"].items()}  # fmt: skip
    started = folder["plant"] / "state" / "plant-started.json"
    deadline = time.monotonic() + 90
    while not started.exists():  # the handshake over the bridge, then the first tick
        assert time.monotonic() < deadline and procs["plant"].poll() is None, _logs(out)
        time.sleep(0.05)
    peers = hosts.run("plant", ["ss", "-tnH", "state", "established"])
    if restart is not None:
        t0 = json.loads(started.read_text())["wall_time"]
        time.sleep(max(0.0, t0 + KILL_AT - time.time()))  # the fault's time is the experiment's
        procs[restart].kill()
        procs[restart].wait()
        time.sleep(max(0.0, t0 + RESTART_AT - time.time()))
        again = info["processes"][restart]["restart"]
        procs[restart] = hosts.start(host_of[restart], _local(again), folder[restart], folder[restart] / "restart.log")
    assert procs["plant"].wait(timeout=SECONDS + 60) == 0, _logs(out)
    for name, p in procs.items():
        if name != "plant":
            p.send_signal(signal.SIGTERM)
    codes = {name: p.wait(timeout=30) for name, p in procs.items()}
    assert set(codes.values()) == {0}, (codes, _logs(out))
    reports = {name: json.loads((folder[name] / "reports" / f"{name}.json").read_text()) for name in procs}
    return {"reports": reports, "plant_peers": peers, "logs": _logs(out)}


def _logs(out: pathlib.Path) -> str:
    return "".join(f"--- {p}\n{p.read_text(errors='replace')}" for p in sorted(out.glob("*/*.log")))


def _replayed(out: pathlib.Path, info: dict) -> dict:
    """The recorder's host folder turned into the run's summary (``smdob replay``)."""
    recorder = out / info["processes"]["recorder"]["host"]
    r = _cli("replay", str(recorder / "recording.msgpack"), "--out", str(out / "replay"), "--no-figures")
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads((out / "replay" / "summary.json").read_text())


def _real_time(timing: dict, gauge: HostGauge) -> None:
    """Every process kept its deadlines (``timing``: each one's timing report; none over 5 %
    misses, as smdob run judges), or the host's gauge says why not: skipped on a busy host,
    failed on a free one."""
    verdict = real_time_verdict(timing)
    if verdict["real_time_ok"] is False:
        worst = f"{verdict['worst_process']} missed {100 * verdict['worst_miss_fraction']:.1f} %"
        gauge.did_not_hold(f"real time did not hold ({worst})")


def test_a_run_spread_over_four_hosts_tracks_as_on_loopback_with_access_control(tmp_path, hosts):
    """User/password authentication and the generated access control across the bridge; the
    spread run tracks within 1.2x of the same run on loopback, each controller received
    exactly its graph row, the plant's links go to the other three hosts only, and no
    process logged an ERROR."""
    out = tmp_path / "spread"
    info = _plan(hosts, out)
    assert info["access_control"] and not info["tls"]
    with HostGauge(RT_HZ) as gauge:
        ran = _run_by_hand(hosts, info, out)
    assert " ERROR " not in ran["logs"], [line for line in ran["logs"].splitlines() if " ERROR " in line][:3]
    others = {hosts.address[h] for h in LAYOUT if h != "plant"}
    peer_addresses = {line.split()[-1].rsplit(":", 1)[0] for line in ran["plant_peers"].splitlines()}
    assert peer_addresses == others, ran["plant_peers"]
    sc = load(PAPER, [f"duration_s={SECONDS}", f"controller.rate_hz={RT_HZ}"])
    for i in range(sc.n):
        rows = {key for key, _, _ in subscriptions(sc.graph, sc.estimated, info["run"], i)}
        received = ran["reports"][f"controller-{i + 1}"]["received"]
        assert set(received) == rows and all(received[k] > 0 for k in rows), (i, received)
    _real_time({name: r["timing"] for name, r in ran["reports"].items()}, gauge)
    spread = _replayed(out, info)
    assert spread["stable"]
    with HostGauge(RT_HZ) as loop_gauge:
        r = _cli("run", str(PAPER), *SETTINGS, "--out", str(tmp_path / "loopback"), "--no-figures")
    assert r.returncode == 0, r.stdout + r.stderr
    loopback = json.loads((tmp_path / "loopback" / "summary.json").read_text())
    _real_time(loopback["timing"]["processes"], loop_gauge)
    ratio = spread["tracking_rms_tail"] / loopback["tracking_rms_tail"]
    print(f"tail tracking RMS: spread {spread['tracking_rms_tail']:.4f}, loopback {loopback['tracking_rms_tail']:.4f}, "
          f"ratio {ratio:.3f}; spread: {gauge.figures()}; loopback: {loop_gauge.figures()}")  # fmt: skip
    assert ratio <= 1.2, (spread["tracking_rms_tail"], loopback["tracking_rms_tail"])


def test_a_controller_restarted_on_its_host_resumes_over_tls(tmp_path, hosts):
    """Mutual TLS with a certificate per host naming its address, user/password and access
    control on top; controller-2 is killed on its host and started again there with the
    plan's restart command: it resumes from its snapshot on that host, the plant falls back
    for follower 2 alone meanwhile, takes the new process's commands, and the run tracks
    within 2x the in-process error."""
    certs = certificates(tmp_path / "certs", {a: [f"IP:{a}"] for a in hosts.address.values()})
    out = tmp_path / "spread"
    info = _plan(hosts, out, "--tls", str(certs))
    assert info["tls"] and all(ep.startswith("tls/") for p in info["processes"].values() for ep in p["listen"])
    with HostGauge(RT_HZ) as gauge:
        ran = _run_by_hand(hosts, info, out, restart="controller-2")
    _real_time({name: r["timing"] for name, r in ran["reports"].items()}, gauge)
    again = ran["reports"]["controller-2"]  # the new process's: the killed one wrote none
    assert again["numba_loaded"] is False
    resumed = again["resumed_from_tick"]
    assert resumed is not None and (KILL_AT - 0.25) * RT_HZ <= resumed <= (KILL_AT + 0.05) * RT_HZ, again
    plant = ran["reports"]["plant"]
    fell_back = plant["fallback_ticks"]
    assert fell_back[1] > (RESTART_AT - KILL_AT) * RT_HZ and max(fell_back[i] for i in (0, 2, 3)) < 0.2 * RT_HZ
    commands = {k: n for k, n in plant["origins"].items() if k.endswith("/cmd")}
    assert commands[f"{info['prefix']}/agent/2/cmd"] == 2 and sum(commands.values()) == 5, commands
    summary = _replayed(out, info)
    sc = load(PAPER, [f"duration_s={SECONDS}", f"controller.rate_hz={RT_HZ}"])
    ref = summarize(sc, simulate(sc))
    assert summary["stable"] and summary["tracking_rms_tail"] <= 2 * ref["tracking_rms_tail"], summary
