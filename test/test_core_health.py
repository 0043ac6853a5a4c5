"""The estimator's health (core/health.py): waiting, converging, converged, diverged, stale.

Fake estimates exercise every level and their precedence; real runs check the NIS limit of
config/estimator.yaml against the Table 1 flight (both models stay under it) and against the
K-model flown through the 1976 atmosphere it does not assume (it climbs far past it).
"""

import math
from dataclasses import replace

import pytest

from reentry_estimator.core.estimator import Estimate, Estimator, flight_samples
from reentry_estimator.core.health import ERROR, OK, WARN, Health
from reentry_estimator.core.params import load_params
from reentry_estimator.core.truth import simulate

from conftest import ESTIMATOR_FILE

MODELS = ("ratio", "kelsey")


def fake(k=10, nis=6.0, converged=False, state=None, parameters=None):
    """A plausible Estimate after k samples of the Table 1 flight (ratio model, CN_alpha = 4)."""
    return Estimate(stamp=k * 20_000_000, t=0.02 * k, k=k,
                    state=state or (3657.0, 1.5, 63.0, 10.0, 0.05, -0.02),
                    parameters=parameters or (0.001, -0.17), parameter_sigmas=(0.01, 0.02),
                    coefficients=(0.004, -0.68), coefficient_sigmas=(0.04, 0.08),
                    eps=(1e-4, -3e-4), convergence_index=0.005 if converged else 0.05,
                    converged=converged, nis=nis)


@pytest.fixture(scope="module")
def diagnostics():
    params = load_params(str(ESTIMATOR_FILE))
    return (params["estimator_node.diagnostics.nis_window"],
            params["estimator_node.diagnostics.nis_limit"])


# Levels from fake estimates.


def test_waiting_before_the_first_estimate():
    h = Health(10, 100.0)
    assert h.last is None and h.nis_mean == 0.0
    assert h.status(False) == (WARN, "waiting for samples")
    level, message = h.status(True)
    assert level == ERROR and "stale" in message


def test_converging_then_converged():
    h = Health(10, 100.0)
    h.update(fake(converged=False))
    assert h.status(False) == (WARN, "converging")
    h.update(fake(k=11, converged=True))
    assert h.status(False) == (OK, "converged")
    assert h.last.k == 11


def test_stale_inputs_are_an_error_even_when_converged():
    h = Health(10, 100.0)
    h.update(fake(converged=True))
    level, message = h.status(True)
    assert level == ERROR and message == "inputs stale: no complete sample recently"
    assert h.status(False)[0] == OK


@pytest.mark.parametrize("where, index, bad", [("state", 0, math.nan), ("state", 5, math.inf),
                                               ("parameters", 1, math.nan), ("parameters", 0, -math.inf)])
def test_a_nonfinite_state_is_an_error_before_anything_else(where, index, bad):
    good = fake(converged=True)
    values = list(getattr(good, where))
    values[index] = bad
    h = Health(3, 100.0)
    h.update(fake(nis=1e6))
    h.update(fake(nis=1e6))
    h.update(replace(good, **{where: tuple(values)}, nis=1e6))   # the NIS window is full and over
    for stale in (False, True):
        assert h.status(stale) == (ERROR, "diverged: the filter state is not finite")


def test_nis_mean_over_the_limit_is_an_error_once_the_window_is_full():
    h = Health(3, 10.0)
    h.update(fake(nis=50.0, converged=True))
    h.update(fake(nis=50.0, converged=True))
    assert h.nis_mean == 50.0
    assert h.status(False) == (OK, "converged")               # two of three: not judged yet
    h.update(fake(nis=50.0, converged=True))
    level, message = h.status(False)
    assert level == ERROR
    assert message == "diverged: mean normalised innovation 50.0 > 10 over 3 samples"
    assert h.status(True)[1].startswith("diverged: mean")     # divergence is reported before staleness


def test_nis_mean_is_a_running_mean_over_the_window_and_the_limit_is_strict():
    h = Health(4, 10.0)
    for nis in (40.0, 0.0, 0.0, 0.0):
        h.update(fake(nis=nis))
    assert h.nis_mean == 10.0                                  # at the limit: not over it
    assert h.status(False) == (WARN, "converging")
    h.update(fake(nis=0.5))                                    # the 40 leaves the window
    assert h.nis_mean == pytest.approx(0.125)
    for nis in (20.0, 20.0, 20.0):
        h.update(fake(nis=nis))
    assert h.nis_mean == pytest.approx(15.125)
    assert h.status(False)[0] == ERROR
    for nis in (1.0, 1.0, 1.0, 1.0):                           # consistent again: recovers
        h.update(fake(nis=nis, converged=True))
    assert h.nis_mean == 1.0 and h.status(False) == (OK, "converged")


# Real runs against the limit of config/estimator.yaml.


def monitored(cfg, flight, model, window, limit):
    """Run the Estimator over the flight with a Health: (levels, full-window NIS means, health)."""
    est = Estimator(replace(cfg, model=model))
    h = Health(window, limit)
    levels, means = [], []
    for sample in flight_samples(flight):
        e = est.add(sample)
        if e is None:
            continue
        h.update(e)
        levels.append(h.status(False)[0])
        if len(h._nis) == window:
            means.append(h.nis_mean)
    assert len(levels) == len(flight.t) - 1
    return levels, means, h


@pytest.fixture(scope="module")
def table1_flight(case):
    return simulate(case)


@pytest.fixture(scope="module")
def us1976_flight(case):
    return simulate(replace(case, atmosphere="us1976"))


def test_the_default_limit_is_far_above_the_consistent_mean(diagnostics):
    window, limit = diagnostics
    assert (window, limit) == (10, 100.0)
    assert limit > 6.0                                          # chi-square with 6 dof: mean 6


@pytest.mark.parametrize("model", MODELS)
def test_table1_flight_stays_healthy_for_both_models(cfg, table1_flight, diagnostics, model):
    """Measured: the full-window mean peaks at 33.6 (ratio) and 33.6 (kelsey), under 100."""
    window, limit = diagnostics
    levels, means, h = monitored(cfg, table1_flight, model, window, limit)
    assert max(means) < limit, max(means)
    assert ERROR not in levels
    assert levels[0] == WARN and h.status(False) == (OK, "converged")


def test_kelsey_model_through_the_1976_atmosphere_diverges(cfg, us1976_flight, diagnostics):
    """Measured: the full-window mean ends at 343.4 (limit 100); it first trips at sample 71."""
    window, limit = diagnostics
    levels, means, h = monitored(cfg, us1976_flight, "kelsey", window, limit)
    assert max(means) > limit, max(means)
    assert h.nis_mean > limit
    level, message = h.status(False)
    assert level == ERROR and message.startswith("diverged: mean normalised innovation")
    assert OK not in levels                                     # never converged either
    assert levels.index(ERROR) >= window - 1                    # judged only once the window is full


def test_ratio_model_needs_no_atmosphere_and_stays_healthy_through_1976(cfg, us1976_flight, diagnostics):
    window, limit = diagnostics
    levels, means, h = monitored(cfg, us1976_flight, "ratio", window, limit)
    assert max(means) < limit, max(means)
    assert ERROR not in levels and h.status(False) == (OK, "converged")
