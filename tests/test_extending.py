"""docs/extending.md, followed as written: its code blocks added to a copy of the project,
the core built again, and the toy protocol it describes run on the paper scenario."""

from __future__ import annotations

import json
import pathlib
import re
import shutil
import subprocess
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
BLOCK = re.compile(r"^```(\w+) file=(\S+) before=([^\n]*)\n(.*?)^```$", re.M | re.S)

RUN = """
import json, sys
import numpy as np
from smdob.scenario import load
from smdob.sim.runner import simulate
sc = load("scenarios/paper.toml", ["duration_s=2", "controller.protocol=toy", "plant.saturation=false"])
tr = simulate(sc)
a = np.array([[sc.graph.weight(i, j) for j in range(sc.n)] for i in range(sc.n)])
np.savez(sys.argv[1], x=tr.x, v=tr.v, x0=tr.x0, v0=tr.v0, vr=tr.vr, sliding=tr.sliding, w=tr.w, a=a,
         b=sc.graph.pinning, eta=sc.protocol.eta, k=sc.protocol.k, h=sc.protocol.h)
"""


def test_a_protocol_added_as_the_document_says_runs_in_two_files(tmp_path):
    blocks = BLOCK.findall((ROOT / "docs" / "extending.md").read_text())
    assert {path for _, path, _, _ in blocks} == {"controller/core/smdob.c", "controller/protocols.py"}
    copy = tmp_path / "project"
    ignore = shutil.ignore_patterns("__pycache__", "*.so", "build", "*.egg-info")
    for name in ("controller", "plant_sim", "transport", "smdob", "scenarios"):
        shutil.copytree(ROOT / name, copy / name, ignore=ignore)
    for name in ("setup.py", "pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, copy / name)
    for _, path, anchor, code in blocks:
        target = copy / path
        text = target.read_text()
        assert anchor in text, f"{path}: the document's anchor {anchor!r} is not in the file"
        code += "\n\n" if path.endswith(".py") else ""  # a top-level class: two blank lines after it
        target.write_text(text.replace(anchor, code + anchor, 1))
    build = subprocess.run(
        [sys.executable, "setup.py", "-q", "build_ext", "--inplace"], cwd=copy, capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip
    assert build.returncode == 0, build.stdout + build.stderr
    out = tmp_path / "toy.npz"
    env = {"PYTHONPATH": str(copy), "PATH": "/usr/bin:/bin"}
    run = subprocess.run([sys.executable, "-c", RUN, str(out)], cwd=copy, capture_output=True, text=True,
                         timeout=300, env=env)  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    d = np.load(out)
    # the toy's law, independently: ev of (7)-(8) on the matrices, H of (31), z' = ev
    x, v, w, a, b = d["x"][:-1, :, 0], d["v"][:-1, :, 0], d["w"][:, :, 0], d["a"], d["b"]
    x0, v0 = d["x0"][:-1, 0], d["v0"][:-1, 0]
    ex = (a.sum(1) * x - x @ a.T) + b * (x - x0[:, None])
    evc = (a.sum(1) * v - v @ a.T) + b * (v - v0[:, None])
    eta, k, h = float(d["eta"]), float(d["k"]), float(d["h"])
    ev = v - (-eta * ex + w)
    big_h = (-2.0 * x + 3.0 * (1.0 - x * x) * v) + eta * evc  # eq. (38)'s drift
    z = np.vstack([np.zeros((1, ev.shape[1])), np.cumsum(h * ev, axis=0)[:-1]])
    np.testing.assert_allclose(d["sliding"][:, :, 0], ev, rtol=0, atol=1e-9)
    np.testing.assert_allclose(d["vr"][:, :, 0], -big_h - k * ev - z, rtol=0, atol=1e-9)
    assert (
        json.dumps(sorted({path for _, path, _, _ in blocks}))
        == '["controller/core/smdob.c", "controller/protocols.py"]'
    )
