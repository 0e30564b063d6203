"""The followers' hardware model (issue 33): [sensors] and [actuators], the same in every engine."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest
from compare import assert_refused_in_one_line, assert_same_runs

from plant_sim.hardware import ActuatorModel, SensorModel, unit_noise
from smdob import cli
from smdob.scenario import build_plant, load
from smdob.sim.network import simulate_network, simulate_network_reference
from smdob.sim.runner import simulate

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
HARDWARE = ROOT / "scenarios" / "hardware.toml"
MODEL = [
    "sensors.noise.x=1e-3",
    "sensors.noise.v=1e-2",
    "sensors.quantum.x=1e-3",
    "sensors.bias.v=0.01",
    "sensors.delay=2",
    "sensors.seed=4",
    "actuators.lag_s=0.01",
    "actuators.rate_limit=500.0",
    "actuators.dead_band=0.01",
]


# ------------------------------------------------------------------ the scenario keys
@pytest.mark.parametrize(
    "setting, key",
    [
        ("sensors.noise.x=-1e-3", "sensors.noise.x"),
        ("sensors.quantum.x=0", "sensors.quantum.x"),
        ("sensors.quantum.v=-1.0", "sensors.quantum.v"),
        ("actuators.lag_s=inf", "actuators.lag_s"),
        ("actuators.lag_s=nan", "actuators.lag_s"),
        ("actuators.lag_s=-0.01", "actuators.lag_s"),
        ("actuators.rate_limit=0", "actuators.rate_limit"),
        ("actuators.dead_band=-1", "actuators.dead_band"),
        ("sensors.delay=-1", "sensors.delay"),
        ("sensors.delay=1.5", "sensors.delay"),
        ("sensors.kind=laplace", "sensors.kind"),
        ("sensors.noise.z=1", "sensors.noise.z"),
        ("sensors.gain=1", "sensors.gain"),
        ("actuators.noise=1", "actuators.noise"),
        ("sensors.noise.x=[1e-3, 1e-3]", "sensors.noise.x"),
        ("sensors.noise.x={uniform = [-1.0, 1.0], seed = 1}", "sensors.noise.x"),
        ("sensors.noise.x={uniform = [0.0, 1.0]}", "sensors.noise.x.seed"),
    ],
)
def test_a_bad_hardware_value_is_one_line_naming_its_key_and_status_2(setting, key, capsys):
    assert_refused_in_one_line(PAPER, setting, key, capsys)


def test_per_agent_values_and_seeded_draws_are_read_as_the_plant_takes_them():
    sc = load(
        PAPER,
        [
            "sensors.noise.x=[0.0, 1e-3, 2e-3, 3e-3]",
            "sensors.noise.v={uniform = [1e-3, 1e-2], seed = 5}",
            "actuators.lag_s={uniform = [0.005, 0.02], seed = 6}",
        ],
    )
    s, a = sc.plant.sensors, sc.plant.actuators
    assert s.noise["x"].ravel().tolist() == [0.0, 1e-3, 2e-3, 3e-3]
    again = load(PAPER, ["sensors.noise.v={uniform = [1e-3, 1e-2], seed = 5}"]).plant.sensors
    assert np.array_equal(s.noise["v"], again.noise["v"]) and s.noise["v"].shape == (4, 1)
    assert np.all((a.lag_s >= 0.005) & (a.lag_s <= 0.02)) and np.unique(a.lag_s).size == 4


def test_without_the_tables_the_plant_is_ideal():
    sc = load(PAPER)
    assert sc.plant.sensors is None and sc.plant.actuators is None
    plant = build_plant(sc)
    x, v = plant.measured()
    assert np.shares_memory(x, plant.y) and np.array_equal(x, plant.x) and np.array_equal(v, plant.v)


# ------------------------------------------------------------------ the sensor
def test_the_noise_is_a_function_of_agent_and_tick_alone():
    ticks = np.arange(5000, dtype=np.int64)
    full = unit_noise("gaussian", 3, "x", ticks, 4, 2)
    part = unit_noise("gaussian", 3, "x", ticks[1234:1300], 4, 2)
    assert np.array_equal(full[1234:1300], part)
    assert not np.array_equal(full, unit_noise("gaussian", 4, "x", ticks, 4, 2))
    assert not np.array_equal(full, unit_noise("gaussian", 3, "v", ticks, 4, 2))
    # unit moments, no correlation between neighbouring ticks or agents
    assert abs(full.mean()) < 0.02 and abs(full.std() - 1) < 0.02
    assert abs(np.corrcoef(full[1:, 0, 0], full[:-1, 0, 0])[0, 1]) < 0.05
    assert abs(np.corrcoef(full[:, 0, 0], full[:, 1, 0])[0, 1]) < 0.05
    u = unit_noise("uniform", 3, "x", ticks, 4, 2)
    assert u.min() >= -1 and u.max() <= 1 and abs(u.std() - 1 / np.sqrt(3)) < 0.01


def test_the_plants_chunking_changes_no_reading():
    sc = load(PAPER, MODEL)

    def readings(chunk):
        plant = build_plant(sc)
        plant.sensors._chunk = chunk
        out = []
        for _ in range(300):
            out.append(np.stack(plant.measured()).copy())
            plant.step(np.ones((4, 1)))
        return np.array(out)

    assert np.array_equal(readings(2048), readings(7))


def test_a_reading_is_the_delayed_state_biased_and_rounded():
    sc = load(PAPER, ["sensors.quantum.x=0.01", "sensors.bias.v=0.5", "sensors.delay=3"])
    plant = build_plant(sc)
    states = []
    for k in range(20):
        states.append(plant.y.copy())
        xm, vm = plant.measured()
        past = states[max(k - 3, 0)]
        assert np.array_equal(xm, np.round(past[0] / 0.01) * 0.01)
        assert np.array_equal(vm, past[1] + 0.5)
        plant.step(np.full((4, 1), 3.0))
    assert np.allclose(np.round(xm / 0.01), xm / 0.01, atol=1e-9)


def test_the_readings_error_is_the_noise_asked_for_and_at_most_half_a_count():
    sc = load(PAPER, ["sensors.noise.x=[1e-3, 2e-3, 3e-3, 4e-3]", "sensors.quantum.v=0.01", "sensors.seed=9"])
    plant, ex, ev = build_plant(sc), [], []
    for _ in range(3000):
        xm, vm = plant.measured()
        ex.append(xm - plant.x)
        ev.append(vm - plant.v)
        plant.step(np.zeros((4, 1)))
    ex, ev = np.array(ex)[:, :, 0], np.array(ev)[:, :, 0]
    assert np.allclose(ex.std(axis=0), [1e-3, 2e-3, 3e-3, 4e-3], rtol=0.05) and np.abs(ex.mean(axis=0)).max() < 2e-4
    assert np.abs(ev).max() <= 0.005 + 1e-12 and np.abs(ev).max() > 0.004


def test_ticks_no_one_read_stay_in_the_delay_line():
    """The plant process integrates the periods of a stall without reading them."""
    sc = load(PAPER, ["sensors.delay=2"])
    plant, states = build_plant(sc), []
    for _ in range(6):
        states.append(plant.y.copy())
        plant.step(np.full((4, 1), 1.0))
    assert np.array_equal(np.stack(plant.measured()), states[4])


def test_uniform_noise_stays_within_its_half_width():
    model = SensorModel(kind="uniform", noise={"x": 1e-3, "v": 2e-3}, seed=1)
    y = np.zeros((2, 3, 1))
    s = model.start(y, chunk=64)
    got = np.array([s.measure(k, y).copy() for k in range(500)])
    assert np.abs(got[:, 0]).max() <= 1e-3 and np.abs(got[:, 1]).max() <= 2e-3
    assert np.abs(got[:, 0]).max() > 0.9e-3


# ------------------------------------------------------------------ the drive
def test_the_drive_applies_dead_band_then_rate_limit_then_lag():
    h = 1e-3
    a = ActuatorModel(lag_s=0.0, dead_band=0.5).start((1, 1), 1 / h)
    assert a.apply(np.array([[0.4]]))[0, 0] == 0.0 and a.apply(np.array([[-2.0]]))[0, 0] == -1.5
    a = ActuatorModel(rate_limit=100.0).start((1, 1), 1 / h)
    assert [round(a.apply(np.array([[1.0]]))[0, 0], 12) for _ in range(3)] == [0.1, 0.2, 0.3]
    a = ActuatorModel(lag_s=0.01).start((1, 1), 1 / h)
    u = [a.apply(np.array([[1.0]]))[0, 0] for _ in range(10)]
    assert np.allclose(u, 1 - np.exp(-h * np.arange(1, 11) / 0.01))  # the lag's step response
    # the rate limit acts on the dead band's output, the lag on the rate limit's
    a = ActuatorModel(lag_s=0.01, rate_limit=100.0, dead_band=0.5).start((1, 1), 1 / h)
    first = a.apply(np.array([[0.6]]))[0, 0]
    assert np.isclose(first, (1 - np.exp(-0.1)) * 0.1)
    preview = a.apply(np.array([[5.0]]), commit=False)
    assert np.array_equal(preview, a.apply(np.array([[5.0]])))


def test_the_plant_applies_the_drive_after_the_saturation_of_eq_20():
    sc = load(PAPER, ["actuators.lag_s=0.01"])
    plant = build_plant(sc)
    plant.step(np.full((4, 1), 100.0))  # saturated at u_max = 10, then lagged
    assert np.allclose(plant.u, 10.0 * (1 - np.exp(-0.1)))
    assert np.allclose(plant.applied(np.full((4, 1), 100.0)), plant.u + (10.0 - plant.u) * (1 - np.exp(-0.1)))


# ------------------------------------------------------------------ every engine the same
def test_the_model_changes_the_run_and_the_same_seed_repeats_it():
    a, b = simulate(load(PAPER, ["duration_s=1", *MODEL])), simulate(load(PAPER, ["duration_s=1", *MODEL]))
    assert_same_runs(a, b)
    ideal = simulate(load(PAPER, ["duration_s=1"]))
    assert not np.array_equal(a.x, ideal.x) and np.abs(a.x - ideal.x).max() < 0.5
    other = simulate(load(PAPER, ["duration_s=1", *MODEL, "sensors.seed=5"]))
    assert not np.array_equal(a.x, other.x)


def test_an_ideal_virtual_network_with_the_model_computes_what_smdob_sim_computes():
    sc = load(PAPER, ["duration_s=1.5", "network.seed=3", *MODEL])
    assert_same_runs(simulate(sc), simulate_network(sc)[0])


def test_the_fast_virtual_network_with_the_model_is_the_controllers_own_code():
    sc = load(
        PAPER,
        [
            "duration_s=1.5",
            "network.default.loss=0.3",
            "network.default.delay_ms=7",
            "network.default.jitter_ms=4",
            *MODEL,
        ],
    )
    assert_same_runs(simulate_network(sc)[0], simulate_network_reference(sc))


# ------------------------------------------------------------------ scenarios/hardware.toml
def test_the_hardware_scenario_is_the_paper_on_hardware_and_its_explicit_form_reads_back():
    from smdob.scenario import build
    from smdob.scenario.explicit import explicit_form

    sc = load(HARDWARE, ["duration_s=3"])
    paper = load(PAPER, ["duration_s=3"])
    assert sc.plant.sensors is not None and sc.plant.actuators is not None
    assert np.all((sc.plant.actuators.lag_s >= 0.005) & (sc.plant.actuators.lag_s <= 0.02))
    assert sc.protocol == paper.protocol and np.array_equal(sc.x0, paper.x0)
    back = build(explicit_form(sc))
    assert isinstance(back.raw["actuators"]["lag_s"], list) and isinstance(back.raw["clocks"]["ppm"], list)
    assert np.array_equal(back.clocks.ppm, sc.clocks.ppm) and sc.stale.clock == back.stale.clock == "timer"
    assert_same_runs(simulate(sc), simulate(back))
    tr = simulate(sc)
    assert tr.ticks_run == sc.ticks and np.isfinite(tr.x).all()
    from smdob.results.metrics import summarize

    s = summarize(sc, tr)
    assert s["sensors"]["delay"] == 1 and len(s["actuators"]["lag_s"]) == 4 and s["stable"]
    assert "sensors" not in summarize(paper, simulate(paper))


def test_demo_takes_the_scenario(tmp_path, capsys):
    out = tmp_path / "demo"
    assert cli.main(["demo", "--in-process", "--scenario", str(HARDWARE), "--out", str(out)]) == 0
    assert '"hardware"' in (out / "scenario.json").read_text()


# ------------------------------------------------------------------ smdob sweep --axis
def test_a_sweep_over_the_sensor_noise_writes_its_rows_table_and_threshold(tmp_path, capsys):
    out = tmp_path / "axes"
    argv = ["sweep", str(PAPER), "--set", "duration_s=4", "--set", "metrics.tail_s=2", "--seeds", "2", "--jobs", "1"]
    argv += ["--axis", "sensors.noise.x=0,1e-3,1e-2", "--axis", "controller.scheme=euler,implicit"]
    assert cli.main([*argv, "--out", str(out)]) == 0
    import json

    result = json.loads((out / "axes.json").read_text())
    grid = [r for r in result["rows"] if r["kind"] == "grid"]
    assert len(grid) == 3 * 2 * 2 and {r["controller.scheme"] for r in grid} == {"euler", "implicit"}
    # the seeds are the noise's draws: the noisy runs differ by seed, the noise-free ones do not
    by = {(r["sensors.noise.x"], r["controller.scheme"], r["seed"]): r for r in grid}
    assert by[(0, "implicit", 0)]["tracking_rms_tail"] == by[(0, "implicit", 1)]["tracking_rms_tail"]
    assert by[(1e-2, "implicit", 0)]["tracking_rms_tail"] != by[(1e-2, "implicit", 1)]["tracking_rms_tail"]
    dh = [by[(x, "implicit", 0)]["unmatched_estimation_rms_tail"] for x in (0, 1e-3, 1e-2)]
    assert dh[0] < dh[1] < dh[2]  # the observer passes the noise of x on to its estimate of dh
    knees = [e for e in result["knees"] if e["axis"] == "sensors.noise.x"]
    assert len(knees) == 2 * 2 and {e["others"]["controller.scheme"] for e in knees} == {"euler", "implicit"}
    lim = result["thresholds"]["theorem11:sensors.noise.x"]
    assert lim["others_at"] == {"controller.scheme": "euler"} and lim["largest_good"] is not None
    printed = capsys.readouterr().out
    assert "sensors.noise.x" in printed and "largest tolerable value" in printed
    assert (out / "axis_sensors_noise_x.png").exists() and (out / "heatmap_axes.png").exists()
    assert (out / "axes.csv").read_text().splitlines()[0].startswith("sensors.noise.x,controller.scheme,protocol")


@pytest.mark.parametrize(
    "axis, needle",
    [
        ("sensors.noise.x=0,-1e-3", "--axis sensors.noise.x=-0.001: sensors.noise.x: must be >= 0"),
        ("sensors.quantum.x=0", "sensors.quantum.x: must be > 0"),
        ("sensors.noise.x", "--axis 'sensors.noise.x': expected KEY=V1,V2"),
        ("plant.nonsense=1,2", "plant.nonsense: unknown key"),
    ],
)
def test_a_bad_axis_is_one_line_and_status_2(axis, needle, tmp_path, capsys):
    argv = ["sweep", str(PAPER), "--seeds", "1", "--jobs", "1", "--no-figures", "--out", str(tmp_path / "o")]
    assert cli.main([*argv, "--axis", axis]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
