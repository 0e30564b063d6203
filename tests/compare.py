"""What several test files check the same way: two runs' recorded signals, and a bad scenario setting's refusal."""

from __future__ import annotations

import numpy as np
import pytest

from smdob import cli
from smdob.scenario import ScenarioError, load

SIGNALS = ("x", "v", "vr", "u", "sliding", "dh_hat", "w")


def assert_same_runs(a, b) -> None:
    """Every recorded signal of ``a`` and ``b`` equal bit for bit (NaN equal to NaN), or absent from both."""
    for name in SIGNALS:
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert np.array_equal(x, y, equal_nan=True), name


def assert_refused_in_one_line(scenario, setting: str, key: str, capsys) -> None:
    """``--set setting`` on ``scenario``: a ScenarioError naming ``key``, and ``smdob sim`` one line and status 2."""
    with pytest.raises(ScenarioError, match=f"^{key.replace('.', '[.]')}"):
        load(scenario, [setting])
    assert cli.main(["sim", str(scenario), "--no-figures", "--set", setting]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"smdob: {key}"), lines
