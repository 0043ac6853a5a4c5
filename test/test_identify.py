"""``reentry-estimator identify``: output error over bags beside the filter and the smoother.

What it writes is the core's: the fit of the samples the bag gives (offline.estimate_bag, the
same stream ``estimate`` steps), the filter's final estimate and the smoother's first; a bag
that cannot be fitted is a row saying why, the others are fitted still; a bad --out is one line
and exit 2, nothing written.
"""

import csv

import pytest
from conftest import CASE_FILE, ESTIMATOR_FILE

from reentry_estimator import cli
from reentry_estimator.core import output_error as oe
from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.estimator import Estimator
from reentry_estimator.core.params import load_params
from reentry_estimator.offline import estimate_bag


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("identify") / "flight"
    assert cli.main(["simulate", "--out", str(path)]) == 0
    return path


def read_rows(path):
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def test_identify_writes_the_cores_fit_beside_the_filter(bag, tmp_path, capsys):
    out = tmp_path / "out"
    missing = tmp_path / "no_such_bag"
    assert cli.main(["identify", str(bag), str(missing), "--out", str(out)]) == 1
    text = capsys.readouterr().out
    good, bad = read_rows(out / "identify.csv")
    assert (out / "flight_fit.png").stat().st_size > 10_000
    assert bad["bag"] == str(missing) and bad["converged"] == "0" and "no such file" in bad["reason"]
    assert "not fitted" in text and "output error converged" in text
    # The core's numbers on the bag's own samples.
    cfg, input_cfg, from_messages = cli.estimate_settings(load_params(str(CASE_FILE), str(ESTIMATOR_FILE)))
    result = estimate_bag(str(bag), cfg, input_cfg, None, from_messages, keep=True, smoothing=True, samples=True)
    run = result.runs[0]
    assert list(run.start) == list(oe.start(cfg, run.samples))  # identify's start, from its own filter run
    fit = oe.fit(cfg, run.samples)
    assert good["converged"] == "1" and good["unexplained"] == "" and int(good["iterations"]) == fit.iterations
    assert int(good["samples"]) == len(run.samples) == 101
    for n, v, s, sc, ev, es in zip(
        fit.parameter_names, fit.values, fit.sigmas, fit.sigmas_corrected, run.last.values, run.last.sigmas
    ):
        assert [float(good[n + c]) for c in ("", "_crb", "_crb_corrected", "_ekf", "_ekf_sigma")] == [v, s, sc, ev, es]
        assert f" {n:<10} " in text
    assert float(good["cm_alpha_rts"]) == run.smoothed[0].coefficients[1]
    assert [float(good[f"{o}_rms"]) for o in fit.outputs] == fit.rms.tolist()
    assert good["phi_rms"] == ""  # no orientation in the bag: not an output


def test_identify_names_a_fit_the_model_cannot_make(tmp_path, capsys):
    """The K-model on a flight in the 1976 atmosphere: converged, and no good fit (exit 1). The
    accelerometer biases' prior (0.1 m/s^2) keeps them from taking up the drag its density law
    gets wrong (the filter's bias_ax goes to -3.6 m/s^2): a_x is named with the lateral outputs."""
    flight, cfg = tmp_path / "us1976", tmp_path / "us1976.yaml"
    cfg.write_text("/**:\n  ros__parameters:\n    environment:\n      atmosphere: us1976\n")
    assert cli.main(["simulate", "--out", str(flight), "--params-file", str(cfg)]) == 0
    assert cli.main(["identify", str(flight), "--model", "kelsey", "--out", str(tmp_path / "out")]) == 1
    assert "NO GOOD FIT: the residuals of v, w, a_x, a_y, a_z exceed" in capsys.readouterr().out
    (row,) = read_rows(tmp_path / "out" / "identify.csv")
    assert row["converged"] == "1" and row["unexplained"] == "v w a_x a_y a_z"


def test_identify_of_a_bad_out_or_form_writes_nothing(bag, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert cli.main(["identify", str(bag), "--out", str(blocker / "out")]) == 2
    assert "is not a folder" in capsys.readouterr().err
    paper = tmp_path / "paper.yaml"
    paper.write_text("/**:\n  ros__parameters:\n    estimator:\n      form: paper\n")
    assert cli.main(["identify", str(bag), "--out", str(tmp_path / "out"), "--params-file", str(paper)]) == 2
    assert "'estimator.form' = 'paper': identify fits the flight-form models" in capsys.readouterr().err
    assert sorted(tmp_path.iterdir()) == [blocker, paper]


def test_montecarlo_output_error_on_dask_equals_serial_and_the_core(tmp_path, capsys):
    """montecarlo --method output-error: identify_runs.csv from one embedded Dask worker is the
    serial one byte for byte, and its rows are the core's run_one (the issue's columns)."""
    common = ["montecarlo", "--method", "output-error", "--runs", "3", "--random-initial"]
    assert cli.main(common + ["--workers", "0", "--out", str(tmp_path / "serial")]) == 0
    assert cli.main(common + ["--workers", "1", "--out", str(tmp_path / "dask")]) == 0
    assert "7 parameters" in capsys.readouterr().out
    serial = (tmp_path / "serial" / "identify_runs.csv").read_bytes()
    assert (tmp_path / "dask" / "identify_runs.csv").read_bytes() == serial
    rows = read_rows(tmp_path / "serial" / "identify_runs.csv")
    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    case, cfg = read_case(params), read_estimator(params)
    for seed, row in zip((1, 2, 3), rows, strict=True):
        core = oe.run_one(case, cfg, seed, random_initial=True)
        for c in (
            "run",
            "seed",
            "model",
            "iterations",
            "converged",
            "cm_alpha",
            "cm_alpha_crb",
            "cm_alpha_crb_corrected",
            "cm_alpha_true",
            "cm_alpha_ratio",
            "cm_alpha_ratio_crb",
            "cm_alpha_ratio_crb_corrected",
            "cm_alpha_ratio_true",
            "bias_ax",
            "bias_ax_crb",
            "nees",
            "nees_corrected",
        ):
            assert row[c] == str(core[c]), c
    summary = read_rows(tmp_path / "serial" / "identify_summary.csv")
    assert [s["parameter"] for s in summary] == list(Estimator(cfg).layout.names) + ["vector"]
    assert float(summary[-1]["nees"]) == pytest.approx(sum(float(r["nees"]) for r in rows) / 3)


def test_batch_output_error_on_dask_equals_serial_and_identify(bag, tmp_path, capsys, monkeypatch):
    """batch --method output-error: identify.csv from one embedded Dask worker is the serial one byte
    for byte, and a fitted bag's row is identify's own (built once, fleet.identify_row; the bag named
    as given, relative here, not as the task sees it); a bag that cannot be read is its row saying
    why, and exit 1; a batch that fits every bag exits 0."""
    monkeypatch.chdir(bag.parent)
    bag, missing = bag.name, "no_such_bag"
    common = ["batch", "--method", "output-error", bag, missing]
    assert cli.main(common + ["--workers", "0", "--out", str(tmp_path / "serial")]) == 1
    assert cli.main(common + ["--workers", "1", "--out", str(tmp_path / "dask")]) == 1
    assert cli.main(["identify", bag, missing, "--out", str(tmp_path / "identify")]) == 1
    text = capsys.readouterr()
    assert "2 bags, 2 fits, 1 not converged, no good fit or not fitted (1 Dask worker at" in text.out
    assert f"FAILED {missing}: " in text.err
    serial = (tmp_path / "serial" / "identify.csv").read_bytes()
    assert (tmp_path / "dask" / "identify.csv").read_bytes() == serial
    good, bad = read_rows(tmp_path / "serial" / "identify.csv")
    assert read_rows(tmp_path / "identify" / "identify.csv")[0] == good and good["bag"] == bag
    assert bad["bag"] == missing and bad["converged"] == "0" and "no such file" in bad["reason"]
    assert sorted(p.name for p in (tmp_path / "serial").iterdir()) == ["identify.csv"]
    assert cli.main(["batch", "--method", "output-error", bag, "--workers", "0", "--out", str(tmp_path / "ok")]) == 0
    assert read_rows(tmp_path / "ok" / "identify.csv") == [good]
