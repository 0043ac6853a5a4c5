"""Output-error identification (core/output_error.py): sensitivities, the fit, its bounds.

The acceptance is over N seeded flights of Table 1 (the ratio model, the filter's default
start): the mean NEES of the parameter vector against the corrected Cramer-Rao bounds within its
two-sided 95% chi-square band for N runs (montecarlo.band), the mean Cm_alpha/CN_alpha error
within its own 95% band (1.96 sd / sqrt N: the bias consistent with zero), and, noise-free,
the fit's own error (what no N can average away: integration and model error) within the 0.05%
asked of Cm_alpha.
"""

import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import CASE_FILE, ESTIMATOR_FILE

from reentry_estimator.core import output_error as oe
from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.estimator import Estimator, flight_samples
from reentry_estimator.core.montecarlo import band, is_ratio, true_values
from reentry_estimator.core.params import load_params
from reentry_estimator.core.truth import simulate

N = 40  # flights in the ensemble: a fit of a 2 s flight takes ~0.2 s here


def setup(model="ratio"):
    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    params["estimator.model"] = model
    return read_case(params), read_estimator(params)


def truth_of(fit, flight, model):
    """The estimated parameters' truth as their states hold them (ratios for the ratio model)."""
    tv = true_values(flight)
    return np.array(
        [
            tv[n][0] / tv["cn_alpha"][0] if is_ratio(model, n) else tv[n][0] / s
            for n, s in zip(fit.layout.names, fit.layout.scales)
        ]
    )


@pytest.mark.parametrize("compiled", (True, False))
def test_sensitivities_are_the_derivatives_of_the_outputs(compiled):
    """S = H Phi...Phi against central differences of the simulated outputs, step 1e-6 of each
    value (1e-6 absolute where it is 0): the truncation error of the difference is ~1e-12 of
    the output's curvature, far below the 1e-5 asked; both paths give the same outputs."""
    case, cfg = setup()
    samples = flight_samples(simulate(case))[:40]
    est = Estimator(cfg)
    x0 = np.array(est.initial(samples[0])[0])
    sim = oe.Simulator(est.model, samples, cfg.substeps, cfg.sigma_attitude, compiled)
    jumps = [(20, est.model.state_names.index("ln_g_rate"), 0.01)]
    _Z, Y, S = sim.run(x0, jumps)
    names = est.model.state_names
    for name in ("u", "w", "q", "ln_g", "ln_g_rate", "cx_ratio", "cm_alpha_ratio", "cm_q_ratio", "bias_az", "jump"):
        h = 1e-6 if name == "jump" else 1e-6 * max(abs(x0[names.index(name)]), 1.0)
        plus, minus = x0.copy(), x0.copy()
        jp, jm = list(jumps), list(jumps)
        if name == "jump":
            jp, jm, col = [(20, jumps[0][1], 0.01 + h)], [(20, jumps[0][1], 0.01 - h)], len(names)
        else:
            col = names.index(name)
            plus[col] += h
            minus[col] -= h
        fd = (sim.run(plus, jp)[1] - sim.run(minus, jm)[1]) / (2 * h)
        assert np.max(np.abs(fd - S[:, :, col])) <= 1e-5 * np.max(np.abs(S[:, :, col])), name
    other = oe.Simulator(est.model, samples, cfg.substeps, cfg.sigma_attitude, not compiled).run(x0, jumps)
    np.testing.assert_allclose(other[1], Y, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("model", ("ratio", "kelsey"))
def test_noise_free_fit_within_the_accuracy_asked(model):
    """With the noise a millionth of its variance, what is left of the Cm_alpha error is the
    fit's own (the integrator, ln G piecewise linear): within 0.05% of Cm_alpha."""
    case, cfg = setup(model)
    flight = simulate(case.scaled_noise(1e-6))
    fit = oe.fit(cfg, flight_samples(flight))
    assert fit.converged, fit.reason
    j = fit.layout.names.index("cm_alpha")
    truth = true_values(flight)["cm_alpha"][0]
    assert abs(fit.values[j] - truth) < 5e-4 * abs(truth)


@pytest.fixture(scope="module")
def ensemble():
    """N seeded flights fitted: (errors, raw covariances, corrected covariances, names, fits' cm_alpha truth)."""
    case, cfg = setup()
    errors, raw, corrected = [], [], []
    for seed in range(1, N + 1):
        flight = simulate(replace(case, seed=seed))
        fit = oe.fit(cfg, flight_samples(flight))
        assert fit.converged, f"seed {seed}: {fit.reason}"
        idx = list(fit.layout.index)
        errors.append(fit.theta[idx] - truth_of(fit, flight, "ratio"))
        raw.append(fit.covariance[np.ix_(idx, idx)])
        corrected.append(fit.covariance_corrected[np.ix_(idx, idx)])
    return np.array(errors), np.array(raw), np.array(corrected), fit.layout.names


def mean_nees(errors, covariances):
    return float(np.mean(np.einsum("ki,ki->k", errors, np.linalg.solve(covariances, errors[:, :, None])[:, :, 0])))


def test_ensemble_nees_against_the_corrected_bounds(ensemble):
    errors, _raw, corrected, names = ensemble
    p = errors.shape[1]
    lo, hi = band(N, N * p)
    assert lo < mean_nees(errors, corrected) < hi
    lo1, hi1 = band(N, N)
    j = names.index("cm_alpha")
    assert lo1 < mean_nees(errors[:, [j]], corrected[:, [j]][:, :, [j]]) < hi1


def test_ensemble_cm_alpha_unbiased(ensemble):
    errors, _, _, names = ensemble
    e = errors[:, names.index("cm_alpha")]
    assert abs(e.mean()) < 1.96 * e.std(ddof=1) / math.sqrt(N)


def test_coloured_correction():
    """On a constant sensitivity (a bias; R = 1, S = 1, M = N), the variance of the residuals'
    mean: white, the white one's (lag 0 alone, M^-1 itself, unless a lag falls outside its 95%
    band by chance; then a term of sampling error ~2/sqrt(N) = 3%); AR(1) of coefficient a,
    (1 + a) / (1 - a) times it, which the correction recovers to within its sampling error."""
    rng = np.random.default_rng(5)
    N, a = 4000, 0.6
    W = np.ones((N, 1, 1))  # R = 1, S = 1: M = N
    Minv = np.array([[1.0 / N]])
    white = rng.standard_normal((N, 1))
    assert oe.coloured(W, white, Minv)[0, 0] * N == pytest.approx(1.0, rel=0.1)
    e = rng.standard_normal(N) * math.sqrt(1 - a * a)
    v = np.empty(N)
    v[0] = e[0] / math.sqrt(1 - a * a)
    for k in range(1, N):
        v[k] = a * v[k - 1] + e[k]
    ratio = oe.coloured(W, v[:, None], Minv)[0, 0] * N
    assert ratio == pytest.approx((1 + a) / (1 - a), rel=0.2)


def test_bad_records_are_refused_and_non_convergence_says_why():
    case, cfg = setup()
    samples = flight_samples(simulate(case))
    with pytest.raises(oe.IdentificationError, match="not after the one before it"):
        oe.fit(cfg, [samples[0], samples[2], samples[1]] + samples[3:])
    with pytest.raises(oe.IdentificationError, match="needs a record of two"):
        oe.Simulator(Estimator(cfg).model, samples[:1], cfg.substeps, cfg.sigma_attitude)
    fit = oe.fit(cfg, samples, max_iterations=1)
    assert not fit.converged and "not converged in 1 iterations" in fit.reason


@pytest.mark.parametrize("model", ("ratio", "kelsey"))
def test_a_model_that_cannot_follow_the_flight_is_no_good_fit(model):
    """Truth in the 1976 atmosphere: the ratio model has no atmosphere and fits it as any flight
    (no output beyond its noise: a false alarm of 0.1%); the K-model's assumed density (Eq. 7)
    is wrong, its fit converges, but the velocities and lateral accelerations are left far above
    their noise, and named. A wrong known Cx (half the truth's) in either model: named too (the
    ratio model's v and w at 130 and 220 times their noise variance, its Cm_alpha 49% off; the
    K-model's u and a_x)."""
    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    params.update({"estimator.model": model, "environment.atmosphere": "us1976"})
    fit = oe.fit(read_estimator(params), flight_samples(simulate(read_case(params))))
    assert fit.converged, fit.reason
    if model == "ratio":
        assert fit.unexplained == ()
    else:
        assert {"v", "w", "a_y", "a_z"} <= set(fit.unexplained)
    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    params.update(
        {
            "estimator.model": model,
            "known.cx": -0.03,
            "estimator.parameters": ["cl", "cm_alpha", "cm_q", "bias_ax", "bias_ay", "bias_az"],
        }
    )
    fit = oe.fit(read_estimator(params), flight_samples(simulate(read_case(params))))
    assert set(fit.unexplained) == ({"v", "w"} if model == "ratio" else {"u", "a_x"})


ALL_PARAMETERS = ["cx", "cl", "cm_alpha", "cm_q", "cm_0", "cm_alpha3", "bias_ax", "bias_ay", "bias_az"]


@pytest.mark.parametrize("model", ("ratio", "kelsey"))
@pytest.mark.parametrize(
    "override",
    (
        {"estimator.measurements": "imu"},
        {"noise.specific_force_bias": [0.1, -0.05, 0.08]},
        {"estimator.parameters": ALL_PARAMETERS},
    ),
    ids=("imu_alone", "accelerometer_bias", "every_parameter"),
)
def test_imu_alone_biases_and_the_nonlinear_terms(model, override):
    """The IMU-only measurement model, accelerometer biases the filter starts at 0, and the whole
    parameter vector (cm_0, cm_alpha3): one flight each, every parameter within 4 corrected
    bounds of its truth (a false alarm of 6e-5 each, 0.3% over the 48 checks) and every output
    explained."""
    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    params.update({"estimator.model": model, **override})
    flight = simulate(read_case(params))
    fit = oe.fit(read_estimator(params), flight_samples(flight))
    assert fit.converged, fit.reason
    assert fit.unexplained == ()
    idx = list(fit.layout.index)
    z = (fit.theta[idx] - truth_of(fit, flight, model)) / fit.crb_corrected[idx]
    assert np.all(np.abs(z) < 4.0), dict(zip(fit.layout.names, z))


def test_rate_knots_leave_every_step_determined():
    """A record of 1.92 s, 12 spacings of 0.16 s: the last rate step would fall on the last
    sample, where it acts on nothing; it is the last segment's, and the fit is made."""
    case, cfg = setup()
    samples = flight_samples(simulate(case))[:97]
    model = Estimator(cfg).model
    t = [(s.stamp - samples[0].stamp) * 1e-9 for s in samples]
    knots = oe.rate_knots(model, t)
    assert [round(t[k], 3) for k, _ in knots] == [round(0.16 * j, 3) for j in range(1, 12)]
    assert oe.fit(cfg, samples).converged
