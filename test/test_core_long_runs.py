"""Endurance (core/long_runs.py): 10^4 samples of each long-run scenario, both models.

bench/long_runs.py runs the same at 10^5 samples (figures in the README). At every sample: P
exactly symmetric and positive definite, its condition number in units of the initial sigmas below 1e12;
after the first 2 s the Cm_alpha estimate within 3 of its own sigmas of the truth, the held one
(damped: no incidence left) included, whose sigma grows by its process noise instead. The
default parameter vector, less what a constant altitude leaves unresolved (core/long_runs.py).

The |z| < 3 bound is one run's, not a check with a family-wise rate: a consistent filter's z
exceeds 3 at a given sample with probability 0.27%, but one run's z are a strongly correlated
series (the estimate moves little from sample to sample), so no rate for 10^4 independent draws
applies to its maximum; the Monte Carlo tests (test_core_montecarlo.py) carry the stated rates.
"""

from dataclasses import replace

import pytest

from reentry_estimator.core import long_runs
from reentry_estimator.core.estimator import Estimator

STEPS = 10_000


@pytest.mark.parametrize(
    "name, model",
    [(name, model) for name in ("undamped", "damped") for model in ("ratio", "kelsey")]
    + [
        pytest.param(
            "looped",
            "ratio",
            marks=pytest.mark.xfail(
                strict=True,
                reason=(
                    "the default vector over 99 passes of the Table 1 flight: max |Cm_alpha error| / sigma 3.20 at "
                    "t = 33 s, z between -3.2 and +1.1 and -1.5 on average over the 200 s (the 2-parameter vector: "
                    "2.05); "
                    "the Monte Carlo's Cm_alpha error at 2 s, +0.072% (se 0.036), has the same sign"
                ),
            ),
        ),
        ("looped", "kelsey"),
    ],
)
def test_ten_thousand_samples_stay_positive_definite_and_near_the_truth(flight_case, flight_cfg, name, model):
    samples, cfg = long_runs.scenario(name, flight_case, replace(flight_cfg, model=model), STEPS)
    assert len(samples) == STEPS
    r = long_runs.run(Estimator(cfg), samples, flight_case.aero.cm_alpha)
    print(name, model, r)
    # Exactly symmetric: each update averages P with its transpose and float addition commutes
    # (without that average the kernel's P drifts to 1.9e-16 relative asymmetry here, undamped ratio).
    assert r.min_eigenvalue > 0.0 and r.max_asymmetry == 0.0
    assert r.max_scaled_condition < 1e12
    assert r.max_z < 3.0, r
    if name == "damped":
        assert r.held > 0.8 * STEPS  # the incidence is gone: Cm_alpha held
    if name == "looped":
        # Every pass's start: its first sample is rejected as an outlier, its second (beyond the
        # gate again) is the jump; a pass starting at the last sample has no second.
        n = len(long_runs.fly(flight_case)[0])
        starts = range(n, STEPS, n)
        assert r.jumps == sum(1 for k in starts if k + 1 < STEPS)


def test_constant_altitude_scenarios_are_told_cx(flight_case, flight_cfg):
    """At constant altitude Cx and the a_x bias are one unknown: the filter is told the truth's Cx
    (and the scenario's Cm_q) and estimates the rest of the configured vector."""
    for name in ("undamped", "damped"):
        _, cfg = long_runs.scenario(name, flight_case, flight_cfg, 10)
        assert cfg.parameters == tuple(p for p in flight_cfg.parameters if p not in ("cx", "cm_q"))
        assert cfg.cx == flight_case.aero.cx and "bias_ax" in cfg.parameters
    _, cfg = long_runs.scenario("looped", flight_case, flight_cfg, 10)
    assert cfg.parameters == flight_cfg.parameters
