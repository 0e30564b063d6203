"""The run's processes start with one BLAS thread, unless the environment says otherwise,
without ``site``, and with the launcher's niceness and death signal."""

import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from smdob.nodes import spawn
from smdob.nodes.spawn import node_path, spawn_logged

SHOW = "import os; print(os.environ.get('OPENBLAS_NUM_THREADS'), os.environ.get('PYTHONUNBUFFERED'))"


def _spawned_env(tmp_path, env=None) -> str:
    log = tmp_path / "child.log"
    proc = spawn_logged([sys.executable, "-c", SHOW], log, env)
    assert proc.wait(timeout=30) == 0
    return log.read_text().strip()


def test_a_node_process_gets_one_blas_thread(tmp_path, monkeypatch):
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    assert _spawned_env(tmp_path) == "1 1"


@pytest.mark.parametrize("where", ["environment", "argument"])
def test_a_blas_thread_count_given_wins(tmp_path, monkeypatch, where):
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    if where == "environment":
        monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
        assert _spawned_env(tmp_path) == "2 1"
    else:
        assert _spawned_env(tmp_path, {"OPENBLAS_NUM_THREADS": "3"}) == "3 1"


NEEDS = (
    "import sys, numpy, zenoh, msgpack, controller, plant_sim, transport, smdob.cli.entry; "
    "print(sys.flags.no_site, 'site' in sys.modules)"
)


def test_a_node_process_starts_without_site_and_imports_what_a_node_needs(tmp_path, monkeypatch):
    """``python -S`` (no site: 15 ms of a restarted controller's start here) on the
    launcher's paths: numpy, zenoh, msgpack and the project's packages import, and ``site``
    was never run; ``SMDOB_NODE_SITE=1`` runs it after all."""
    for value, flags in (("", ["1", "False"]), ("1", ["0", "True"])):
        monkeypatch.setenv("SMDOB_NODE_SITE", value)
        log = tmp_path / f"child{value}.log"
        proc = spawn_logged([sys.executable, "-c", NEEDS], log)
        assert proc.wait(timeout=60) == 0, log.read_text()
        assert log.read_text().split()[-2:] == flags


LEAN = (
    "import sys\n"
    "from smdob.cli.args import parse\n"
    "from smdob.nodes.controller import run_controllers\n"
    "from smdob.nodes.snapshots import scenario_digest\n"
    "from smdob.scenario import load\n"
    "args = parse(['controller', {paper!r}, '--agent', '2'])\n"
    "digest = scenario_digest(load(args.scenario, args.overrides).raw)\n"
    "print(sorted({{'shutil', '_hashlib', 'hashlib', 'transport.impairment'}} & set(sys.modules)))\n"
    "load({paper!r}, ['network.default.loss=0.1'])\n"
    "print('transport.impairment' in sys.modules)\n"
)


def test_a_controller_process_leaves_out_what_only_other_runs_need(tmp_path):
    """An exec'd restarted controller's start (``smdob bench --restart``) reads its command line,
    loads its scenario and checks its snapshot's digest without the modules that cost it
    most for nothing: ``shutil`` (with bz2 and lzma) for argparse's terminal width, OpenSSL
    (``_hashlib``) for the digest, and the channel models of a scenario without
    ``[network]``, which a scenario with one still gets."""
    root = pathlib.Path(__file__).resolve().parents[1] / "scenarios"
    code = LEAN.format(paper=str(root / "paper.toml"))
    log = tmp_path / "child.log"
    proc = spawn_logged([sys.executable, "-c", code], log, {"SMDOB_KERNELS": "interpreted"})  # as exec'd
    assert proc.wait(timeout=60) == 0, log.read_text()
    assert log.read_text().split("\n")[-3:-1] == ["[]", "True"]


def test_a_command_that_is_not_python_runs_as_given(tmp_path, monkeypatch):
    monkeypatch.delenv("PYTHONPATH", raising=False)
    log = tmp_path / "child.log"
    proc = spawn_logged(["/bin/sh", "-c", 'echo "[$PYTHONPATH]"'], log)
    assert proc.wait(timeout=30) == 0
    assert log.read_text().strip() == "[]"


def test_the_node_path_keeps_the_launchers_order_and_has_the_project(monkeypatch):
    """The standard library stays ahead of the site-packages (nothing installed shadows it),
    the user's PYTHONPATH ahead of both, and the project's folder is on it once."""
    import smdob

    root = str(pathlib.Path(smdob.__file__).resolve().parents[1])
    have = [p for p in sys.path if p and p != root]
    monkeypatch.setattr(sys, "path", ["", *have])
    assert node_path().split(os.pathsep) == [*have, root]
    monkeypatch.setattr(sys, "path", [root, *have])
    assert node_path().split(os.pathsep) == [root, *have]


ADOPTS = (
    "import ctypes, os, sys\n"
    "from smdob.nodes.spawn import adopt_launcher, NICE_ENV, PARENT_ENV\n"
    "before = os.nice(0)\n"
    "adopt_launcher()\n"
    "sig = ctypes.c_int()\n"
    "ctypes.CDLL('libc.so.6').prctl(2, ctypes.byref(sig))  # PR_GET_PDEATHSIG\n"
    "print(sig.value, os.nice(0) - before, PARENT_ENV in os.environ or NICE_ENV in os.environ)\n"
    "sys.stdout.flush()\n"
    "if len(sys.argv) > 1: import time; time.sleep(float(sys.argv[1]))\n"
)


def _as_node(monkeypatch):
    """spawn_logged's node command line (``python -m smdob.cli``) standing for ADOPTS: what
    adopts the launcher's niceness and death signal is the child itself."""
    monkeypatch.setattr(spawn, "NODE_COMMAND", ["-c", ADOPTS])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_node_adopts_the_launchers_niceness_and_death_signal_itself(tmp_path, monkeypatch):
    """The launcher spawns a node without a ``preexec_fn`` (so ``vfork``, not a fork of the
    whole launcher) and the node sets what that set: SIGTERM when the launcher dies, and
    the niceness asked; the two variables are gone from its environment after."""
    _as_node(monkeypatch)
    forks, popen = [], subprocess.Popen
    monkeypatch.setattr(subprocess, "Popen", lambda *a, **k: forks.append(k["preexec_fn"]) or popen(*a, **k))
    log = tmp_path / "node.log"
    proc = spawn_logged([sys.executable, "-c", ADOPTS], log, nice=3)
    assert proc.wait(timeout=60) == 0, log.read_text()
    assert log.read_text().split() == [str(int(signal.SIGTERM)), "3", "False"]
    assert forks == [None]
    monkeypatch.setattr(spawn, "NODE_COMMAND", ["-m", "smdob.cli"])  # any other command: set before exec
    proc = spawn_logged([sys.executable, "-c", ADOPTS], tmp_path / "other.log", nice=2)
    assert proc.wait(timeout=60) == 0
    assert (tmp_path / "other.log").read_text().split() == [str(int(signal.SIGTERM)), "0", "False"]
    assert forks[1] is not None


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_node_whose_launcher_died_before_it_adopted_it_stops(tmp_path):
    """A launcher gone between the spawn and the node's first act: the node is no longer its
    child, and stops with the SIGTERM it would have got."""
    env = {**os.environ, spawn.PARENT_ENV: "1" if os.getpid() != 1 else "2", spawn.NICE_ENV: "0"}
    r = subprocess.run([sys.executable, "-c", ADOPTS, "30"], env=env, capture_output=True, timeout=60)
    assert r.returncode == -signal.SIGTERM, r.stderr


LAUNCHER = (
    "import sys\n"
    "from smdob.nodes import spawn\n"
    "spawn.NODE_COMMAND = ['-c', sys.argv[1]]\n"
    "p = spawn.spawn_logged([sys.executable, '-c', sys.argv[1], '60'], sys.argv[2])\n"
    "print(p.pid, flush=True)\n"
    "sys.stdin.readline()\n"
)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_node_dies_with_a_launcher_killed_outright(tmp_path):
    """SIGKILL to the launcher (no stop of its own reaches the processes): each node, which
    adopted the death signal itself, gets SIGTERM and exits."""
    log = tmp_path / "node.log"
    launcher = subprocess.Popen(
        [sys.executable, "-c", LAUNCHER, ADOPTS, str(log)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    pid = int(launcher.stdout.readline())
    deadline = time.monotonic() + 30
    while not log.read_text().strip() and time.monotonic() < deadline:  # it has adopted
        time.sleep(0.01)
    assert log.read_text().split()[:1] == [str(int(signal.SIGTERM))]
    launcher.kill()
    launcher.wait(timeout=10)
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not _alive(pid)


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for its new parent to reap it has exited)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
