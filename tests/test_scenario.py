"""Scenario files (TOML, validated key by key), ``--set`` overrides and the ``smdob`` command line.

Every bad scenario must raise ``ScenarioError`` whose message starts with the dotted key
at fault; the command line turns it into one ``smdob: ...`` line on stderr and status 2.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

from controller import Lemma2Warning
from plant_sim.saturation import NoSaturation, Saturation
from smdob import cli
from smdob.scenario import ScenarioError, apply_set, build, load, parse_value
from smdob.sim.runner import simulate

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
EQ37 = [[0.0, 0.2, 0.0, 0.3], [0.2, 0.0, 0.3, 0.0], [0.0, 0.2, 0.0, 0.3], [0.3, 0.0, 0.2, 0.0]]
SHORT = ["duration_s=1", "metrics.tail_s=0.5"]


def paper_raw() -> dict:
    return tomllib.loads(PAPER.read_text(encoding="utf-8"))


# ------------------------------------------------------------------ the paper scenario
def test_paper_scenario_is_section_4():
    sc = load(PAPER)
    assert (sc.n, sc.m) == (4, 1)
    np.testing.assert_array_equal(sc.graph.adjacency, EQ37)  # eq. (37)
    np.testing.assert_array_equal(sc.graph.pinning, [0.3, 0.0, 0.0, 0.3])
    sat = sc.plant.saturation
    assert isinstance(sat, Saturation) and (sat.u_min, sat.u_max) == (5.0, 10.0)  # eq. (20)
    assert sc.rate_hz == 1000.0 and sc.protocol.rate_hz == 1000.0
    assert sc.duration_s == 30.0 and sc.ticks == 30_000
    assert sc.tail_s == 10.0
    np.testing.assert_array_equal(sc.x0[:, 0], [-0.5649, -0.4979, 0.7858, 0.4064])
    np.testing.assert_array_equal(sc.v0[:, 0], [0.5557, 0.1844, 0.2120, 0.0773])
    p = sc.protocol  # Table 1
    assert (p.protocol, p.k, p.eta) == ("theorem11", 2.0, 1.0)
    assert (p.eso_x.rho, p.eso_x.lam, p.smdob_x.c1, p.smdob_x.c2) == (2.0, 0.6, 5.0, 5.0)
    assert (p.eso_alpha.rho, p.eso_alpha.lam, p.smdob_alpha.c1, p.smdob_alpha.c2) == (2.0, 0.8, 9.0, 10.0)
    assert sc.leader_velocity.mode == "estimated"
    assert sc.plant.substeps == 1


def test_build_of_the_parsed_file_equals_load():
    a, b = load(PAPER), build(paper_raw())
    np.testing.assert_array_equal(a.graph.adjacency, b.graph.adjacency)
    assert a.protocol == b.protocol and a.duration_s == b.duration_s


def test_build_does_not_change_its_argument():
    raw = paper_raw()
    before = json.dumps(raw, sort_keys=True)
    build(raw)
    assert json.dumps(raw, sort_keys=True) == before


# ------------------------------------------------------------------ bad scenarios
def _set(path: str, value):
    def mutate(raw):
        *parents, last = path.split(".")
        node = raw
        for p in parents:
            node = node.setdefault(p, {})
        node[last] = value

    return mutate


def _del(path: str):
    def mutate(raw):
        *parents, last = path.split(".")
        node = raw
        for p in parents:
            node = node[p]
        del node[last]

    return mutate


def _unreachable_3(raw):
    # follower 3 hears nobody and is not pinned; 2 still hears 1 (pinned)
    raw["graph"]["adjacency"][2] = [0.0, 0.0, 0.0, 0.0]


BAD = [
    # (id, mutation, the message starts with, and also contains)
    ("unknown top-level key", _set("bogus", 1), "bogus", "unknown key"),
    ("unknown plant key", _set("plant.bogus", 1), "plant.bogus", "unknown key"),
    ("unknown controller key", _set("controller.rho7", 1.0), "controller.rho7", "unknown key"),
    ("unknown graph key", _set("graph.weights", 1.0), "graph.weights", "unknown key"),
    ("unknown metrics key", _set("metrics.tail", 1.0), "metrics.tail", "unknown key"),
    ("unknown leader key", _set("leader.frequency", 1.0), "leader", "leader.frequency"),
    ("string for duration", _set("duration_s", "30"), "duration_s", "expected a number"),
    ("string for rate", _set("controller.rate_hz", "fast"), "controller.rate_hz", "expected a number"),
    ("string for a gain", _set("controller.k", "2"), "controller.k", "expected a number"),
    ("bool for a gain", _set("controller.rho2", True), "controller.rho2", "expected a number"),
    ("string in x0", _set("plant.x0", [0.1, "a", 0.2, 0.3]), "plant.x0[1]", "expected a number"),
    ("string for protocol", _set("controller.protocol", 11), "controller.protocol", "string"),
    ("table for plant", _set("plant", 3), "plant", "table"),
    ("x0 of 3 entries", _set("plant.x0", [0.1, 0.2, 0.3]), "plant.x0", "expected 4 values"),
    ("v0 of 5 entries", _set("plant.v0", [0.1, 0.2, 0.3, 0.4, 0.5]), "plant.v0", "expected 4 values"),
    ("pinning of 3", _set("graph.pinning", [0.3, 0.0, 0.3]), "graph.pinning", "expected 4 values"),
    ("adjacency not square", _set("graph.adjacency", [r[:3] for r in EQ37]), "graph.adjacency", "square"),
    ("adjacency ragged", _set("graph.adjacency", [[0.0, 0.2], [0.2]]), "graph.adjacency", "lengths"),
    ("nan duration", _set("duration_s", float("nan")), "duration_s", "finite"),
    ("inf gain", _set("controller.rho2", float("inf")), "controller.rho2", "finite"),
    (
        "nan in adjacency",
        _set("graph.adjacency", [[0.0, float("nan"), 0.0, 0.3]] + EQ37[1:]),
        "graph.adjacency[0][1]",
        "finite",
    ),
    ("inf in x0", _set("plant.x0", [0.1, 0.2, float("-inf"), 0.3]), "plant.x0[2]", "finite"),
    ("unreachable follower", _unreachable_3, "graph", "followers 3 "),
    ("no follower pinned", _set("graph.pinning", [0.0, 0.0, 0.0, 0.0]), "graph", "followers 1, 2, 3, 4 "),
    ("negative weight", _set("graph.adjacency", [[0.0, -0.2, 0.0, 0.3]] + EQ37[1:]), "graph", ">= 0"),
    ("lam1 = 0.4", _set("controller.lam1", 0.4), "controller.lam1", "> 0.5"),
    ("lam1 = 1.0", _set("controller.lam1", 1.0), "controller.lam1", "< 1.0"),
    ("rho1 = 1.0", _set("controller.rho1", 1.0), "controller.rho1", "> 1.0"),
    ("lam3 = 0.5", _set("controller.lam3", 0.5), "controller.lam3", "> 0.5"),
    ("rho4 = 0.9", _set("controller.rho4", 0.9), "controller.rho4", "> 1.0"),
    ("rate 0", _set("controller.rate_hz", 0.0), "controller.rate_hz", "> 0"),
    ("rate negative", _set("controller.rate_hz", -1000.0), "controller.rate_hz", "> 0"),
    ("duration 0", _set("duration_s", 0), "duration_s", "> 0"),
    ("bad protocol", _set("controller.protocol", "theorem12"), "controller.protocol", "theorem11"),
    ("bad init", _set("controller.init", "random"), "controller.init", "measured"),
    ("bad leader velocity", _set("controller.leader_velocity", "psychic"), "controller.leader_velocity", "broadcast"),
    ("saturation yes", _set("plant.saturation", "yes"), "plant.saturation", "false"),
    ("saturation true", _set("plant.saturation", True), "plant.saturation", "false"),
    ("saturation of 3", _set("plant.saturation", [1.0, 2.0, 3.0]), "plant.saturation", "u_min"),
    ("substeps 0", _set("plant.substeps", 0), "plant.substeps", "integer >= 1"),
    ("substeps float", _set("plant.substeps", 2.0), "plant.substeps", "integer"),
    ("unknown dynamics", _set("plant.dynamics", {"kind": "duffing"}), "plant.dynamics.kind", "van_der_pol"),
    ("missing x0", _del("plant.x0"), "plant.x0", "missing"),
    ("missing pinning", _del("graph.pinning"), "graph.pinning", "missing"),
    ("missing duration", _del("duration_s"), "duration_s", "missing"),
    ("missing leader", _del("leader"), "leader", "missing"),
    ("tail longer than run", _set("metrics.tail_s", 31.0), "metrics.tail_s", "longer"),
    ("string rate bound", _set("controller.rate_bound_x", "x"), "controller.rate_bound_x", "number"),
]


@pytest.mark.parametrize("mutate, prefix, contains", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_scenario_raises_scenario_error_starting_with_the_key(mutate, prefix, contains):
    raw = paper_raw()
    mutate(raw)
    with pytest.raises(ScenarioError) as info:
        build(raw)
    msg = str(info.value)
    assert msg.startswith(prefix), msg
    assert contains in msg, msg
    assert "\n" not in msg


def test_negative_rate_bound_names_its_key():
    with pytest.raises(ScenarioError, match=r"^controller\.rate_bound_x"):
        load(PAPER, ["controller.rate_bound_x=-1"])


@pytest.mark.parametrize("text, prefix", [("nan", "duration_s"), ("inf", "duration_s"), ("-inf", "duration_s")])
def test_toml_non_finite_values_through_overrides(text, prefix):
    with pytest.raises(ScenarioError, match=rf"^{prefix}: expected a finite number"):
        load(PAPER, [f"duration_s={text}"])
    with pytest.raises(ScenarioError, match=r"^controller\.eta: expected a finite number"):
        load(PAPER, [f"controller.eta={text}"])


def test_non_finite_value_in_a_scenario_file(tmp_path):
    text = PAPER.read_text(encoding="utf-8").replace("rho3 = 5.0", "rho3 = nan")
    assert "rho3 = nan" in text
    (tmp_path / "s.toml").write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"^controller\.rho3: expected a finite number, got nan"):
        load(tmp_path / "s.toml")


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load(tmp_path / "missing.toml")
    (tmp_path / "bad.toml").write_text("duration_s = = 3\n", encoding="utf-8")
    with pytest.raises(ScenarioError, match="bad.toml: not valid TOML"):
        load(tmp_path / "bad.toml")


# ------------------------------------------------------------------ --set
@pytest.mark.parametrize(
    "text, value",
    [
        ("500", 500),
        ("2.5", 2.5),
        ("-3", -3),
        ("1e3", 1000.0),
        ("true", True),
        ("false", False),
        ("[4.0, 8.0]", [4.0, 8.0]),
        ("[[1, 2], [3, 4]]", [[1, 2], [3, 4]]),
        ('"quoted"', "quoted"),
        ("theorem7", "theorem7"),
        ("none", "none"),
        ("broadcast", "broadcast"),
        ("my run", "my run"),
        ("a=b", "a=b"),
        ('{kind = "double_integrator"}', {"kind": "double_integrator"}),
    ],
)
def test_parse_value_is_toml_else_a_bare_string(text, value):
    got = parse_value(text)
    assert got == value and type(got) is type(value)


def test_parse_value_non_finite():
    assert np.isnan(parse_value("nan"))
    assert parse_value("inf") == float("inf")


def test_apply_set_dotted_keys_create_tables_and_override_in_place():
    raw: dict = {"controller": {"k": 2.0}}
    apply_set(raw, "controller.k=3")
    apply_set(raw, "a.b.c=[1, 2]")
    apply_set(raw, "  name = trial ")
    apply_set(raw, "plant.saturation=false")
    assert raw == {"controller": {"k": 3}, "a": {"b": {"c": [1, 2]}}, "name": "trial", "plant": {"saturation": False}}


@pytest.mark.parametrize(
    "assignment, pattern",
    [
        ("duration_s", "expected KEY=VALUE"),
        ("=5", "expected KEY=VALUE"),
        ("name.first=5", r"^name: is not a table, cannot set name\.first"),
    ],
)
def test_apply_set_rejects(assignment, pattern):
    raw = {"name": "paper"}
    with pytest.raises(ScenarioError, match=pattern):
        apply_set(raw, assignment)


def test_set_through_a_list_is_refused():
    with pytest.raises(ScenarioError, match=r"^plant\.saturation: is not a table"):
        load(PAPER, ["plant.saturation.u_max=3"])


def test_every_issue_key_changes_the_built_scenario():
    base = load(PAPER)
    assert load(PAPER, ["controller.protocol=theorem7"]).protocol.protocol == "theorem7"
    assert load(PAPER, ["controller.protocol=none"]).protocol.protocol == "none"
    sc = load(PAPER, ["controller.rate_hz=500"])
    assert sc.rate_hz == 500.0 and sc.protocol.h == 1 / 500 and sc.ticks == 15_000
    sc = load(PAPER, ["duration_s=2", "metrics.tail_s=1"])
    assert sc.duration_s == 2.0 and sc.ticks == 2000 and sc.tail_s == 1.0
    assert isinstance(load(PAPER, ["plant.saturation=false"]).plant.saturation, NoSaturation)
    sat = load(PAPER, ["plant.saturation=[4.0, 8.0]"]).plant.saturation
    assert (sat.u_min, sat.u_max) == (4.0, 8.0)
    assert sat.apply(np.array([[-100.0], [100.0], [1.0], [-4.5]])).tolist() == [[-4.0], [8.0], [1.0], [-4.0]]
    lead = load(PAPER, ["leader.amplitude=0.5"]).leader
    assert lead.position(np.pi / 2)[0] == 0.5 and base.leader.position(np.pi / 2)[0] == 1.0
    lead = load(PAPER, ["leader.omega=2"]).leader
    assert lead.position(np.pi / 4)[0] == pytest.approx(1.0, abs=1e-15)  # sin(2 t) at t = pi/4
    assert lead.velocity(0.0)[0] == 2.0
    assert base.plant.unmatched.terms == 1 and base.plant.matched.terms == 1
    off = load(PAPER, ["plant.unmatched=false"]).plant
    assert off.unmatched.terms == 0 and off.matched.terms == 1
    np.testing.assert_array_equal(off.unmatched.values(np.array([0.7, 3.0])), np.zeros((2, 4, 1)))
    off = load(PAPER, ["plant.matched=false"]).plant
    assert off.matched.terms == 0 and off.unmatched.terms == 1
    assert load(PAPER, ["controller.leader_velocity=broadcast"]).leader_velocity.mode == "broadcast"
    assert base.leader_velocity.mode == "estimated"
    assert load(PAPER, ["controller.init=zeros"]).protocol.init == "zeros"
    assert load(PAPER, ["controller.eso_sign=paper", "controller.scheme=euler"]).protocol.eso_sign == "paper"
    assert base.protocol.scheme == "implicit" and base.protocol.observer_substeps == 10
    assert load(PAPER, ["controller.scheme=substeps"]).protocol.scheme == "substeps"
    assert load(PAPER, ["controller.observer_substeps=4"]).protocol.observer_substeps == 4
    assert load(PAPER, ["plant.substeps=4"]).plant.substeps == 4
    # later overrides win
    assert load(PAPER, ["controller.k=3", "controller.k=4"]).protocol.k == 4.0


def test_duration_override_alone_works_on_the_paper_scenario():
    sc = load(PAPER, ["duration_s=2"])
    assert sc.duration_s == 2.0


def test_the_scheme_keys_are_checked_and_named():
    with pytest.raises(ScenarioError, match=r"^controller\.scheme: expected one of"):
        load(PAPER, ["controller.scheme=rk4"])
    with pytest.raises(ScenarioError, match=r"^controller\.observer_substeps: expected an integer >= 1, got 0"):
        load(PAPER, ["controller.observer_substeps=0"])
    with pytest.raises(ScenarioError, match=r"^controller\.scheme: 'implicit' needs controller\.eso_sign"):
        load(PAPER, ["controller.eso_sign=paper"])


def test_override_that_makes_the_scenario_bad_is_named():
    with pytest.raises(ScenarioError, match=r"^controller\.lam1: must be > 0\.5, got 0\.4"):
        load(PAPER, ["controller.lam1=0.4"])
    with pytest.raises(ScenarioError, match=r"^controller\.protocol: expected one of"):
        load(PAPER, ["controller.protocol=theorem12"])


# ------------------------------------------------------------------ any n and m
def test_six_followers_in_three_dimensions_from_a_scenario_dict():
    n, m = 6, 3
    rng = np.random.default_rng(20240601)
    a = np.where(rng.uniform(size=(n, n)) < 0.4, rng.uniform(0.05, 1.0, size=(n, n)), 0.0)
    np.fill_diagonal(a, 0.0)
    for i in range(1, n):  # a chain 1 <- 2 <- ... <- 6 keeps everyone reachable
        a[i, i - 1] = max(a[i, i - 1], 0.3)
    raw = {
        "name": "six-by-three",
        "duration_s": 0.2,
        "graph": {"adjacency": a.tolist(), "pinning": [0.5] + [0.0] * (n - 1)},
        "plant": {
            "x0": rng.uniform(-1, 1, size=(n, m)).tolist(),
            "v0": rng.uniform(-1, 1, size=(n, m)).tolist(),
            "saturation": [5.0, 10.0],
            "unmatched": [{"amp": 0.5, "omega": 0.3}],
            "matched": [{"amp": rng.uniform(0, 2, size=(n, m)).tolist(), "omega": 1.0, "phase": 0.5}],
        },
        "leader": {"kind": "sinusoid", "amplitude": [1.0, 0.5, 0.2], "omega": [1.0, 0.5, 2.0]},
        "metrics": {"tail_s": 0.1},
    }
    sc = build(raw)
    assert (sc.n, sc.m) == (n, m) and sc.x0.shape == (n, m) and sc.v0.shape == (n, m)
    assert sc.ticks == 200
    tr = simulate(sc)
    assert tr.ticks_run == 200
    assert tr.x.shape == (201, n, m) and tr.vr.shape == (200, n, m) and tr.x0.shape == (201, m)
    for name, arr in tr.arrays().items():
        assert np.all(np.isfinite(arr)), name
    np.testing.assert_array_equal(tr.x[0], sc.x0)
    np.testing.assert_allclose(tr.x0[:, 2], 0.2 * np.sin(2.0 * tr.t), atol=1e-15)


# ------------------------------------------------------------------ Lemma 2
def test_lemma2_violation_warns_with_the_numbers():
    with pytest.warns(Lemma2Warning) as record:
        sc = load(PAPER, ["controller.rate_bound_x=100"])
    msgs = [str(w.message) for w in record if issubclass(w.category, Lemma2Warning)]
    # rho2 = 5 < 1.5 sqrt(100) = 15 and rho3 = 5 < 1.1 * 100 = 110
    assert any("controller.rho2 = 5" in s and "15" in s and "100" in s for s in msgs), msgs
    assert any("controller.rho3 = 5" in s and "110" in s for s in msgs), msgs
    assert sc.protocol.smdob_x.rate_bound == 100.0  # a warning, not a refusal
    with pytest.warns(Lemma2Warning) as record:
        load(PAPER, ["controller.rate_bound_alpha=100"])
    msgs = [str(w.message) for w in record]
    assert "Lemma 2: controller.rho5 = 9 < 1.5 sqrt(C) = 15 for C = 100" in msgs, msgs
    assert "Lemma 2: controller.rho6 = 10 < 1.1 C = 110 for C = 100" in msgs, msgs


def test_lemma2_met_gives_no_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load(PAPER, ["controller.rate_bound_x=4", "controller.rate_bound_alpha=9"])  # 5 >= 3, 5 >= 4.4


def test_leader_velocity_gain_below_the_leader_acceleration_is_flagged():
    with pytest.warns(UserWarning, match="leader_velocity_gain"):
        load(PAPER, ["leader.omega=2"])


def test_a_real_time_watchdog_shorter_than_two_periods_is_flagged():
    """At 20 Hz the default watchdog (0.05 s) is one period: ``smdob run`` warns, with the
    numbers and a setting that would do; at 200 Hz (10 periods) it says nothing."""
    from smdob.cli.checks import watchdog_warning

    low = watchdog_warning(load(PAPER, ["controller.rate_hz=20"]))
    assert low is not None and "0.05 s is 1 control period(s) at 20 Hz" in low and "command_timeout_s=0.125" in low
    assert watchdog_warning(load(PAPER, ["controller.rate_hz=200"])) is None
    assert watchdog_warning(load(PAPER, ["controller.rate_hz=20", "plant.command_timeout_s=0.1"])) is None


# ------------------------------------------------------------------ command line
def _bad_files(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    text = PAPER.read_text(encoding="utf-8")
    unknown = tmp_path / "unknown.toml"
    unknown.write_text(text + "\n[metrics]\ntail = 3.0\n", encoding="utf-8")
    not_toml = tmp_path / "not_toml.toml"
    not_toml.write_text("this is [not toml\n", encoding="utf-8")
    unreachable = tmp_path / "unreachable.toml"
    unreachable.write_text(
        text.replace(
            "  [0.0, 0.2, 0.0, 0.3],\n  [0.3, 0.0, 0.2, 0.0],", "  [0.0, 0.0, 0.0, 0.0],\n  [0.3, 0.0, 0.2, 0.0],"
        ),
        encoding="utf-8",
    )
    assert unreachable.read_text() != text
    return {
        "unknown key": (unknown, "metrics.tail"),
        "not TOML": (not_toml, "not_toml.toml"),
        "missing file": (tmp_path / "nowhere.toml", "nowhere.toml"),
        "unreachable graph": (unreachable, "followers 3 "),
    }


@pytest.mark.parametrize("case", ["unknown key", "not TOML", "missing file", "unreachable graph"])
def test_cli_bad_scenario_is_one_line_and_status_2(case, tmp_path, capsys):
    path, key = _bad_files(tmp_path)[case]
    assert cli.main(["sim", str(path), "--no-figures", "--out", str(tmp_path / "run")]) == 2
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("smdob: ") and key in lines[0], err
    assert "Traceback" not in err + out
    assert not (tmp_path / "run").exists()


def test_cli_bad_set_is_status_2(capsys):
    assert cli.main(["sim", str(PAPER), "--set", "controller.lam1=0.4"]) == 2
    err = capsys.readouterr().err
    assert err == "smdob: controller.lam1: must be > 0.5, got 0.4\n"
    assert cli.main(["sim", str(PAPER), "--set", "controller.lam1"]) == 2
    assert capsys.readouterr().err.startswith("smdob: --set 'controller.lam1': expected KEY=VALUE")


def test_cli_bad_arguments_exit_2_without_usage_dump(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["simulate", str(PAPER)])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("smdob: ") and len(err.splitlines()) == 1


def test_cli_subprocess_bad_scenario_real_exit_status(tmp_path):
    path, key = _bad_files(tmp_path)["unknown key"]
    r = subprocess.run(
        [sys.executable, "-m", "smdob.cli", "sim", str(path), "--no-figures", "--out", str(tmp_path / "run")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("smdob: metrics.tail: unknown key"), r.stderr
    assert "Traceback" not in r.stderr + r.stdout


SUMMARY_KEYS = {
    "stable",
    "tracking_rms_tail",
    "tracking_max_tail",
    "velocity_rms_tail",
    "unmatched_estimation_rms_tail",
    "saturation_fraction",
    "rate_hz",
    "duration_s",
    "wall_s",
}


def test_cli_good_sim_writes_summary_and_trajectories(tmp_path, capsys):
    out = tmp_path / "run"
    argv = [
        "sim",
        str(PAPER),
        "--set",
        "duration_s=1",
        "--set",
        "metrics.tail_s=0.5",
        "--no-figures",
        "--out",
        str(out),
    ]
    assert cli.main(argv) == 0
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert SUMMARY_KEYS <= set(summary), SUMMARY_KEYS - set(summary)
    assert summary["stable"] is True
    assert summary["rate_hz"] == 1000.0 and summary["duration_s"] == 1.0
    assert summary["wall_s"] > 0
    for key in (
        "tracking_rms_tail",
        "tracking_max_tail",
        "velocity_rms_tail",
        "unmatched_estimation_rms_tail",
        "saturation_fraction",
    ):
        assert isinstance(summary[key], float) and np.isfinite(summary[key]), key
    assert 0.0 <= summary["saturation_fraction"] <= 1.0
    assert summary["tracking_rms_tail"] <= summary["tracking_max_tail"]
    with np.load(out / "trajectories.npz") as tr:
        assert tr["x"].shape == (1001, 4, 1) and tr["vr"].shape == (1000, 4, 1)
        assert np.all(np.isfinite(tr["x"]))
        np.testing.assert_array_equal(tr["t"], np.arange(1001) / 1000.0)
    assert not list(out.glob("*.png"))  # --no-figures


def test_cli_lemma2_violation_is_a_warning_line_and_the_run_goes_on(tmp_path, capsys):
    out = tmp_path / "run"
    argv = [
        "sim",
        str(PAPER),
        *[a for s in SHORT for a in ("--set", s)],
        "--set",
        "controller.rate_bound_x=100",
        "--no-figures",
        "--out",
        str(out),
    ]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    warn = [ln for ln in err.splitlines() if ln.startswith("smdob: warning: ")]
    assert any("controller.rho2 = 5 < 1.5 sqrt(C) = 15 for C = 100" in ln for ln in warn), err
    assert any("controller.rho3 = 5 < 1.1 C = 110 for C = 100" in ln for ln in warn), err
    assert (out / "summary.json").exists()


def test_cli_out_path_that_is_a_file_is_a_clean_error(tmp_path):
    blocker = tmp_path / "taken"
    blocker.write_text("", encoding="utf-8")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "smdob.cli",
            "sim",
            str(PAPER),
            "--set",
            "duration_s=0.05",
            "--set",
            "metrics.tail_s=0.01",
            "--no-figures",
            "--out",
            str(blocker),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.startswith("smdob: ") and str(blocker) in r.stderr


BAD_CONFIG = {  # class of error -> (--set, what the message must name)
    "unknown key": ("controller.gain=3", "controller.gain"),
    "wrong type": ('controller.k="fast"', "controller.k"),
    "wrong shape": ("plant.x0=[[1.0, 2.0], [3.0]]", "plant.x0"),
    "non-finite": ("controller.eta=nan", "controller.eta"),
    "unreachable": ("graph.pinning=[0.0, 0.0, 0.0, 0.0]", "graph"),
    "Remark 5": ("controller.rho1=0.5", "controller.rho1"),
    "bad network": ("network.default.loss=2.0", "network.default"),
    "bad stale policy": ("controller.stale_timeout_s=-1", "controller.stale_timeout_s"),
}
ENTRY_POINTS = {
    "sim": ["sim", str(PAPER), "--no-figures"],
    "sweep": ["sweep", str(PAPER), "--seeds", "1", "--no-figures"],
    "run": ["run", str(PAPER), "--no-figures"],
    "plant": ["plant", str(PAPER)],
    "controller": ["controller", str(PAPER), "--agent", "1"],
}


@pytest.mark.parametrize("command", sorted(ENTRY_POINTS))
@pytest.mark.parametrize("case", sorted(BAD_CONFIG))
def test_every_command_refuses_every_class_of_bad_scenario_in_one_line(case, command, tmp_path, capsys):
    """Issue 5: a one-line message naming the key, exit status 2, and nothing started or written."""
    assignment, key = BAD_CONFIG[case]
    argv = [*ENTRY_POINTS[command], "--set", assignment]
    if command in ("sim", "sweep", "run"):
        argv += ["--out", str(tmp_path / "out")]
    assert cli.main(argv) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("smdob: ") and key in lines[0], err
    assert "Traceback" not in out + err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf"])
def test_run_refuses_a_ready_timeout_that_is_not_a_positive_number_in_one_line(value, tmp_path, capsys):
    assert cli.main(["run", str(PAPER), "--ready-timeout", value, "--out", str(tmp_path / "out")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("smdob: --ready-timeout: expected a positive number"), lines
    assert not (tmp_path / "out").exists()


def test_the_demo_picks_the_highest_rate_a_host_holds_and_says_why(capsys):
    """Issue 10: 200 Hz on 2 cores (where 500 Hz and 1 kHz miss 11-57 % of their deadlines),
    1 kHz from 5 cores; the message names the rate and the CPU it needs."""
    from smdob.cli import demo_rate

    assert demo_rate(2) == 200.0
    assert "200 Hz" in capsys.readouterr().err
    assert demo_rate(1, say=False) == 100.0
    assert demo_rate(3, say=False) == 500.0
    assert demo_rate(5, say=False) == 1000.0
