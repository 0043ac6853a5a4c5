"""core/filter_error.py: the filter-error fit's sensitivities, its bounds over runs, bad records.

The sensitivities are central differences of the filter's innovations; the gradient built from
them must be the whole cost's own (its S terms included), or the modified Newton-Raphson step
points the wrong way near the minimum and the fit finds no descent. The bounds must hold over
runs: the NEES of the vector against them in montecarlo.band for that many runs.
"""

from dataclasses import replace

import numpy as np
import pytest
from conftest import CASE_FILE, ESTIMATOR_FILE

from reentry_estimator.core import filter_error as fe
from reentry_estimator.core import montecarlo
from reentry_estimator.core import output_error as oe
from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.estimator import flight_samples
from reentry_estimator.core.params import load_params
from reentry_estimator.core.truth import simulate


@pytest.fixture(scope="module")
def table1():
    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    case, cfg = read_case(params), read_estimator(params)
    return case, cfg, flight_samples(simulate(case))


def test_the_gradient_is_the_whole_costs_central_difference(table1):
    """The gradient from the innovations' sensitivities (fe.gradient) is the central difference of
    J itself (bound units: J changes by ~1 over a bound), at the fit and a bound off it in every
    parameter. The differences' steps (0.01 and 0.1 bound) leave relative errors of (h / l)^2 for
    innovations nonlinear over l, many bounds, so 1e-3 of the largest component off the fit;
    and at the fit, where the terms of S are all the gradient the innovations' own part leaves
    (0.01-0.02 bound on this flight), 2e-3 bound."""
    _, cfg, samples = table1
    fit = fe.fit(cfg, samples)
    idx = list(fit.layout.index)
    crb = fit.crb[idx]
    inn = fe.Innovations(cfg, samples)
    for offset, tolerance in ((0.0, 2e-3), (1.0, None)):
        theta = fit.theta[idx] + offset * crb * np.where(np.arange(len(idx)) % 2, 1.0, -1.0)
        _, V, S = inn.run(theta)
        g = fe.gradient(V, S, *fe.sensitivities(inn, theta, fe.FD_STEP * crb)) * crb
        fd = []
        for j, h in enumerate(0.1 * crb):
            e = np.zeros(len(idx))
            e[j] = h
            fd.append((fe.cost(*inn.run(theta + e)[1:])[0] - fe.cost(*inn.run(theta - e)[1:])[0]) / (2 * h))
        fd = np.array(fd) * crb
        if tolerance is None:
            tolerance = 1e-3 * np.max(np.abs(g))
            assert tolerance > 1e-3  # a point where the gradient is not nothing
        assert np.max(np.abs(g - fd)) < tolerance, (offset, g, fd)


def test_the_vector_nees_over_runs_is_in_band(table1):
    """8 runs, random initial: the vector's mean NEES against the corrected and the raw bounds in
    the 95% band for 8 x 7 dof, every fit converged."""
    case, cfg, _ = table1
    rows = [oe.run_one(case, cfg, seed, True, fe.fit_run) for seed in range(1, 9)]
    assert all(r["converged"] == 1 for r in rows), [r["reason"] for r in rows]
    (vector,) = [s for s in oe.summarize(rows, cfg.model) if s["parameter"] == "vector"]
    assert vector["nees_corrected_in_band"] and vector["nees_in_band"], vector


def test_a_record_the_filter_cannot_take_is_a_clear_error(table1):
    _, cfg, samples = table1
    with pytest.raises(oe.IdentificationError, match=r"estimator\.form 'paper': filter error fits the flight-form"):
        fe.fit(replace(cfg, form="paper"), samples)
    with pytest.raises(oe.IdentificationError, match="1 sample"):
        fe.fit(cfg, samples[:1])
    backwards = [*samples[:50], replace(samples[50], measured=(-1.0, *samples[50].measured[1:])), *samples[51:]]
    with pytest.raises(oe.IdentificationError, match=r"the filter rejected 1 sample\(s\) .*filter error needs every"):
        fe.fit(cfg, backwards)
    with pytest.raises(oe.IdentificationError, match="initial parameters"):
        fe.fit(cfg, samples, theta0=[0.0])


def test_the_montecarlo_offset_starts_the_held_filter(table1):
    """montecarlo's random initial reaches the held passes: a run's fit is not the config-start fit."""
    case, cfg, _ = table1
    flight = simulate(replace(case, seed=3))
    samples = flight_samples(flight)
    offset = montecarlo.initial_offset(fe.Estimator(cfg), flight, samples[0], 3 + 1_000_000)
    inn, inn0 = fe.Innovations(cfg, samples, offset), fe.Innovations(cfg, samples)
    theta = np.array(inn.parameter0)
    assert not np.array_equal(inn.run(theta)[1], inn0.run(theta)[1])


@pytest.mark.parametrize("model", ["ratio", "kelsey"])
def test_a_pass_holds_the_parameters(table1, model):
    """A pass at the prior (far from the truth: Cl/CN_alpha 0.025 where it is 0) ends with the
    filter's parameters where it started, to 1e-6 prior sigmas (the prior sigma held is
    HELD_SIGMA of it). The ratio model's Cl carried as its product with G moved a prior sigma."""
    _, cfg, samples = table1
    cfg = replace(cfg, model=model)
    inn = fe.Innovations(cfg, samples)
    idx = list(inn.layout.index)
    offset = inn.offset.copy()
    est = fe.Estimator(inn.cfg, initial_offset=offset)
    est.model = inn.model
    last = [e for e in est.run(samples) if e is not None][-1]
    drift = (np.asarray(last.x)[idx] - inn.parameter0) / np.array(fe.Estimator(cfg).parameter_sigma0)
    assert np.max(np.abs(drift)) < 1e-6, drift
