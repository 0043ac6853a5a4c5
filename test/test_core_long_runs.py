"""Endurance (core/long_runs.py): 10^4 samples of each long-run scenario, both models.

bench/long_runs.py runs the same at 10^5 samples (figures in the README). At every sample: P
symmetric positive definite, its condition number in units of the initial sigmas below 1e12;
after the first 2 s the Cm_alpha estimate within 3 of its own sigmas of the truth, the held one
(damped: no incidence left) included, whose sigma grows by its process noise instead.
"""

from dataclasses import replace

import pytest

from reentry_estimator.core import long_runs
from reentry_estimator.core.estimator import Estimator

STEPS = 10_000


@pytest.mark.parametrize("model", ("ratio", "kelsey"))
@pytest.mark.parametrize("name", ("undamped", "damped", "looped"))
def test_ten_thousand_samples_stay_positive_definite_and_near_the_truth(flight_case, flight_cfg, name, model):
    samples, cfg = long_runs.scenario(name, flight_case, replace(flight_cfg, model=model), STEPS)
    assert len(samples) == STEPS
    r = long_runs.run(Estimator(cfg), samples, flight_case.aero.cm_alpha)
    print(name, model, r)
    assert r.min_eigenvalue > 0.0 and r.max_asymmetry == 0.0
    assert r.max_scaled_condition < 1e12
    assert r.max_z < 3.0, r
    if name == "damped":
        assert r.held > 0.8 * STEPS                     # the incidence is gone: Cm_alpha held
    if name == "looped":
        assert r.jumps == STEPS // len(long_runs.fly(flight_case)[0])   # every pass's start
