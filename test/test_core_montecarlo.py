"""Monte Carlo consistency of the flight-form filter, and the `montecarlo` command.

The statistical checks, 53 in all: 45 of a mean NEES or NIS within its two-sided chi-square band
for the number of runs (mc.band), and 8 of no run's |Cm_alpha error| / sigma beyond Z_MAX. Each
is run at the level LEVEL that makes their family-wise false-alarm rate FAMILY = 5%: Sidak's
LEVEL = 0.95^(1/53) = 0.99903 per check (the bands at 95% each, and |z| < 4, had given 1 -
0.95^45 x 0.99369^8 = 90.5% had the checks been independent). The seeds are fixed, so the tests
are deterministic: the rate is the probability that a correct filter fails at least one check
on a fresh set of seeds (another N, another seed base, a change that draws the noise in
another order), which is what a failure here must be weighed against. The checks share runs
(the same runs at 0.5, 1 and 2 s), so they are positively correlated and the true family-wise
rate is below 5%. The mean-error bounds (0.1% and 0.3% of Cm_alpha) are accuracy
requirements, not part of that family.
"""

import csv
import math
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import CASE_FILE, ESTIMATOR_FILE
from scipy.stats import chi2, norm

from reentry_estimator import cli
from reentry_estimator.core import montecarlo as mc
from reentry_estimator.core import truth as truth_module
from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.estimator import Estimator, flight_samples
from reentry_estimator.core.flight_models import BIASES, COEFFICIENTS
from reentry_estimator.core.params import load_params
from reentry_estimator.core.truth import simulate

N = 100  # runs per ensemble: about 1.5 s each here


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


FAMILY, CHECKS = 0.05, 53  # the family-wise false-alarm rate, and the checks it covers (docstring)
LEVEL = (1.0 - FAMILY) ** (1.0 / CHECKS)  # Sidak: each check's level
Z_MAX = float(norm.isf(0.5 * (1.0 - LEVEL ** (1.0 / N))))  # all N runs' |z| below it with LEVEL: 4.42


def assert_in_band(s, key, what=""):
    """The mean of ``key`` within its two-sided band at LEVEL for the runs and dof of summary ``s``
    (dof: per run as the summary gives it, else 1)."""
    n = s["n"]
    lo, hi = mc.band(n, n * s.get(key + "_dof", 1), LEVEL)
    assert lo <= s[key] <= hi, f"{what}mean {key} {s[key]:.4f}, band [{lo:.4f}, {hi:.4f}] at t = {s['t_s']} s"


def test_the_family_wise_level_is_sidaks_for_the_checks_counted():
    assert pytest.approx(FAMILY, rel=1e-12) == 1.0 - LEVEL**CHECKS
    assert 4.42 < Z_MAX < 4.43


def test_band_is_the_chi_square_band_for_n_runs():
    """By hand: chi2(20) has 2.5%/97.5% points 9.59078 and 34.1696 (tables); divided by N = 20."""
    lo, hi = mc.band(20, 20)
    assert lo == pytest.approx(9.59078 / 20, rel=1e-5) and hi == pytest.approx(34.1696 / 20, rel=1e-5)
    assert (lo, hi) == pytest.approx(tuple(chi2.ppf([0.025, 0.975], 20) / 20), rel=1e-12)
    lo, hi = mc.band(20, 200)  # 20 runs of a 10-dof NEES
    assert (lo, hi) == pytest.approx(tuple(chi2.ppf([0.025, 0.975], 200) / 20), rel=1e-12)


def test_summary_bands_are_those_for_its_runs(ensemble):
    _model, rows, summary = ensemble
    s = summary["2"]
    assert s["n"] == N and s["runs"] == N
    assert (s["nees_cm_alpha_lo"], s["nees_cm_alpha_hi"]) == pytest.approx(tuple(chi2.ppf([0.025, 0.975], N) / N))
    names = mc.estimated(rows[0])
    d = s["nees_state_dof"]
    assert d == 8 + len(names)  # u v w p q r phi theta and every parameter: ln G has no truth
    assert (s["nees_state_lo"], s["nees_state_hi"]) == pytest.approx(tuple(chi2.ppf([0.025, 0.975], N * d) / N))
    assert (s["nis_lo"], s["nis_hi"]) == pytest.approx(tuple(chi2.ppf([0.025, 0.975], N * s["nis_dof"]) / N))
    assert s["nees_parameters_dof"] == len(names)
    assert (s["nees_parameters_lo"], s["nees_parameters_hi"]) == pytest.approx(
        tuple(chi2.ppf([0.025, 0.975], N * len(names)) / N)
    )
    for p in names:
        assert (s[f"nees_{p}_lo"], s[f"nees_{p}_hi"]) == pytest.approx(tuple(chi2.ppf([0.025, 0.975], N) / N))


def test_summary_parameter_statistics_by_hand(ensemble):
    """Mean error, its standard error (sd / sqrt N) and the share identified, recomputed from the
    rows at 2 s: of the ratio for the ratio model's coefficients, of the value otherwise."""
    model, rows, summary = ensemble
    s = summary["2"]
    at = [r for r in rows if r["k"] == 100]
    for p in mc.estimated(rows[0]):
        value, true = (p + "_ratio", p + "_ratio_true") if model == "ratio" and p in COEFFICIENTS else (p, p + "_true")
        err = np.array([r[value] - r[true] for r in at])
        assert s[p + "_error_mean"] == pytest.approx(err.mean(), rel=1e-12, abs=1e-300)
        assert s[p + "_error_se"] == pytest.approx(err.std(ddof=1) / math.sqrt(N), rel=1e-12)
        assert s[p + "_identified"] == sum(r[p + "_sigma"] < 0.5 * r[p + "_prior_sigma"] for r in at)
        assert s["nees_" + p] == pytest.approx(np.mean([r["nees_" + p] for r in at]), rel=1e-12)
    assert s["converged_beyond_3_sigma"] == sum(r["converged"] and r["nees_cm_alpha"] > 9.0 for r in at)


def case_with_bias(model, **overrides):
    return setup(model, noise__specific_force_bias=[0.1, -0.2, 0.3], **overrides)


def test_truth_states_cover_the_states_with_a_truth():
    for model, suffix in (("ratio", "_ratio"), ("kelsey", "")):
        case, cfg = case_with_bias(model)
        flight = simulate(case)
        est = Estimator(cfg)
        truth, idx = mc.truth_states(est, flight)
        state = est.model.state_names
        names = est.layout.names
        assert [state[i] for i in idx] == [
            "u",
            "v",
            "w",
            "p",
            "q",
            "r",
            "phi",
            "theta",
            *(p if p in BIASES else p + suffix for p in names),
        ]
        assert truth.shape == (len(flight.t), len(idx))
        np.testing.assert_array_equal(truth[:, :8], flight.truth[:, :8])
        true = truth_module.true_coefficients(flight)
        scale = 1.0 if model == "kelsey" else true["cn_alpha"]  # the TRUE CN_alpha
        for j, p in enumerate(names, start=8):
            expected = (
                np.full(len(flight.t), dict(zip(BIASES, (0.1, -0.2, 0.3)))[p]) if p in BIASES else true[p] / scale
            )
            np.testing.assert_allclose(truth[:, j], expected, rtol=1e-15)


def test_true_values_from_the_truth_module_or_the_case(monkeypatch):
    """truth.true_coefficients where it exists (Mach-dependent coefficients), else the case's
    constants, 0 for a term the case's aerodynamics lack; the biases from the case."""
    case, _ = case_with_bias("kelsey")
    flight = simulate(case)
    n = len(flight.t)
    per_sample = {c: np.arange(n, dtype=float) + i for i, c in enumerate(COEFFICIENTS + ("cn_alpha",))}
    monkeypatch.setattr(truth_module, "true_coefficients", lambda f: per_sample, raising=False)
    true = mc.true_values(flight)
    np.testing.assert_array_equal(true["cm_q"], np.arange(n) + 3.0)
    np.testing.assert_array_equal(true["bias_az"], np.full(n, 0.3))
    monkeypatch.delattr(truth_module, "true_coefficients", raising=False)
    aero = SimpleNamespace(cx=-0.06, cn_alpha=4.0, cm_alpha=-0.7, cm_q=-20.0, cl=0.0)  # no cm_0, cm_alpha3
    true = mc.true_values(
        SimpleNamespace(t=flight.t, case=SimpleNamespace(aero=aero, specific_force_bias=(0.1, -0.2, 0.3)))
    )
    assert {c: v[0] for c, v in true.items()} == dict(
        cx=-0.06,
        cn_alpha=4.0,
        cm_alpha=-0.7,
        cm_q=-20.0,
        cl=0.0,
        cm_0=0.0,
        cm_alpha3=0.0,
        bias_ax=0.1,
        bias_ay=-0.2,
        bias_az=0.3,
    )


def test_angle_errors_are_wrapped():
    case, cfg = setup("ratio")
    est = Estimator(cfg)
    truth, idx = mc.truth_states(est, simulate(case))
    x = np.zeros(len(est.model.state_names))
    x[idx] = truth[0]
    x[6] += 2.0 * math.pi + 0.01
    err = mc.state_errors(est, x[None], truth[:1], idx)[0]
    assert err[6] == pytest.approx(0.01) and not np.any(np.delete(err, 6))


def test_rows_carry_every_estimated_parameter():
    """One run of each model with the filter's CN_alpha 10% high: every parameter's columns, the
    ratio model judged on its ratio (over the true CN_alpha), the K-model on the coefficient."""
    for model in ("ratio", "kelsey"):
        case, cfg = case_with_bias(model, known__cn_alpha=4.4)
        rows = mc.run_one(case, cfg, 3, random_initial=True)
        est = Estimator(cfg)
        names = est.layout.names
        assert mc.estimated(rows[0]) == list(names) and len(names) >= 6
        assert set(rows[0]) == set(mc.RUN_COLUMNS + mc.parameter_columns(names))
        r = rows[50]
        for p, prior in zip(names, est.layout.prior_sigmas):
            assert r[p + "_prior_sigma"] == prior
            assert r[p + "_identified"] == int(r[p + "_sigma"] < cfg.identified_fraction * prior)
            if p in COEFFICIENTS:
                assert r[p + "_ratio"] == pytest.approx(r[p] / 4.4, rel=1e-14)
                assert r[p + "_ratio_sigma"] == pytest.approx(r[p + "_sigma"] / 4.4, rel=1e-14)
                assert r[p + "_ratio_true"] == pytest.approx(r[p + "_true"] / case.aero.cn_alpha, rel=1e-14)
            value, true, sigma = (
                (p + "_ratio", p + "_ratio_true", p + "_ratio_sigma")
                if model == "ratio" and p in COEFFICIENTS
                else (p, p + "_true", p + "_sigma")
            )
            assert r["nees_" + p] == pytest.approx(((r[value] - r[true]) / r[sigma]) ** 2, rel=1e-9)
        assert r["nees_parameters_dof"] == len(names) and r["nees_dof"] == 8 + len(names)
        corr = [r[f"corr_{a}_{b}"] for i, a in enumerate(names) for b in names[i + 1 :]]
        assert len(corr) == len(names) * (len(names) - 1) // 2 and all(-1.0 <= c <= 1.0 for c in corr)
        assert r["cm_alpha_true"] == pytest.approx(case.aero.cm_alpha, rel=1e-15)
        assert r["bias_az_true"] == 0.3 and r["cl_true"] == case.aero.cl


def test_a_known_cl_reads_as_its_value_with_no_sigma():
    case, cfg = setup("kelsey", estimator__parameters=["cm_alpha"])
    r = mc.run_one(case, cfg, 1)[10]
    assert (r["cl"], r["cl_sigma"]) == (cfg.cl, 0.0) and r["nees_parameters_dof"] == 1
    assert r["nees_parameters"] == pytest.approx(r["nees_cm_alpha"], rel=1e-12)


def test_cm_alpha_unbiased_at_2s(ensemble):
    model, _, summary = ensemble
    s = summary["2"]
    assert abs(s["cm_alpha_err_mean_pct"]) <= 0.1, f"{model}: mean error {s['cm_alpha_err_mean_pct']:.4f}%"


def test_cm_alpha_nees_in_band_at_2s(ensemble):
    model, _, summary = ensemble
    s = summary["2"]
    assert_in_band(s, "nees_cm_alpha", f"{model}: ")


def test_nis_in_band_at_2s(ensemble):
    model, _, summary = ensemble
    s = summary["2"]
    assert_in_band(s, "nis", f"{model}: ")


@pytest.mark.parametrize("time", ("0.5", "1", "2"))
def test_random_initial_cm_alpha_nees_in_band(random_ensemble, time):
    s = random_ensemble[1][time]
    assert_in_band(s, "nees_cm_alpha")


@pytest.mark.parametrize("time", ("0.5", "1", "2"))
def test_random_initial_state_nees_in_band(random_ensemble, time):
    s = random_ensemble[1][time]
    assert_in_band(s, "nees_state")


@pytest.mark.parametrize("time", ("0.5", "1", "2"))
def test_random_initial_nis_in_band_and_no_run_beyond_z_max(random_ensemble, time):
    s = random_ensemble[1][time]
    assert_in_band(s, "nis")
    assert s["max_abs_z"] < Z_MAX and abs(s["cm_alpha_err_mean_pct"]) <= 0.3


def test_cm_alpha_nees_and_nis_in_band_at_half_and_one_second(ensemble):
    model, _, summary = ensemble
    for time in ("0.5", "1"):
        s = summary[time]
        assert_in_band(s, "nees_cm_alpha", f"{model}: ")
        assert_in_band(s, "nis", f"{model}: ")


def test_no_run_ends_beyond_z_max(ensemble):
    model, _, summary = ensemble
    assert summary["2"]["max_abs_z"] < Z_MAX, model


def test_accelerometer_noise_of_half_a_metre_per_second_squared_per_axis():
    """0.5 m/s^2 on each axis, in the truth and in the filter's R: still unbiased and consistent.
    (At 2 s: Cm_alpha -0.12% (sd 1.4%), NEES 0.83, NIS 8.41, none converged; NEES 2.10 before Cl
    was carried as X_l = (Cl/CN_alpha) G, test_core_acceptance.test_accelerometer_noise_the_filter_is_told.)"""
    case, cfg = setup("ratio", noise__specific_force=0.5, estimator__measurement_sigma__specific_force=0.5)
    rows = mc.run_many(case, cfg, N)
    s = {x["time"]: x for x in mc.summarize(rows, N)}["2"]
    assert abs(s["cm_alpha_err_mean_pct"]) <= 0.3, s["cm_alpha_err_mean_pct"]
    assert_in_band(s, "nees_cm_alpha")
    assert_in_band(s, "nis")


def test_truth_in_the_1976_atmosphere():
    """The ratio model needs no atmosphere: within 0.3%; the K-model, assuming Eq. 7, never converges."""
    n = 30
    for model in ("ratio", "kelsey"):
        case, cfg = setup(model, environment__atmosphere="us1976")
        rows = mc.run_many(case, cfg, n)
        s = {x["time"]: x for x in mc.summarize(rows, n)}["2"]
        if model == "ratio":
            assert abs(s["cm_alpha_err_mean_pct"]) <= 0.3, s
            assert_in_band(s, "nees_cm_alpha")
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


@pytest.mark.parametrize("model", ("ratio", "kelsey"))
def test_the_draw_is_truth_plus_a_cholesky_draw_of_p0(model):
    """Every state with a truth starts at truth + L z (L: Cholesky of P0 over the drawn states);
    ln G gets no draw (the filter takes it from the drawn states); ``own_start`` keeps the filter's
    own initial estimate of those parameters."""
    case, cfg = case_with_bias(model)
    est = Estimator(cfg)
    flight = simulate(case)
    sample = flight_samples(flight)[0]
    x0, P0, _ = est.initial(sample)
    truth, idx = mc.truth_states(est, flight)
    names = est.model.state_names
    kept = [names.index("ln_g")] if model == "ratio" else []
    drawn = [i for i in range(len(x0)) if i not in kept]
    z = np.random.default_rng(7).standard_normal(len(drawn))
    draw = np.zeros(len(x0))
    draw[drawn] = np.linalg.cholesky(P0[np.ix_(drawn, drawn)]).dot(z)
    start = np.array(x0) + mc.initial_offset(est, flight, sample, 7)
    np.testing.assert_allclose(start[idx], truth[0] + draw[idx], rtol=1e-13, atol=1e-15)
    for i in kept:
        assert start[i] == x0[i]
    if model == "ratio":
        i = names.index("ln_g_rate")
        assert start[i] == pytest.approx(x0[i] + draw[i], rel=1e-13)
    own = np.array(x0) + mc.initial_offset(est, flight, sample, 7, own_start=BIASES)
    for b in BIASES:
        assert own[est.model.index[b]] == x0[est.model.index[b]] == 0.0  # the prior, not the truth
    assert own[idx[0]] == start[idx[0]]


def test_a_bias_drawn_around_the_truth_cancels_out():
    """Why own_start exists: with the bias state drawn around the true bias, the innovations are
    those of the unbiased case (the bias enters the measurement linearly), so the K-model's
    estimates are the same to rounding; started from its prior the filter has to find the bias."""
    case, cfg = setup("kelsey")
    plain = mc.run_one(case, cfg, 5, random_initial=True)
    biased_case, _ = setup("kelsey", noise__specific_force_bias=[0.1, 0.1, 0.1])
    drawn = mc.run_one(biased_case, cfg, 5, random_initial=True)
    own = mc.run_one(biased_case, cfg, 5, random_initial=True, own_start=BIASES)
    cma = np.array([[r["cm_alpha"] for r in rs] for rs in (plain, drawn, own)])
    np.testing.assert_allclose(cma[1], cma[0], rtol=1e-9)
    assert np.max(np.abs(cma[2] - cma[0])) > 1e-6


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
    assert header[:11] == [
        "run",
        "seed",
        "model",
        "t_s",
        "cm_alpha",
        "cm_alpha_sigma",
        "cm_alpha_true",
        "cl",
        "cl_sigma",
        "nis",
        "converged",
    ]
    assert {"nis_dof", "nees_cm_alpha", "nees_state", "nees_dof", "tf_s"} <= set(header)
    names = mc.estimated(header)
    assert header[len(mc.RUN_COLUMNS) :] == list(mc.parameter_columns(names)) and "cx_ratio_true" in header
    assert len(rows) == 3 * 101 and {r["run"] for r in rows} == {"1", "2", "3"} and rows[0]["model"] == "kelsey"
    for r in rows:
        values = [
            float(r[c]) for c in ("t_s", "cm_alpha", "cm_alpha_sigma", "cm_alpha_true", "nees_cm_alpha", "nees_state")
        ]
        assert all(math.isfinite(v) for v in values) and r["converged"] in ("0", "1")
        assert math.isfinite(float(r["nis"])) or r["t_s"] == "0.0"  # no update at t = 0
    header, rows = read_csv(tmp_path / "summary.csv")
    assert [r["time"] for r in rows] == ["0.5", "1", "2", "Tf"]
    for key in (
        "cm_alpha_err_mean_pct",
        "nees_cm_alpha",
        "nees_cm_alpha_lo",
        "nees_cm_alpha_hi",
        "nees_state",
        "nis",
        "nis_lo",
        "nis_hi",
        "max_abs_z",
    ):
        assert all(math.isfinite(float(r[key])) for r in rows if r["n"] != "0"), key
    assert float(rows[2]["nees_cm_alpha_lo"]) == pytest.approx(chi2.ppf(0.025, 3) / 3)
    assert header[len(mc.SUMMARY_COLUMNS) :] == list(mc.parameter_summary_columns(names))
    assert all(math.isfinite(float(r["nees_parameters"])) for r in rows if r["n"] != "0")


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--runs", "0"], "--runs 0"),
        (["--runs", "2", "--params-file", "/nonexistent.yaml"], "/nonexistent.yaml"),
    ],
)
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
    assert_in_band(s, "nees_cm_alpha_smoothed")
    assert_in_band(s, "nees_state_smoothed")
    assert all(r["smoothed_sigma_le_filter"] for r in rows)
