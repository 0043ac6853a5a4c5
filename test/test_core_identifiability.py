"""Identifiability of the whole parameter vector on the Table 1 flight (issue 14, item 4).

Every parameter of flight_models.PARAMETERS estimated at once, 10 runs (``random_initial``) of
the Table 1 flight flown for 10 s (``sampling.duration``), both models: which parameters have
their sigma below ``estimator.identified_fraction`` (0.5) of their prior at 2 s (the paper's
arc) and at 10 s. The sigmas hardly depend on the noise seed, so 10 runs say it; each run
must agree. What 2 s leave unidentified is the cubic static moment Cm_alpha3: at the flight's
incidence (at most 1 deg) its prior sigma, 20 per rad^3, is at most 0.9% of the static moment
(20 x 3e-4 rad^2 against 0.7), and it correlates with Cm_alpha (-0.73 at 2 s): 2 s take its
sigma to 0.90 of its prior (K-model 0.63), 10 s to 0.48 (0.08).
"""

import functools

import pytest
from conftest import CASE_FILE, ESTIMATOR_FILE

from reentry_estimator.core import montecarlo as mc
from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.flight_models import PARAMETERS
from reentry_estimator.core.params import load_params

RUNS = 10


@functools.cache
def summary(model):
    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    params.update({"estimator.model": model, "estimator.parameters": list(PARAMETERS), "sampling.duration": 10.0})
    case, cfg = read_case(params), read_estimator(params)
    rows = mc.run_many(case, cfg, RUNS, random_initial=True)
    return {s["time"]: s for s in mc.summarize(rows, RUNS, times=(2.0, 10.0))}


@pytest.mark.parametrize("model", ("ratio", "kelsey"))
@pytest.mark.parametrize("time, unidentified", [("2", {"cm_alpha3"}), ("10", set())])
def test_what_the_table1_flight_identifies(model, time, unidentified):
    s = summary(model)[time]
    identified = {p: s[p + "_identified"] for p in PARAMETERS}
    table = {p: round(s[p + "_sigma_over_prior"], 4) for p in PARAMETERS}
    assert identified == {p: 0 if p in unidentified else RUNS for p in PARAMETERS}, table
