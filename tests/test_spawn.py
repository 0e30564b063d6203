"""The run's processes start with one BLAS thread, unless the environment says otherwise,
and with the launcher's niceness and death signal."""

import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from smdob.nodes.spawn import spawn_logged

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
    # without site, whose .pth hooks (an editable install's finder) import shutil themselves
    path = {"PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    proc = spawn_logged([sys.executable, "-S", "-c", code], log, path)
    assert proc.wait(timeout=60) == 0, log.read_text()
    assert log.read_text().split("\n")[-3:-1] == ["[]", "True"]


def test_a_command_that_is_not_python_runs_as_given(tmp_path, monkeypatch):
    monkeypatch.delenv("PYTHONPATH", raising=False)
    log = tmp_path / "child.log"
    proc = spawn_logged(["/bin/sh", "-c", 'echo "[$PYTHONPATH]"'], log)
    assert proc.wait(timeout=30) == 0
    assert log.read_text().strip() == "[]"


CHILD = (
    "import ctypes, os, sys\n"
    "sig = ctypes.c_int()\n"
    "ctypes.CDLL(None).prctl(2, ctypes.byref(sig))  # PR_GET_PDEATHSIG\n"
    "print(sig.value, os.nice(0))\n"
    "sys.stdout.flush()\n"
    "if len(sys.argv) > 1: import time; time.sleep(float(sys.argv[1]))\n"
)
TERM = str(int(signal.SIGTERM))


def _niceness(added: int) -> str:
    """This process's niceness plus ``added``, as the kernel caps it (pytest may run nice)."""
    return str(min(19, os.nice(0) + added))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_process_gets_the_launchers_niceness_and_death_signal_before_its_exec(tmp_path):
    log = tmp_path / "node.log"
    proc = spawn_logged([sys.executable, "-c", CHILD], log, nice=3)
    assert proc.wait(timeout=60) == 0, log.read_text()
    assert log.read_text().split() == [TERM, _niceness(3)]


LAUNCHER = (
    "import sys\n"
    "from smdob.nodes import spawn\n"
    "p = spawn.spawn_logged([sys.executable, '-c', sys.argv[1], '60'], sys.argv[2])\n"
    "print(p.pid, flush=True)\n"
    "sys.stdin.readline()\n"
)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_node_dies_with_a_launcher_killed_outright(tmp_path):
    """SIGKILL to the launcher (no stop of its own reaches the processes): each node gets
    SIGTERM and exits."""
    log = tmp_path / "node.log"
    launcher = subprocess.Popen(
        [sys.executable, "-c", LAUNCHER, CHILD, str(log)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    pid = None
    try:
        pid = int(launcher.stdout.readline())
        deadline = time.monotonic() + 30
        while not log.read_text().strip() and time.monotonic() < deadline:  # it runs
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
