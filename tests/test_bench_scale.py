"""``smdob bench --scale``'s pieces: a command's own wall and peak memory, and the targets' table."""

from __future__ import annotations

import sys

import pytest

from smdob.bench.scale import _table, timed_command


def test_a_timed_command_reports_its_own_peak_memory_and_status():
    # 200 MB touched in the child; this process's own memory is not counted
    code = "import sys; b = bytearray(200 * 2**20); sys.stderr.write('first\\nlast words\\n'); sys.exit(3)"
    got = timed_command([sys.executable, "-c", code])
    assert got["status"] == 3
    assert got["stderr"] == "last words"
    assert 200 <= got["peak_mb"] < 600
    assert got["wall_s"] > 0


def test_a_command_that_cannot_start_is_one_clear_error():
    with pytest.raises(RuntimeError, match="could not time /no/such/program"):
        timed_command(["/no/such/program"])


def test_a_small_command_is_not_charged_its_parents_memory():
    # Linux carries a parent's high-water mark into a child's ru_maxrss at the fork: a child
    # waited for from this (now large) process would report at least its 300 MB
    big = bytearray(300 * 2**20)
    big[::4096] = b"\x01" * len(big[::4096])  # touched: resident
    small = timed_command([sys.executable, "-c", "pass"])
    assert small["status"] == 0
    assert small["peak_mb"] < 100
    del big


def _rows(capsys, quick: bool, **over) -> dict[str, str]:
    ring = {"wall_s": 9.0, "peak_mb": 309.0, **over.get("ring", {})}
    big = {"wall_s": 6.0, "stable": over.get("stable", True)}
    rates = {"euler": {"1 thread": 3.3e6, "2 threads": 5.1e6, "python": 9e6}, "implicit": {"2 threads": 1.7e6}}
    _table((0.33, 0.35), ring, big, rates, over.get("ratio", 0.013), over.get("grid", 9.1), quick)
    lines = capsys.readouterr().out.splitlines()
    return {line[:38].strip(): line.rstrip() for line in lines if line.startswith("  ")}


def test_the_table_gives_each_target_its_verdict(capsys):
    rows = _rows(capsys, False)
    assert rows["1000 followers, the whole command"].endswith("met")
    # the python engine's rate is the baseline, never the figure
    assert "5.10 M/s" in rows["the loop, euler"] and rows["the loop, euler"].endswith("met")
    assert rows["the loop, implicit"].endswith("MISSED")
    assert rows["the 60-run grid"].endswith("met")
    assert rows["10 000 followers at 100 Hz"].endswith("met")
    rows = _rows(capsys, False, ring={"wall_s": 15.5, "peak_mb": 900.0}, grid=10.5, ratio=0.06, stable=False)
    assert rows["10 000 followers at 100 Hz"].endswith("MISSED")
    assert rows["1000 followers, the whole command"].endswith("MISSED")
    assert rows["and its peak RSS"].endswith("MISSED")
    assert rows["the 60-run grid"].endswith("MISSED")
    assert rows["the paper loop / the numpy loop"].endswith("MISSED")


def test_a_quick_run_gives_no_verdicts(capsys):
    rows = _rows(capsys, True)
    assert not any(line.endswith(("met", "MISSED")) for line in rows.values())
