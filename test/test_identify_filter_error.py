"""``identify``, ``batch`` and ``montecarlo`` with ``--method filter-error``: the core's fit.

identify writes a row per method (output error beside filter error, the method column), plots
the innovations and judges filter error; batch writes identify's filter-error row; montecarlo's
identify_runs.csv from one embedded Dask worker is the serial one byte for byte, its rows the
core's (output_error.run_one with filter_error.fit_run)."""

import csv

import pytest
from conftest import CASE_FILE, ESTIMATOR_FILE

from reentry_estimator import cli
from reentry_estimator.core import filter_error as fe
from reentry_estimator.core import output_error as oe
from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.estimator import Estimator
from reentry_estimator.core.params import load_params
from reentry_estimator.offline import estimate_bag


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("identify_fe") / "flight"
    assert cli.main(["simulate", "--out", str(path)]) == 0
    return path


def read_rows(path):
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def test_identify_and_batch_filter_error_write_the_cores_fit(bag, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    assert cli.main(["identify", str(bag), "--method", "filter-error", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    oe_row, fe_row = read_rows(out / "identify.csv")
    assert (oe_row["method"], fe_row["method"]) == ("output-error", "filter-error")
    assert "filter error converged" in text and "output error beside it: converged" in text
    assert "output error +- CRB (corrected)" in text and "filter error +- CRB (corrected)" in text
    assert "innovations RMS" in text and (out / "flight_fit.png").stat().st_size > 10_000
    assert "identify: 1 fits, 0 not converged or not fitted" in text  # the judged method's, not both rows
    cfg, input_cfg, from_messages = cli.estimate_settings(load_params(str(CASE_FILE), str(ESTIMATOR_FILE)))
    run = estimate_bag(str(bag), cfg, input_cfg, None, from_messages, keep=True, smoothing=True, samples=True).runs[0]
    fit = fe.fit(cfg, run.samples)
    assert fe_row["converged"] == "1" and int(fe_row["iterations"]) == fit.iterations
    for n, v, s, sc in zip(fit.parameter_names, fit.values, fit.sigmas, fit.sigmas_corrected):
        assert [float(fe_row[n + c]) for c in ("", "_crb", "_crb_corrected")] == [v, s, sc]
    assert [float(fe_row[f"{o}_rms"]) for o in fit.outputs] == fit.rms.tolist()
    monkeypatch.chdir(bag.parent)
    assert (
        cli.main(["batch", "--method", "filter-error", bag.name, "--workers", "0", "--out", str(tmp_path / "b")]) == 0
    )
    assert "batch, filter error: 1 bags, 1 fits, 0 not converged" in capsys.readouterr().out
    (row,) = read_rows(tmp_path / "b" / "identify.csv")
    assert {**row, "bag": str(bag)} == fe_row


def test_montecarlo_filter_error_on_dask_equals_serial_and_the_core(tmp_path, capsys):
    common = ["montecarlo", "--method", "filter-error", "--runs", "2", "--random-initial"]
    assert cli.main(common + ["--workers", "0", "--out", str(tmp_path / "serial")]) == 0
    assert cli.main(common + ["--workers", "1", "--out", str(tmp_path / "dask")]) == 0
    assert "Monte Carlo, filter error: ratio model, 2 runs, 0 not converged" in capsys.readouterr().out
    serial = (tmp_path / "serial" / "identify_runs.csv").read_bytes()
    assert (tmp_path / "dask" / "identify_runs.csv").read_bytes() == serial
    rows = read_rows(tmp_path / "serial" / "identify_runs.csv")
    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    case, cfg = read_case(params), read_estimator(params)
    core = oe.run_one(case, cfg, 2, True, fe.fit_run)
    assert list(rows[1]) == list(oe.run_columns(cfg.model, Estimator(cfg).layout.names))
    for c in ("iterations", "converged", "cm_alpha_ratio", "cm_alpha_ratio_crb_corrected", "nees", "nees_corrected"):
        assert rows[1][c] == str(core[c]), c


def test_montecarlo_filter_error_flies_the_truth_only(tmp_path, capsys):
    argv = ["montecarlo", "--method", "filter-error", "--runs", "1", "--engine", "jsbsim", "--out", str(tmp_path)]
    assert cli.main(argv) == 2
    assert "--engine jsbsim: --method filter-error flies the project's truth only" in capsys.readouterr().err
