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
    proc = spawn_logged([sys.executable, "-c", code], log)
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
    "from smdob.nodes.spawn import adopt_death_signal, adopt_niceness, NICE_ENV, PARENT_ENV\n"
    "adopt_niceness()\n"
    "adopt_death_signal()\n"
    "sig = ctypes.c_int()\n"
    "ctypes.CDLL(None).prctl(2, ctypes.byref(sig))  # PR_GET_PDEATHSIG\n"
    "print(sig.value, os.nice(0), PARENT_ENV in os.environ or NICE_ENV in os.environ)\n"
    "sys.stdout.flush()\n"
    "if len(sys.argv) > 1: import time; time.sleep(float(sys.argv[1]))\n"
)
TERM = str(int(signal.SIGTERM))


def _niceness(added: int) -> str:
    """This process's niceness plus ``added``, as the kernel caps it (pytest may run nice)."""
    return str(min(19, os.nice(0) + added))


def _as_node(monkeypatch):
    """spawn_logged's node command line (``python -m smdob.cli``) standing for ADOPTS: what
    adopts the launcher's niceness and death signal is the child itself."""
    monkeypatch.setattr(spawn, "NODE_COMMAND", ["-c", ADOPTS])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_node_adopts_the_launchers_niceness_and_death_signal_itself(tmp_path, monkeypatch):
    """The launcher spawns a node without a ``preexec_fn`` (so ``vfork``, not a fork of the
    whole launcher) and the node sets what that set: SIGTERM when the launcher dies, and
    the niceness asked; the two variables are gone from its environment after.  Any other
    command still gets both before its exec."""
    _as_node(monkeypatch)
    forks, popen = [], subprocess.Popen
    monkeypatch.setattr(subprocess, "Popen", lambda *a, **k: forks.append(k["preexec_fn"]) or popen(*a, **k))
    log = tmp_path / "node.log"
    proc = spawn_logged([sys.executable, "-c", ADOPTS], log, nice=3)
    assert proc.wait(timeout=60) == 0, log.read_text()
    assert log.read_text().split() == [TERM, _niceness(3), "False"]
    assert forks == [None]
    monkeypatch.setattr(spawn, "NODE_COMMAND", ["-m", "smdob.cli"])  # ADOPTS is not a node now
    proc = spawn_logged([sys.executable, "-c", ADOPTS], tmp_path / "other.log", nice=2)
    assert proc.wait(timeout=60) == 0
    assert (tmp_path / "other.log").read_text().split() == [TERM, _niceness(2), "False"]
    assert forks[1] is not None


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_node_whose_launcher_is_gone_before_it_adopted_it_stops(tmp_path):
    """``python -m smdob.cli`` adopts (its ``__main__``): told of a launcher that is not its
    parent (gone between the spawn and the node's first act), it says so in one line and
    stops with the SIGTERM it would have got, before it does anything else.  A niceness that
    is not a number is one line, and ignored."""
    gone = "1" if os.getppid() != 1 else "2"
    env = {**os.environ, spawn.PARENT_ENV: gone, spawn.NICE_ENV: "lots"}
    r = subprocess.run([sys.executable, "-m", "smdob.cli", "sim", "no-such.toml"], env=env, capture_output=True,
                       text=True, timeout=60)  # fmt: skip
    assert r.returncode == -signal.SIGTERM, r.stderr
    assert r.stderr.splitlines() == [
        "smdob: SMDOB_NICE='lots' is not an integer: ignored",
        f"smdob: the launcher (pid {gone}) is gone: stopping",
    ]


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
    pid = None
    try:
        pid = int(launcher.stdout.readline())
        deadline = time.monotonic() + 30
        while not log.read_text().strip() and time.monotonic() < deadline:  # it has adopted
            time.sleep(0.01)
        assert log.read_text().split()[:1] == [TERM]
        launcher.kill()
        launcher.wait(timeout=10)
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not _alive(pid)
    finally:
        launcher.kill()
        launcher.wait(timeout=10)
        launcher.stdin.close()
        launcher.stdout.close()
        if pid is not None and _alive(pid):
            os.kill(pid, signal.SIGKILL)


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for its new parent to reap it has exited)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


COLLECTOR_AT_MAIN = (
    "import gc, sys\n"
    "import smdob.cli.early as early, smdob.cli.entry as entry\n"
    "early.start_session = lambda argv: None\n"
    "entry.main = lambda: print(gc.isenabled(), gc.get_freeze_count()) or 0\n"
    "sys.argv = ['smdob', *sys.argv[1:]]\n"
    "import runpy\n"
    "runpy.run_module('smdob.cli', run_name='__main__')\n"
)


@pytest.mark.parametrize("role, on", [("controller", "False"), ("plant", "False"), ("sim", "True"), (None, "True")])
def test_a_node_starts_with_the_collector_off_and_any_other_command_with_it_on(role, on):
    """``python -m smdob.cli``: off for a node's start (its imports' collections are ~27 ms
    of a restarted controller's start here), as ever for anything else; nothing frozen yet."""
    argv = [sys.executable, "-c", COLLECTOR_AT_MAIN, *([role] if role else [])]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [on, "0"]


def test_the_collector_comes_back_on_with_the_start_frozen_once():
    import gc

    was = gc.get_freeze_count()
    gc.disable()
    try:
        spawn.collect_again()
        assert gc.isenabled() and gc.get_freeze_count() > was
        frozen = gc.get_freeze_count()
        spawn.collect_again()  # on already: nothing more frozen
        assert gc.isenabled() and gc.get_freeze_count() == frozen
        assert spawn.collector() == {"on": True, "frozen": frozen}
    finally:
        gc.unfreeze()
        gc.enable()
