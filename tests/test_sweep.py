"""smdob sweep (issue 4): the grid, its outputs, the thresholds, bad arguments."""

from __future__ import annotations

import csv
import json
import pathlib

import numpy as np
import pytest

from smdob.cli import main

PAPER = pathlib.Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"
# no saturation: with it the actuator, not the network, sets the error up to 20 ms of delay
FAST = ["--set", "duration_s=4", "--set", "metrics.tail_s=2", "--set", "plant.saturation=false"]


@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    rc = main(
        [
            "sweep",
            str(PAPER),
            *FAST,
            "--delay-ms",
            "0,20,40,60",
            "--drop",
            "0,0.3",
            "--seeds",
            "2",
            "--jobs",
            "2",
            "--threshold",
            "0.2",
            "--bisect-steps",
            "4",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    return out


def _grid(out):
    with (out / "results.csv").open() as fh:
        return [r for r in csv.DictReader(fh) if r["kind"] == "grid"]


def test_the_error_grows_with_the_delay(small_sweep):
    rows = _grid(small_sweep)
    assert len(rows) == 4 * 2 * 2
    for drop in ("0.0", "0.3"):
        med = [
            np.median(
                [
                    float(r["tracking_rms_tail"])
                    for r in rows
                    if float(r["delay_ms"]) == d and r["drop"] == drop and r["stable"] == "True"
                ]
            )
            for d in (0, 20, 40, 60)
        ]
        assert all(a < b for a, b in zip(med, med[1:])), (drop, med)
        assert med[-1] > 3 * med[0], (drop, med)


def test_each_row_reports_the_impairment_it_realised(small_sweep):
    for r in _grid(small_sweep):
        assert abs(float(r["realised_loss"]) - float(r["drop"])) < 0.02, r
        assert float(r["realised_delay_p50_ms"]) == pytest.approx(float(r["delay_ms"]), abs=1e-6), r


def test_the_outputs_are_written(small_sweep):
    names = {p.name for p in small_sweep.iterdir()}
    assert {"results.csv", "results.json", "heatmap_theorem11.png", "error_vs_delay.png", "error_vs_drop.png"} <= names
    res = json.loads((small_sweep / "results.json").read_text())
    assert res["runs"] == 16 and res["grid"]["delays"] == [0.0, 20.0, 40.0, 60.0]
    assert {
        "stable",
        "tracking_rms_tail",
        "tracking_max_tail",
        "unmatched_estimation_rms_tail",
        "realised_loss",
        "realised_delay_p50_ms",
    } <= set(res["rows"][0])


def test_the_bisected_delay_threshold_separates_good_from_bad(small_sweep):
    """The threshold lies between the last good and the first bad delay; the bisection
    runs at the boundary are below the threshold and those past it above."""
    res = json.loads((small_sweep / "results.json").read_text())
    lim = res["thresholds"]["theorem11"]
    assert lim["threshold"] == 0.2
    d = lim["max_delay_ms"]
    assert d["bound"] == "bisected" and 20 <= d["value"] < d["first_bad"] <= 60
    bis = [r for r in res["rows"] if r["kind"] == "bisect-delay"]
    assert bis
    for r in bis:
        med = np.median([x["tracking_rms_tail"] for x in bis if x["delay_ms"] == r["delay_ms"]])
        assert (med <= 0.2) == (r["delay_ms"] <= d["value"]), (r["delay_ms"], med)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--drop", "0,1.5"], "--drop"),
        (["--delay-ms", "ten"], "--delay-ms"),
        (["--protocols", "theorem12"], "--protocols"),
        (["--channels", "radio"], "--channels"),
        (["--seeds", "0"], "--seeds"),
        (["--zenoh-points", "10-0.2", "--transport", "zenoh"], "--zenoh-points"),
        (["--set", "controller.stale_policy=forget"], "controller.stale_policy"),
        (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler: only with --executor dask"),
        (["--executor", "dask", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler tcp://127.0.0.1:1: cannot connect"),
    ],
)
def test_bad_arguments_are_one_line_and_status_2(argv, needle, tmp_path, capsys):
    rc = main(
        [
            "sweep",
            str(PAPER),
            *FAST,
            "--delay-ms",
            "0",
            "--drop",
            "0",
            "--seeds",
            "1",
            "--jobs",
            "1",
            "--no-figures",
            "--no-thresholds",
            "--out",
            str(tmp_path),
            *argv,
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0] and "Traceback" not in err[0], err


# ------------------------------------------------------------------ --rates / --schemes
def test_the_rates_sweep_writes_one_row_per_scheme_and_rate_and_implicit_estimates_better(tmp_path, capsys):
    rc = main(
        ["sweep", str(PAPER), "--set", "duration_s=6", "--set", "metrics.tail_s=2", "--rates", "200,100",
         "--schemes", "euler,implicit", "--jobs", "2", "--out", str(tmp_path)]
    )  # fmt: skip
    assert rc == 0
    rows = list(csv.DictReader(open(tmp_path / "rates.csv", encoding="utf-8")))
    assert [(r["scheme"], float(r["rate_hz"])) for r in rows] == [
        ("euler", 100.0), ("euler", 200.0), ("implicit", 100.0), ("implicit", 200.0)
    ]  # fmt: skip
    by = {(r["scheme"], float(r["rate_hz"])): r for r in rows}
    for rate in (100.0, 200.0):
        assert float(by[("implicit", rate)]["dh_estimation_rms"]) < 0.2 * float(
            by[("euler", rate)]["dh_estimation_rms"]
        )
        assert float(by[("implicit", rate)]["step_us"]) > 0
    assert (tmp_path / "error_vs_rate.png").stat().st_size > 10_000
    assert "| implicit | 100 Hz |" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--rates", "100,fast"], "--rates"),
        (["--rates", "0"], "--rates"),
        (["--schemes", "euler,rk4"], "--schemes"),
        (["--schemes", "implicit", "--set", "controller.eso_sign=paper"], "controller.scheme"),
    ],
)
def test_bad_rates_arguments_are_one_line_and_status_2(argv, needle, tmp_path, capsys):
    rc = main(
        ["sweep", str(PAPER), "--set", "duration_s=1", "--jobs", "1", "--no-figures", "--out", str(tmp_path), *argv]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0] and "Traceback" not in err[0], err


def _rows_without_wall_time(out):
    with (out / "results.csv").open() as fh:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(fh)]


def test_the_dask_executor_gives_the_local_pools_results_csv(tmp_path):
    """Issue 12: the same grid on a dask.distributed cluster (a LocalCluster here, attached to
    by its address as a remote scheduler would be) gives the local pool's results.csv, row
    for row, wall time aside."""
    distributed = pytest.importorskip("distributed")
    grid = [*FAST, "--delay-ms", "0,40", "--drop", "0,0.3", "--seeds", "2", "--no-thresholds", "--no-figures"]
    assert main(["sweep", str(PAPER), *grid, "--jobs", "2", "--out", str(tmp_path / "local")]) == 0
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
    ) as cluster:
        argv = ["sweep", str(PAPER), *grid, "--executor", "dask", "--scheduler", cluster.scheduler_address]
        assert main([*argv, "--out", str(tmp_path / "dask")]) == 0
    local, remote = _rows_without_wall_time(tmp_path / "local"), _rows_without_wall_time(tmp_path / "dask")
    assert len(local) == 8 and remote == local
