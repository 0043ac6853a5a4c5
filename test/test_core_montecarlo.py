"""Monte Carlo consistency of the flight-form filter, and the `montecarlo` command.

The statistical checks use the two-sided 95% chi-square band for the number of runs: with N
runs a consistent filter's mean NEES/NIS falls outside it 5% of the time, so each check is a
fixed-seed regression with a stated false-alarm rate, not a tuned tolerance.
"""

import csv
import math

import numpy as np
import pytest
from scipy.stats import chi2

from reentry_estimator import cli
from reentry_estimator.core import montecarlo as mc
from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.estimator import Estimator, flight_samples
from reentry_estimator.core.params import load_params
from reentry_estimator.core.truth import simulate

from conftest import CASE_FILE, ESTIMATOR_FILE

N = 100          # runs per ensemble: about 5 s each here


def setup(model, **overrides):
    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    params["estimator.model"] = model
    params.update({k.replace("__", "."): v for k, v in overrides.items()})
    return read_case(params), read_estimator(params)


@pytest.fixture(scope="module", params=("ratio", "kelsey"))
def ensemble(request):
    """N runs of the default flight form, config initial estimate: (model, rows, summary by time)."""
    case, cfg = setup(request.param)
    rows = mc.run_many(case, cfg, N)
    return request.param, rows, {s["time"]: s for s in mc.summarize(rows, N)}


@pytest.fixture(scope="module", params=("ratio", "kelsey"))
def random_ensemble(request):
    """N runs started at the truth plus a draw from P0 (the paper's Fig. 6): rows, summary by time."""
    case, cfg = setup(request.param)
    rows = mc.run_many(case, cfg, N, random_initial=True)
    return rows, {s["time"]: s for s in mc.summarize(rows, N)}


def describe(s, key):
    return f"mean {key} {s[key]:.4f}, band [{s[key + '_lo']:.4f}, {s[key + '_hi']:.4f}] at t = {s['t_s']} s"


def test_band_is_the_chi_square_band_for_n_runs():
    """By hand: chi2(20) has 2.5%/97.5% points 9.59078 and 34.1696 (tables); divided by N = 20."""
    lo, hi = mc.band(20, 20)
    assert lo == pytest.approx(9.59078 / 20, rel=1e-5) and hi == pytest.approx(34.1696 / 20, rel=1e-5)
    assert (lo, hi) == pytest.approx(tuple(chi2.ppf([0.025, 0.975], 20) / 20), rel=1e-12)
    lo, hi = mc.band(20, 200)                  # 20 runs of a 10-dof NEES
    assert (lo, hi) == pytest.approx(tuple(chi2.ppf([0.025, 0.975], 200) / 20), rel=1e-12)


def test_summary_bands_are_those_for_its_runs(ensemble):
    model, rows, summary = ensemble
    s = summary["2"]
    assert s["n"] == N and s["runs"] == N
    assert (s["nees_cm_alpha_lo"], s["nees_cm_alpha_hi"]) == pytest.approx(tuple(chi2.ppf([0.025, 0.975], N) / N))
    d = s["nees_state_dof"]
    assert d == 10                     # u v w p q r phi theta and the two coefficients: ln G has no truth
    assert (s["nees_state_lo"], s["nees_state_hi"]) == pytest.approx(tuple(chi2.ppf([0.025, 0.975], N * d) / N))
    assert (s["nis_lo"], s["nis_hi"]) == pytest.approx(tuple(chi2.ppf([0.025, 0.975], N * s["nis_dof"]) / N))


def test_truth_vector_covers_the_states_with_a_truth():
    for model, names in (("ratio", ("cl_ratio", "cm_alpha_ratio")), ("kelsey", ("cl", "cm_alpha"))):
        case, cfg = setup(model)
        flight = simulate(case)
        est = Estimator(cfg)
        truth, idx = mc.truth_vector(est, flight, 10)
        state = est.model.state_names
        assert [state[i] for i in idx] == ["u", "v", "w", "p", "q", "r", "phi", "theta", *names]
        np.testing.assert_array_equal(truth[:8], flight.truth[10, :8])
        scale = 1.0 if model == "kelsey" else case.aero.cn_alpha       # the TRUE CN_alpha
        assert tuple(truth[8:]) == pytest.approx((case.aero.cl / scale, case.aero.cm_alpha / scale))


def test_angle_errors_are_wrapped():
    case, cfg = setup("ratio")
    est = Estimator(cfg)
    truth, idx = mc.truth_vector(est, simulate(case), 0)
    x = np.zeros(len(est.model.state_names))
    x[idx] = truth
    x[6] += 2.0 * math.pi + 0.01
    err = mc.state_errors(est, x[None], truth[None], idx)[0]
    assert err[6] == pytest.approx(0.01) and not np.any(err[[0, 1, 2, 3, 4, 5, 7, 8, 9]])


def test_cm_alpha_unbiased_at_2s(ensemble):
    model, _, summary = ensemble
    s = summary["2"]
    assert abs(s["cm_alpha_err_mean_pct"]) <= 0.1, f"{model}: mean error {s['cm_alpha_err_mean_pct']:.4f}%"


def test_cm_alpha_nees_in_band_at_2s(ensemble):
    model, _, summary = ensemble
    s = summary["2"]
    assert s["nees_cm_alpha_in_band"], f"{model}: {describe(s, 'nees_cm_alpha')}"


def test_nis_in_band_at_2s(ensemble):
    model, _, summary = ensemble
    s = summary["2"]
    assert s["nis_in_band"], f"{model}: {describe(s, 'nis')}"


@pytest.mark.parametrize("time", ("0.5", "1", "2"))
def test_random_initial_cm_alpha_nees_in_band(random_ensemble, time):
    s = random_ensemble[1][time]
    assert s["nees_cm_alpha_in_band"], describe(s, "nees_cm_alpha")


@pytest.mark.parametrize("time", ("0.5", "1", "2"))
def test_random_initial_state_nees_in_band(random_ensemble, time):
    s = random_ensemble[1][time]
    assert s["nees_state_in_band"], describe(s, "nees_state")


@pytest.mark.parametrize("time", ("0.5", "1", "2"))
def test_random_initial_nis_in_band_and_no_run_beyond_4_sigma(random_ensemble, time):
    s = random_ensemble[1][time]
    assert s["nis_in_band"], describe(s, "nis")
    assert s["max_abs_z"] < 4.0 and abs(s["cm_alpha_err_mean_pct"]) <= 0.3


def test_cm_alpha_nees_and_nis_in_band_at_half_and_one_second(ensemble):
    model, _, summary = ensemble
    for time in ("0.5", "1"):
        s = summary[time]
        assert s["nees_cm_alpha_in_band"], f"{model}: {describe(s, 'nees_cm_alpha')}"
        assert s["nis_in_band"], f"{model}: {describe(s, 'nis')}"


def test_no_run_ends_beyond_4_sigma(ensemble):
    model, _, summary = ensemble
    assert summary["2"]["max_abs_z"] < 4.0, model


def test_accelerometer_noise_of_half_a_metre_per_second_squared_per_axis():
    """0.5 m/s^2 on each axis, in the truth and in the filter's R: still unbiased and consistent."""
    case, cfg = setup("ratio", noise__specific_force=0.5, estimator__measurement_sigma__specific_force=0.5)
    rows = mc.run_many(case, cfg, N)
    s = {x["time"]: x for x in mc.summarize(rows, N)}["2"]
    assert abs(s["cm_alpha_err_mean_pct"]) <= 0.3, s["cm_alpha_err_mean_pct"]
    assert s["nees_cm_alpha_in_band"], describe(s, "nees_cm_alpha")
    assert s["nis_in_band"], describe(s, "nis")


def test_truth_in_the_1976_atmosphere():
    """The ratio model needs no atmosphere: within 0.3%; the K-model, assuming Eq. 7, never converges."""
    n = 30
    for model in ("ratio", "kelsey"):
        case, cfg = setup(model, environment__atmosphere="us1976")
        rows = mc.run_many(case, cfg, n)
        s = {x["time"]: x for x in mc.summarize(rows, n)}["2"]
        if model == "ratio":
            assert abs(s["cm_alpha_err_mean_pct"]) <= 0.3 and s["nees_cm_alpha_in_band"], s
            assert s["converged"] == n
        else:
            assert not any(r["converged"] for r in rows), "the K-model certified a wrong answer"


def test_random_initial_draws_from_p0_once_per_seed(random_ensemble):
    """Deterministic per seed (rerunnable), different between seeds, drawn around the truth."""
    rows = random_ensemble[0]
    case, cfg = setup(rows[0]["model"])
    again = mc.run_one(case, cfg, 3, random_initial=True)
    assert [r["cm_alpha"] for r in again] == [r["cm_alpha"] for r in rows if r["run"] == 3]
    first = [r for r in rows if r["t_s"] == 0.0]
    assert len(first) == N and len({r["cm_alpha"] for r in first}) == N
    est = Estimator(cfg)
    flight = simulate(case)
    sample = flight_samples(flight)[0]
    offset = mc.initial_offset(est, flight, sample, 3 + 1_000_000)
    x0, sigma0 = est.initial(sample)
    draw = np.random.default_rng(3 + 1_000_000).standard_normal(len(x0))
    truth, idx = mc.truth_vector(est, flight, 0)
    assert idx[-1] == len(x0) - 1
    assert x0[-1] + offset[-1] == pytest.approx(truth[-1] + sigma0[-1] * draw[-1])
    # Run 3's initial Cm_alpha is that draw, before the first update moved it.
    assert first[2]["run"] == 3


def test_summary_picks_the_nearest_sample_and_each_runs_tf(ensemble):
    _, rows, summary = ensemble
    assert [summary[k]["t_s"] for k in ("0.5", "1", "2")] == pytest.approx([0.5, 1.0, 2.0])
    tfs = [r["tf_s"] for r in rows if r["k"] == 0 and r["tf_s"] is not None]
    s = summary["Tf"]
    assert s["n"] == len(tfs) == s["converged"] and s["t_s"] == pytest.approx(np.mean(tfs))
    short = mc.summarize([r for r in rows if r["t_s"] <= 1.5 + 1e-9], N)
    assert [s["time"] for s in short] == ["0.5", "1", "1.5", "Tf"]


def read_csv(path):
    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    return rows[0], [dict(zip(rows[0], r)) for r in rows[1:]]


def test_cli_montecarlo_writes_its_four_files(tmp_path, capsys):
    assert cli.main(["montecarlo", "--runs", "3", "--out", str(tmp_path), "--model", "kelsey"]) == 0
    out = capsys.readouterr()
    assert "kelsey model, 3 runs" in out.out and "Tf" in out.out and "runs 3/3" in out.err
    for name in ("runs.csv", "summary.csv", "histories.png", "consistency.png"):
        assert (tmp_path / name).stat().st_size > 0
    header, rows = read_csv(tmp_path / "runs.csv")
    assert header[:11] == ["run", "seed", "model", "t_s", "cm_alpha", "cm_alpha_sigma", "cm_alpha_true", "cl",
                           "cl_sigma", "nis", "converged"]
    assert {"nis_dof", "nees_cm_alpha", "nees_state", "nees_dof", "tf_s"} <= set(header)
    assert len(rows) == 3 * 101 and {r["run"] for r in rows} == {"1", "2", "3"} and rows[0]["model"] == "kelsey"
    for r in rows:
        values = [float(r[c]) for c in ("t_s", "cm_alpha", "cm_alpha_sigma", "cm_alpha_true", "nees_cm_alpha",
                                        "nees_state")]
        assert all(math.isfinite(v) for v in values) and r["converged"] in ("0", "1")
        assert math.isfinite(float(r["nis"])) or r["t_s"] == "0.0"       # no update at t = 0
    header, rows = read_csv(tmp_path / "summary.csv")
    assert [r["time"] for r in rows] == ["0.5", "1", "2", "Tf"]
    for key in ("cm_alpha_err_mean_pct", "nees_cm_alpha", "nees_cm_alpha_lo", "nees_cm_alpha_hi", "nees_state",
                "nis", "nis_lo", "nis_hi", "max_abs_z"):
        assert all(math.isfinite(float(r[key])) for r in rows if r["n"] != "0"), key
    assert float(rows[2]["nees_cm_alpha_lo"]) == pytest.approx(chi2.ppf(0.025, 3) / 3)


@pytest.mark.parametrize("argv, message", [
    (["--runs", "0"], "--runs 0"),
    (["--runs", "2", "--params-file", "/nonexistent.yaml"], "/nonexistent.yaml"),
])
def test_cli_montecarlo_errors_exit_2_in_one_line(tmp_path, capsys, argv, message):
    assert cli.main(["montecarlo", "--out", str(tmp_path / "mc"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and err[0].startswith("reentry-estimator: error:")
    assert not (tmp_path / "mc").exists()


@pytest.mark.parametrize("time", ("0.5", "1", "2"))
def test_the_smoother_is_consistent_and_never_less_sure_than_the_filter(random_ensemble, time):
    """The RTS pass over each run: its NEES (Cm_alpha and state) in band; its variance of every
    state at every sample of every run at most the filter's."""
    rows, summary = random_ensemble
    s = summary[time]
    assert s["nees_cm_alpha_smoothed_in_band"], describe(s, "nees_cm_alpha_smoothed")
    assert s["nees_state_smoothed_in_band"], describe(s, "nees_state_smoothed")
    assert all(r["smoothed_sigma_le_filter"] for r in rows)
