"""The run's processes start with one BLAS thread, unless the environment says otherwise."""

import sys

import pytest

from smdob.nodes.launcher import spawn_logged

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
