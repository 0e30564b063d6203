"""The run's processes start with one BLAS thread, unless the environment says otherwise, and
without ``site``."""

import os
import pathlib
import sys

import pytest

from smdob.nodes.launcher import node_path, spawn_logged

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
