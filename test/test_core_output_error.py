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
from reentry_estimator.core.montecarlo import band, is_ratio, true_ln_g, true_values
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
    the output's curvature, far below the 1e-5 asked; both paths give the same outputs. The
    ln G rate spline with knots (a 0.2 s segment: knots at 0.2 and 0.4 s of the 0.78 s)."""
    case, cfg = setup()
    samples = flight_samples(simulate(case))[:40]
    est = Estimator(cfg)
    x0 = np.array(est.initial(samples[0])[0])
    sim = oe.Simulator(est.model, samples, cfg.substeps, cfg.sigma_attitude, compiled)
    i, B, knots = oe.rate_basis(est.model, sim.t, segment=0.2)
    assert knots == pytest.approx((0.2, 0.4))
    c = np.array([0.01, -0.02, 0.03, -0.01])
    _Z, Y, S = sim.run(x0, (i, B, c))
    names = est.model.state_names
    n = len(names)
    for name in ("u", "w", "q", "ln_g", "ln_g_rate", "cx_ratio", "cm_alpha_ratio", "cm_q_ratio", "bias_az", 1, 3):
        plus, minus, cp, cm = x0.copy(), x0.copy(), c.copy(), c.copy()
        if isinstance(name, int):  # a spline coefficient
            h, col = 1e-6, n + name
            cp[name] += h
            cm[name] -= h
        else:
            col = names.index(name)
            h = 1e-6 * max(abs(x0[col]), 1.0)
            plus[col] += h
            minus[col] -= h
        fd = (sim.run(plus, (i, B, cp))[1] - sim.run(minus, (i, B, cm))[1]) / (2 * h)
        assert np.max(np.abs(fd - S[:, :, col])) <= 1e-5 * np.max(np.abs(S[:, :, col])), name
    other = oe.Simulator(est.model, samples, cfg.substeps, cfg.sigma_attitude, not compiled).run(x0, (i, B, c))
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


def test_the_filters_sigma_is_no_smaller_than_the_bound(ensemble):
    """Efficiency: the filter and the fit carry the same prior and the same model, but for the
    filter's process noise (which only widens its sigma) and ln G's shape (a random-walk rate
    against a cubic): the filter's final sigma over the mean bound (the bounds' mean square
    over N flights: R's sampling error, ~sqrt(2/N) per output on one flight, averages out to
    ~2%) is at least 0.95 for every parameter (below it the fit has lost information the
    filter has: Cm_q's was 0.83 with ln G's rate stepped every 0.16 s) and at most 1.10."""
    _, raw, _, names = ensemble
    case, cfg = setup()
    est = Estimator(cfg)
    for _ in est.run(flight_samples(simulate(case))):
        pass
    P = est.model.reported(est.ekf.x, np.array(est.ekf.P))[1]
    idx = list(est.layout.index)
    ratio = np.sqrt(np.diag(P)[idx] / np.mean(np.diagonal(raw, axis1=1, axis2=2), axis=0))
    assert np.all((ratio >= 0.95) & (ratio <= 1.10)), dict(zip(names, ratio.round(3)))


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
    ratio model's v, w, a_y and a_z at 460 to 3400 times their noise variance, its Cm_alpha 82%
    off; the K-model's u and a_x)."""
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
    assert ({"v", "w"} if model == "ratio" else {"u", "a_x"}) <= set(fit.unexplained)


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


def test_the_ln_g_spline_follows_the_truths_ln_g():
    """The truth's ln G over Table 1's 2 s (no knot: one cubic) is within 1e-4 of the spline's
    least-squares fit (RATE_SEGMENT's rule: 0.01% of G, a fifth of the 0.05% asked of
    Cm_alpha); the rate stepped every 0.16 s that it replaced left 2e-4 there. On a 5 s record
    the one knot is at 2 s (the last segment takes what is left, up to two), and a record of
    1.92 s has none."""
    case, cfg = setup()
    flight = simulate(case)
    model = Estimator(cfg).model
    i, B, knots = oe.rate_basis(model, flight.t)
    assert knots == () and i == model.state_names.index("ln_g_rate")
    ln_g = true_ln_g(flight)
    # ln G at sample k: ln G0 + t_k rate0 + the Euler sum of the steps (the filter's rate holds
    # over each interval, taken at its start), a linear model in (ln G0, rate0, coefficients).
    dt = np.diff(flight.t)
    rate = np.cumsum(B, axis=0)[:-1] * dt[:, None]  # each interval's rate beyond rate0, times its length
    basis = np.column_stack([np.ones_like(flight.t), flight.t, np.vstack([0 * B[:1], np.cumsum(rate, axis=0)])])
    coefficients = np.linalg.lstsq(basis, ln_g, rcond=None)[0]
    assert np.max(np.abs(basis.dot(coefficients) - ln_g)) < 1e-4
    assert oe.rate_basis(model, np.arange(251) * 0.02)[2] == (2.0,)
    assert oe.rate_basis(model, np.arange(97) * 0.02)[2] == ()
    assert oe.rate_basis(Estimator(setup("kelsey")[1]).model, flight.t) is None


def test_the_prior_is_a_pseudo_measurement_of_the_parameters():
    """With Cm_q's prior sigma 1e-4 of the record's bound, the fit holds it at the prior (within
    its sigma) and its bound is the prior's (the posterior's information is the prior's less
    1e-8); without the prior the record moves it and bounds it alone."""
    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    params.update({"estimator.initial_sigma.cm_q": 1e-4 * 0.75})  # Cm_q's bound ~0.75 per rad here
    case, cfg = read_case(params), read_estimator(params)
    samples = flight_samples(simulate(case))
    j = Estimator(cfg).layout.names.index("cm_q")
    prior_value = cfg.prior("cm_q")[0]
    held = oe.fit(cfg, samples)
    assert held.converged and held.prior
    assert abs(held.values[j] - prior_value) < 1e-4 * 0.75
    assert held.sigmas[j] == pytest.approx(1e-4 * 0.75, rel=1e-3)
    free = oe.fit(replace(cfg, output_error_prior=False), samples)
    assert free.converged and not free.prior
    assert free.sigmas[j] > 1e3 * held.sigmas[j]
