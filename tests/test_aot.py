"""Kernels built ahead of time (controller.aot): what their arguments are told apart by, when
the built module may serve, and a step object falling back to the interpreted kernel where
it has none for its arguments."""

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest

from controller import aot
from smdob.nodes.launcher import restart_kernels
from tests.built import built_ahead_of_time

ROOT = Path(__file__).resolve().parent.parent


class Rec(NamedTuple):
    a: float
    n: int


class Other(NamedTuple):
    a: float
    n: int


def test_the_description_tells_apart_what_numba_types_tell_apart():
    c = np.zeros((2, 3))
    ro = np.zeros((2, 3))
    ro.flags.writeable = False
    d = aot.describe
    unaligned = np.frombuffer(bytearray(8 * 7), dtype=np.float64, offset=1, count=6).reshape(2, 3)
    strided = np.zeros((2, 6))[:, ::2]
    arrays = [c, ro, np.zeros((2, 3), dtype=np.float32), np.zeros(3), np.zeros((3, 2)).T, strided, unaligned,
              np.zeros((2, 3), dtype=int), np.zeros(()), np.float64(1.0)]  # fmt: skip
    distinct = [*arrays, Rec(1.0, 2), Other(1.0, 2), Rec(1, 2), 1.0, 1, True, (c, 1.0)]
    described = [json.dumps(d(v)) for v in distinct]
    assert len(set(described)) == len(distinct), described
    assert d(np.ones((5, 7))) == d(c)  # the shape is not a type
    assert d(Rec(0.5, 9)) == d(Rec(1.0, 2))
    assert d(np.zeros(4)) == d(np.zeros((4, 1))[:, 0])  # both C contiguous: numba's C, not F


def test_what_the_description_tells_apart_numba_types_apart():
    """The description is finer than or as fine as numba's types, never coarser: values
    described alike are typed alike (the build checks its own exports the same way)."""
    numba = pytest.importorskip("numba")
    values = [np.zeros((2, 3)), np.zeros((3, 2)).T, np.zeros((2, 6))[:, ::2], np.zeros(3), np.zeros((4, 1))[:, 0],
              np.float64(1.0), 1.0, 1, True, Rec(1.0, 2), Rec(1, 2)]  # fmt: skip
    by_description: dict = {}
    for v in values:
        by_description.setdefault(json.dumps(aot.describe(v)), set()).add(str(numba.typeof(v)))
    assert all(len(types) == 1 for types in by_description.values()), by_description


def _manifest(tmp_path, monkeypatch, sources=None, numpy=np.__version__, exports=None):
    monkeypatch.setattr(aot, "ROOT", tmp_path)
    monkeypatch.setattr(aot, "MANIFEST", tmp_path / "_aot.json")
    (tmp_path / "k.py").write_text("x = 1\n")
    sources = sources or aot.stamps(["k.py"])
    (tmp_path / "_aot.json").write_text(json.dumps({"exports": exports or {}, "sources": sources, "numpy": numpy}))


def test_the_built_module_serves_only_what_it_was_built_from(tmp_path, monkeypatch):
    monkeypatch.setattr(aot, "MANIFEST", tmp_path / "_aot.json")
    assert aot.why_not().startswith("not built")
    _manifest(tmp_path, monkeypatch)
    assert aot.why_not() is None
    (tmp_path / "k.py").write_text("x = 2\n")  # the kernel edited since, its size kept
    assert aot.why_not() == "built before k.py changed (python -m smdob.nodes.aot)"
    _manifest(tmp_path, monkeypatch, numpy="1.0")
    assert aot.why_not().startswith("built against numpy 1.0")
    _manifest(tmp_path, monkeypatch, sources={"gone.py": [1, 2]})
    assert "not there" in aot.why_not()
    _manifest(tmp_path, monkeypatch, exports=["a list"])
    assert "not one this version writes" in aot.why_not()
    (tmp_path / "_aot.json").write_text("{not json")
    assert "does not read" in aot.why_not()


def test_an_exec_d_restart_runs_them_when_built_and_interpreted_when_not(monkeypatch):
    info = {"restart_kernels": "auto"}
    monkeypatch.setattr(aot, "why_not", lambda: None)
    assert restart_kernels(info, standby=False) == "ahead-of-time"
    assert restart_kernels(info, standby=True) == "compiled"
    monkeypatch.setattr(aot, "why_not", lambda: "not built (python -m smdob.nodes.aot)")
    assert restart_kernels(info, standby=False) == "interpreted"
    assert restart_kernels({"restart_kernels": "interpreted"}, standby=False) == "interpreted"


FALLBACK = (
    "import sys, pathlib, numpy as np\n"
    "from controller import aot, kernels\n"
    "if sys.argv[1] == 'gone':\n"
    "    aot.MANIFEST = pathlib.Path(sys.argv[2]) / '_aot.json'  # a tree without the build\n"
    "k = kernels.cao_ren_step\n"
    "w, d, deg = np.zeros((1, 2)), np.ones((1, 2)), np.ones(1)\n"
    "right = kernels.entry_point(k, w, d, 0.01, deg, False)\n"
    "other = kernels.entry_point(k, w.astype(np.float32), d, 0.01, deg, False)  # not what it was built for\n"
    "right(w, d, 0.01, deg, False)\n"
    "print(right is not k, other is k, w.tolist(), 'numba' in sys.modules, aot.report())\n"
)


@pytest.mark.parametrize("built", [True, False])
def test_a_step_object_binds_the_built_kernel_for_its_types_and_the_interpreted_one_else(built, tmp_path):
    env = {**os.environ, "SMDOB_KERNELS": "ahead-of-time"}
    if built:
        built_ahead_of_time()
        expect = "True True [[-0.01, -0.01]] False {'ahead_of_time': 1, 'interpreted': 1, 'why_not': None}"
    else:  # the interpreted kernels, and why
        expect = ("False True [[-0.01, -0.01]] False {'ahead_of_time': 0, 'interpreted': 2, "
                  "'why_not': 'not built (python -m smdob.nodes.aot)'}")  # fmt: skip
    argv = [sys.executable, "-c", FALLBACK, "built" if built else "gone", str(tmp_path)]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120, env=env, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == expect
