"""Issue 12: the in-process loop compiled over ticks (``engine="compiled"``, the default)
against the objects stepped from Python (``engine="python"``), bit for bit: every recorded
array, for every protocol, both leader-velocity modes, with and without saturation, the
observer schemes, a recording stride, across table chunks and through a divergence."""

from __future__ import annotations

import pathlib
import subprocess
import sys

import numpy as np
import pytest

from smdob.results.metrics import summarize
from smdob.scenario import load
from smdob.sim.runner import simulate

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
RING = ROOT / "scenarios" / "ring1000.toml"

CASES = {
    "theorem11 estimated implicit": (PAPER, ["duration_s=1.5"]),
    "theorem11 broadcast euler": (PAPER, ["duration_s=1.5", 'controller.leader_velocity="broadcast"',
                                          'controller.scheme="euler"']),
    "theorem11 substeps, no saturation": (PAPER, ["duration_s=1.5", 'controller.scheme="substeps"',
                                                  "plant.saturation=false"]),
    "theorem7": (PAPER, ["duration_s=1.5", 'controller.protocol="theorem7"']),
    "none, broadcast": (PAPER, ["duration_s=1.5", 'controller.protocol="none"',
                                'controller.leader_velocity="broadcast"']),
    "theorem11, zero start": (PAPER, ["duration_s=1.5", 'controller.init="zeros"']),
    "ring of 60, drawn values, chunks of 2048 ticks": (RING, ["graph.generate.agents=60", "duration_s=2.2"]),
    "diverging: eq. (24) as printed": (PAPER, ["duration_s=1.5", 'controller.eso_sign="paper"',
                                               'controller.scheme="euler"']),
}  # fmt: skip


def assert_same_run(sc, a, b):
    """Two runs of ``sc`` alike bit for bit: the ticks run, every recorded array, the summary."""
    assert a.ticks_run == b.ticks_run
    for name, arr in a.arrays().items():
        assert np.array_equal(arr, b.arrays()[name], equal_nan=True), name
    sa, sb = summarize(sc, a), summarize(sc, b)
    sa.pop("wall_s"), sb.pop("wall_s")
    assert sa == sb


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("every", [1, 5])
def test_the_compiled_loop_equals_the_python_loop_bit_for_bit(case, every):
    path, overrides = CASES[case]
    sc = load(path, overrides)
    assert_same_run(sc, simulate(sc, every, engine="python"), simulate(sc, every))


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("engine", ["compiled", "python"])
def test_the_recorded_unmatched_disturbance_is_the_plants_at_every_tick_ran_or_not(case, engine):
    """The loop records dh from the plant's tables at the ticks it runs; the last state's
    row, and a diverged run's rows after it stopped, are computed after the run: all of them
    what ``at_ticks`` gives the whole run, bit for bit (chunks, substeps, a divergence)."""
    path, overrides = CASES[case]
    sc = load(path, [*overrides, "plant.substeps=3"] if "substeps" in case else overrides)
    tr = simulate(sc, 5, engine=engine)
    whole = sc.plant.unmatched.at_ticks(tr.t.size, 5, sc.rate_hz, sc.plant.substeps)
    assert np.array_equal(tr.dh, whole), case
    assert not np.isnan(tr.dh).any()
    rows = tr.t.size
    np.testing.assert_array_equal(
        sc.plant.unmatched.at_ticks(rows, 5, sc.rate_hz, sc.plant.substeps, first=rows // 3), whole[rows // 3 :]
    )


@pytest.mark.parametrize("case", CASES)
def test_the_loop_on_threads_equals_the_serial_loop_bit_for_bit(case):
    """Each tick's per-follower work split into follower blocks across threads
    (``closed_loop_threads``, and the tables' ``sinusoid_grid_threads``): 3 blocks on 4 or 60
    followers, uneven, against one thread."""
    path, overrides = CASES[case]
    sc = load(path, overrides)
    assert_same_run(sc, simulate(sc, 5, threads=1), simulate(sc, 5, threads=3))


@pytest.mark.parametrize("threads", [0, -1, 1.5, True])
def test_a_bad_thread_count_is_refused_by_name(threads):
    with pytest.raises(ValueError, match="threads: expected an integer >= 1"):
        simulate(load(PAPER, ["duration_s=0.1"]), threads=threads)


@pytest.mark.parametrize("threads", ["0", "two", "\u00b2"])
def test_smdob_sim_refuses_a_bad_thread_count_in_one_line(tmp_path, threads):
    r = subprocess.run(
        [sys.executable, "-m", "smdob.cli", "sim", str(PAPER), "--threads", threads, "--out", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and f"--threads {threads}: expected" in r.stderr, r.stderr


def test_an_unknown_engine_is_refused_by_name():
    with pytest.raises(ValueError, match="engine: expected one of compiled, python, got 'numba'"):
        simulate(load(PAPER, ["duration_s=0.1"]), engine="numba")


def test_a_cache_index_older_than_a_source_it_depends_on_is_dropped(tmp_path):
    """numba keys a cached function on its own file only: an index older than a callee's
    source is removed before anything loads it (controller/cache.py)."""
    import os

    from controller.cache import drop_stale

    module, callee = tmp_path / "loop.py", tmp_path / "laws.py"
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    for p in (module, callee):
        p.write_text("x = 1\n")
    fresh, other = cache / "loop.closed_loop-3.py311.nbi", cache / "laws.sig-1.py311.nbi"
    for p in (fresh, other):
        p.write_bytes(b"index")
    os.utime(module, (1000, 1000))
    os.utime(callee, (2000, 2000))
    os.utime(fresh, (3000, 3000))
    assert drop_stale(str(module), [str(module), str(callee)]) == 0 and fresh.exists()
    os.utime(callee, (4000, 4000))  # the callee edited after the loop was cached
    assert drop_stale(str(module), [str(module), str(callee)]) == 1
    assert not fresh.exists() and other.exists()  # another module's index is not touched
