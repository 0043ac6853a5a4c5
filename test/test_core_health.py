"""The estimator's health (core/health.py): waiting, converging, converged, diverged, stale.

Fake estimates exercise every level and their precedence; the consistency window is checked
against chi-square; real runs check that the flight form stays consistent on the Table 1
flight (over many seeds), while the K-model flown through the 1976 atmosphere it does not
assume, and the paper's form (which neglects gravity), are reported inconsistent and never OK.
"""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from reentry_estimator.core.convergence import ConsistencyWindow
from reentry_estimator.core.estimator import Estimate, Estimator, flight_samples
from reentry_estimator.core.health import ERROR, OK, STALE, WARN, Health, inputs_status
from reentry_estimator.core.parameters import MODELS
from reentry_estimator.core.truth import simulate


def fake(k=10, nis=6.0, converged=False, state=None, parameters=None, consistent=True, excited=True):
    """A plausible Estimate after k samples of the Table 1 flight (ratio model, CN_alpha = 4)."""
    return Estimate(
        stamp=k * 20_000_000,
        t=0.02 * k,
        k=k,
        state=state or (3657.0, 1.5, 63.0, 10.0, 0.05, -0.02),
        parameters=parameters or (0.001, -0.17),
        parameter_sigmas=(0.01, 0.02),
        coefficients=(0.004, -0.68),
        coefficient_sigmas=(0.04, 0.08),
        eps=(1e-4, -3e-4),
        convergence_index=0.005 if converged else 0.05,
        converged=converged,
        nis=nis,
        nis_mean=nis,
        nis_limit=10.0,
        consistent=consistent,
        excited=excited,
    )


# Levels from fake estimates.


def test_waiting_before_the_first_estimate():
    h = Health()
    assert h.last is None and h.nis_mean == 0.0
    assert h.status() == (WARN, "waiting for samples")


def test_converging_holding_then_converged():
    h = Health()
    h.update(fake(converged=False))
    assert h.status() == (WARN, "converging")
    h.update(fake(converged=False, excited=False))
    assert h.status() == (WARN, "holding Cm_alpha: the incidence is not resolved from zero")
    h.update(fake(k=11, converged=True))
    assert h.status() == (OK, "converged")
    assert h.last.k == 11


def test_stale_inputs_are_their_own_status_and_leave_the_verdict():
    """diagnostic_msgs' STALE for the inputs; a flight that ended converged stays OK converged."""
    h = Health()
    h.update(fake(converged=True))
    assert h.status() == (OK, "converged")
    assert inputs_status(True, 0.5) == (STALE, "inputs stale: no complete sample for 0.5 s")
    assert inputs_status(False, 0.5) == (OK, "inputs arriving")


@pytest.mark.parametrize(
    "where, index, bad",
    [("state", 0, math.nan), ("state", 5, math.inf), ("parameters", 1, math.nan), ("parameters", 0, -math.inf)],
)
def test_a_nonfinite_state_is_an_error_before_anything_else(where, index, bad):
    good = fake(converged=True, consistent=False, nis=1e6)
    values = list(getattr(good, where))
    values[index] = bad
    h = Health()
    h.update(replace(good, **{where: tuple(values)}))
    assert h.status() == (ERROR, "diverged: the filter state is not finite")


def test_an_inconsistent_filter_is_an_error_even_if_it_says_converged():
    h = Health()
    h.update(fake(nis=50.0, converged=True, consistent=False))
    level, message = h.status()
    assert level == ERROR and message.startswith("inconsistent: mean normalised innovation 50.0 > 10.0")


def test_a_filter_whose_innovations_have_a_mean_is_an_error_that_says_so():
    h = Health()
    h.update(replace(fake(nis=9.0, consistent=False), nis_limit=12.2, mean_chi2=40.0, mean_limit=27.9))
    level, message = h.status()
    assert level == ERROR and message.startswith(
        "inconsistent: windowed mean of the whitened innovations 40.0 > 27.9 (its chi-square limit)"
    )


def test_consistency_window_limit_is_the_chi_square_quantile_of_its_summed_dof():
    w = ConsistencyWindow(4, 0.999, 0.999)
    for dof in (6, 9, 9):
        w.update(1.0, dof)
        assert w.consistent and not w.full
    assert w.limit == pytest.approx(chi2.ppf(0.999, 24) / 3)  # judged on the dof it has
    w.update(100.0, 8)
    assert w.full and w.mean == pytest.approx(103.0 / 4)
    assert w.limit == pytest.approx(chi2.ppf(0.999, 32) / 4)
    assert not w.consistent
    for _ in range(4):
        w.update(6.0, 6)
    assert w.consistent and w.mean == 6.0


def test_consistency_window_false_alarm_rate_is_the_stated_quantile():
    """Chi-square draws of the right dof trip a 0.99 window about 1% of the time (binomial band)."""
    rng = np.random.default_rng(3)
    w = ConsistencyWindow(1, 0.99, 0.99)
    trips = 0
    n = 20000
    for x in rng.chisquare(9, n):
        w.update(x, 9)
        trips += not w.consistent
    sd = math.sqrt(n * 0.01 * 0.99)
    assert abs(trips - n * 0.01) < 4 * sd, trips


def test_the_mean_innovation_test_false_alarm_rate_is_the_stated_quantile():
    """Whitened innovations N(0, I) of 9 channels trip a 0.99 mean test about 1% of the time,
    counted on windows that do not overlap (so independent: a binomial band)."""
    rng = np.random.default_rng(4)
    w = ConsistencyWindow(4, 0.99, 0.99)
    trips, n = 0, 5000
    for i, white in enumerate(rng.standard_normal((4 * n, 9)), 1):
        w.update(9.0, 9, white)
        trips += i % 4 == 0 and w.mean_chi2 > w.mean_limit
    sd = math.sqrt(n * 0.01 * 0.99)
    assert abs(trips - n * 0.01) < 4 * sd, trips


# Real runs.


def levels_of(cfg, flight, model):
    """Run the Estimator over the flight with a Health: (levels, health)."""
    est = Estimator(replace(cfg, model=model))
    h = Health()
    levels = []
    for e in est.run(flight_samples(flight)):
        if e is None:
            continue
        h.update(e)
        levels.append(h.status()[0])
    assert len(levels) == len(flight.t) - 1 - sum(est.rejected.values())
    return levels, h


@pytest.fixture(scope="module")
def us1976_flight(flight_case):
    return simulate(replace(flight_case, atmosphere="us1976"))


@pytest.mark.parametrize("model", MODELS)
def test_table1_flight_form_stays_consistent_over_many_seeds(flight_cfg, flight_case, model):
    """20 seeds: a consistent filter trips its 0.999 window rarely; each run ends converged."""
    inconsistent = 0
    for seed in range(1, 21):
        levels, h = levels_of(flight_cfg, simulate(replace(flight_case, seed=seed)), model)
        inconsistent += ERROR in levels
        assert levels[0] == WARN and h.status() == (OK, "converged"), (seed, h.status())
    assert inconsistent <= 3, inconsistent


def test_kelsey_model_through_the_1976_atmosphere_is_never_ok(flight_cfg, us1976_flight):
    levels, h = levels_of(flight_cfg, us1976_flight, "kelsey")
    level, message = h.status()
    assert level == ERROR and message.startswith("inconsistent: mean normalised innovation")
    assert OK not in levels and not h.last.converged


def test_the_papers_form_neglecting_gravity_is_reported_inconsistent(cfg, case):
    _levels, h = levels_of(cfg, simulate(case), "ratio")
    assert cfg.form == "paper"
    assert h.status()[0] == ERROR and "inconsistent" in h.status()[1]


def test_ratio_model_needs_no_atmosphere_and_stays_healthy_through_1976(flight_cfg, us1976_flight):
    levels, h = levels_of(flight_cfg, us1976_flight, "ratio")
    assert ERROR not in levels and h.status() == (OK, "converged")
