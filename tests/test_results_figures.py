"""docs/results.md's section 1 against the code: its two tables of accuracy figures are
re-run here (virtual time, seeded: the same digits on any host) and every digit they print
is checked, so the page cannot drift from what the commands give.

Each check returns its problems, so that :func:`test_a_wrong_digit_is_caught` can show a
changed figure failing it.
"""

from __future__ import annotations

import pathlib
import re

import pytest

from smdob.results.metrics import summarize
from smdob.scenario import load
from smdob.sim.runner import simulate

ROOT = pathlib.Path(__file__).resolve().parent.parent
DOC = (ROOT / "docs" / "results.md").read_text(encoding="utf-8")
PAPER = ROOT / "scenarios" / "paper.toml"
SATURATION = {"[-5, 10]": "[5.0, 10.0]", "off": "false"}


def table_after(doc: str, head: str) -> list[list[str]]:
    """The cells of the rows of the table whose header line starts with ``head``."""
    lines = doc.splitlines()
    at = next(k for k, line in enumerate(lines) if line.startswith(head))
    rows = []
    for line in lines[at + 2 :]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip("|").split("|")])
    return rows


def off_by(cell: str, value: float | None) -> str | None:
    """None if ``cell`` is ``value`` to the digits it prints (half a unit of its last digit),
    else what is wrong."""
    if value is None:
        return None if cell in ("", "-") else f"{cell!r}, the run gives none"
    text = cell.rstrip(" %")
    number = re.fullmatch(r"-?\d+(?:\.(\d+))?(?:e([-+]?\d+))?", text)
    if number is None:
        return f"{cell!r} is not a number, the run gives {value:.6g}"
    unit = 10.0 ** (int(number.group(2) or 0) - len(number.group(1) or ""))
    return None if abs(float(text) - value) <= 0.5 * unit * (1 + 1e-9) else f"{cell!r}, the run gives {value:.6g}"


def protocol_rows() -> dict[tuple[str, str], dict]:
    """The protocol table's runs: (protocol, saturation as the page writes it) -> summary."""
    out = {}
    for protocol in ("theorem11", "theorem7", "none"):
        for shown, value in SATURATION.items():
            overrides = ["controller.scheme=euler", f"controller.protocol={protocol}", f"plant.saturation={value}"]
            sc = load(PAPER, overrides)
            out[protocol, shown] = summarize(sc, simulate(sc))
    return out


def protocol_problems(doc: str, runs: dict) -> list[str]:
    problems = []
    for cells in table_after(doc, "| protocol | saturation | stable |"):
        protocol, shown, stable, diverged, *figures, saturated = cells
        s = runs[protocol, shown]
        if stable != ("yes" if s["stable"] else "no"):
            problems.append(f"{protocol}, {shown}: stable {stable!r}")
        keys = ("tracking_rms_tail", "tracking_max_tail", "velocity_rms_tail", "unmatched_estimation_rms_tail")
        wanted = [s["diverged_at_s"], *(s[k] if s["stable"] else None for k in keys), s["saturation_fraction"]]
        if protocol != "theorem11":  # the page gives dh estimation for Theorem 11 only, which estimates it
            wanted[4] = None
        for cell, value in zip([diverged, *figures, saturated], wanted, strict=True):
            if (wrong := off_by(cell, value)) is not None:
                problems.append(f"{protocol}, {shown}: {wrong}")
    return problems


def rate_problems(doc: str, rows: list[dict]) -> list[str]:
    """The rate table's accuracy columns (not its step timing) against the sweep's rows."""
    by = {(r["scheme"], f"{r['rate_hz']:g} Hz"): r for r in rows}
    problems = []
    for cells in table_after(doc, "| scheme | rate | dh estimation RMS |"):
        scheme, rate, dh, free, sat, clipped, _step = cells
        r = by[scheme, rate]
        wanted = (r["dh_estimation_rms"], r["tracking_rms_no_saturation"], r["tracking_rms_saturation"])
        for cell, value in zip((dh, free, sat), wanted, strict=True):
            if (wrong := off_by(cell, float(format(value, ".3g")))) is not None:  # the sweep prints 3 digits
                problems.append(f"{scheme}, {rate}: {wrong}")
        if (wrong := off_by(clipped, 100 * r["clipped"])) is not None:
            problems.append(f"{scheme}, {rate}: clipped {wrong}")
    return problems


def noise_problems(doc: str, knees: list[dict]) -> list[str]:
    """Section 6's table against the noise sweep's knees of the dh estimation error: the
    noise-free value, the knee (or none on the grid) and the growth fitted past it."""
    by = {}
    for k in knees:
        if k["metric"] == "unmatched_estimation_rms_tail":
            o = k["others"]
            by[f"{o['controller.scheme']}, {o['controller.rate_hz'] // 1000 or o['controller.rate_hz']}"] = k
    problems = []
    for cells in table_after(doc, "| scheme, rate | dh estimation, noise-free |"):
        what, free, knee, past = cells
        k = by[what.replace(" kHz", "").replace(" Hz", "")]
        if (wrong := off_by(free, k["at_first"])) is not None:
            problems.append(f"{what}: noise-free {wrong}")
        shown = None if knee.startswith("none") else float(knee)
        if shown != k["knee"]:
            problems.append(f"{what}: knee {knee!r}, the sweep gives {k['knee']}")
        fit = re.fullmatch(r"`\+ (\S+) eps\^(\S+)`", past)
        if (fit is None) != (k["c"] is None):
            problems.append(f"{what}: past the knee {past!r}, the sweep gives c {k['c']}, exponent {k['exponent']}")
        elif fit is not None:
            for cell, value in zip(fit.groups(), (k["c"], k["exponent"]), strict=True):
                if (wrong := off_by(cell, value)) is not None:
                    problems.append(f"{what}: past the knee {wrong}")
    return problems


def float_problems(doc: str, paper: list[dict], ring: list[dict]) -> list[str]:
    """Section 8's table, its 100 Hz, 200 Hz and 1 kHz columns (the paper's and the ring's
    float / double ratios of tracking and dh estimation) against the two sweeps'."""

    def ratio(rows, rate, scheme):
        r = next(r for r in rows if r["values"] == [rate, scheme, "float"])
        return r["tracking_rms_tail"], r["unmatched_estimation_rms_tail"]

    problems = []
    for cells in table_after(doc, "| float / double: tracking, dh; the ring's |"):
        scheme = cells[0]
        for rate, cell in zip((100, 200, 1000), cells[1:4], strict=True):
            shown = re.split(r"[,;] ", cell)
            for number, value in zip(shown, (*ratio(paper, rate, scheme), *ratio(ring, rate, scheme)), strict=True):
                if (wrong := off_by(number, value)) is not None:
                    problems.append(f"{scheme}, {rate} Hz: {wrong}")
    return problems


@pytest.fixture(scope="module")
def runs():
    return protocol_rows()


@pytest.fixture(scope="module")
def rate_rows(tmp_path_factory):
    import csv

    from smdob.cli.entry import main

    out = tmp_path_factory.mktemp("rates") / "sweep"
    assert main(["sweep", str(PAPER), "--rates", "100,200,500,1000", "--schemes", "euler,substeps,implicit",
                 "--no-figures", "--out", str(out)]) == 0  # fmt: skip
    with open(out / "rates.csv", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k in ("rate_hz", "dh_estimation_rms", "tracking_rms_no_saturation", "tracking_rms_saturation", "clipped"):
            r[k] = float(r[k])
    return rows


@pytest.fixture(scope="module")
def knees(tmp_path_factory):
    import json

    from smdob.cli.entry import main

    out = tmp_path_factory.mktemp("noise") / "sweep"
    assert main(["sweep", str(PAPER), "--axis", "sensors.noise.x=0,1e-6,1e-5,1e-4,1e-3,3e-3,1e-2,3e-2",
                 "--axis", "controller.scheme=euler,implicit", "--axis", "controller.rate_hz=100,1000",
                 "--seeds", "1", "--no-thresholds", "--no-figures", "--out", str(out)]) == 0  # fmt: skip
    return json.loads((out / "axes.json").read_text())["knees"]


@pytest.fixture(scope="module")
def float_ratios(tmp_path_factory):
    import json

    from smdob.cli.entry import main

    out = {}
    ring = ["--set", "graph.generate.agents=100"]
    grid = ["--axis", "controller.rate_hz=100,200,1000", "--axis", "controller.scheme=euler,substeps,implicit",
            "--axis", "controller.precision=double,float", "--against", "controller.precision=double"]  # fmt: skip
    for name, scenario, extra in (("paper", PAPER, []), ("ring", ROOT / "scenarios" / "ring1000.toml", ring)):
        folder = tmp_path_factory.mktemp("float") / name
        argv = ["sweep", str(scenario), *extra, *grid, "--seeds", "1", "--no-thresholds", "--no-figures"]
        assert main([*argv, "--out", str(folder)]) == 0
        out[name] = json.loads((folder / "axes.json").read_text())["ratios"]
    return out


def test_the_float_table_is_what_the_sweeps_give(float_ratios, capsys):
    capsys.readouterr()
    assert float_problems(DOC, float_ratios["paper"], float_ratios["ring"]) == []
    changed = DOC.replace("| 0.999, 1.052; 1.001, 0.998 |", "| 0.999, 1.053; 1.001, 0.998 |")
    assert changed != DOC and float_problems(changed, float_ratios["paper"], float_ratios["ring"])


def test_the_noise_table_is_what_the_sweep_gives(knees, capsys):
    capsys.readouterr()
    assert noise_problems(DOC, knees) == []


def test_the_protocol_table_is_what_the_runs_give(runs):
    assert protocol_problems(DOC, runs) == []


def test_the_rate_table_is_what_the_sweep_gives(rate_rows, capsys):
    capsys.readouterr()
    assert rate_problems(DOC, rate_rows) == []


def test_a_wrong_digit_is_caught(runs, rate_rows):
    changed = {
        "| 0.4299 | 1.468 |": "| 0.4298 | 1.468 |",
        "| theorem7 | [-5, 10] | no | 20.86 |": "| theorem7 | [-5, 10] | yes | |",
    }
    for old, new in changed.items():
        assert old in DOC and protocol_problems(DOC.replace(old, new), runs), old
    changed = {
        "| implicit | 1000 Hz | 0.000933 |": "| implicit | 1000 Hz | 0.000934 |",
        "| 0.425 | 55 % |": "| 0.425 | 56 % |",
    }
    for old, new in changed.items():
        assert old in DOC and rate_problems(DOC.replace(old, new), rate_rows), old


def test_a_wrong_knee_or_fit_is_caught(knees):
    for old, new in {"| 1e-5 | `+ 5.0 eps^0.49` |": "| 1e-4 | `+ 5.0 eps^0.49` |",
                     "`+ 6.4 eps^0.54`": "`+ 6.4 eps^0.56`", "| 0.79 | none up to 3e-2 |": "| 0.79 | 3e-2 |",
                     "| 9.5e-3 |": "| 9.7e-3 |"}.items():  # fmt: skip
        assert old in DOC and noise_problems(DOC.replace(old, new), knees), old
