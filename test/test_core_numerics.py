"""Numerical edges alike on both paths: where the filter's arithmetic fails, the reference
(core/ekf.py) and the compiled filter (core/kernels/ekf.py) raise the same FilterError, with the
same message, and leave the filter as it was.

Each edge is put into a running flight-form filter (the ratio model, whose ln G is a state) just
before a sample: ln G beyond what exp can hold (709.78), a NaN in a measurement row's variance
(every public route refuses one before it gets there: this is the last check, and scipy's dposv
factors an S holding NaN without a word), a covariance that makes S not positive definite, and
u = 0 (a division by zero in the incidence). Through Estimator.add (one step) and Estimator.run
(the compiled path batches the samples into one kernel call).
"""

import math

import numpy as np
import pytest

from reentry_estimator.core.ekf import DIVISION, NOT_FINITE, NOT_POSITIVE_DEFINITE, FilterError
from reentry_estimator.core.estimator import Estimator, flight_samples
from reentry_estimator.core.truth import simulate


def huge_ln_g(ekf, est):
    ekf.x = [800.0 if i == est.model.state_names.index("ln_g") else v for i, v in enumerate(ekf.x)]


def nan_variance(ekf, est):
    ekf.R[0, 0] = math.nan


def not_positive_definite(ekf, est):
    ekf.P = -1e6 * np.eye(ekf.n)


def zero_u(ekf, est):
    ekf.x = [0.0] + ekf.x[1:]


EDGES = {
    "ln G 800": (huge_ln_g, NOT_FINITE),
    "NaN variance": (nan_variance, NOT_FINITE),
    "S not positive definite": (not_positive_definite, NOT_POSITIVE_DEFINITE),
    "u = 0": (zero_u, DIVISION),
}


@pytest.fixture(scope="module")
def samples(flight_case):
    return flight_samples(simulate(flight_case))


def failure(flight_cfg, samples, edge, compiled, batched):
    """The FilterError of the edge's next sample, having checked that the filter is untouched."""
    est = Estimator(flight_cfg, compiled=compiled)
    list(est.run(samples[:10]))
    ekf = est.ekf
    EDGES[edge][0](ekf, est)
    before = (list(ekf.x), ekf.P.copy(), ekf.t, ekf.k)
    with pytest.raises(FilterError) as raised:
        if batched:
            list(est.run(samples[10:20]))
        else:
            est.add(samples[10])
    assert (ekf.x, ekf.t, ekf.k) == (before[0], before[2], before[3]) and np.array_equal(ekf.P, before[1])
    assert not batched or est.consumed == 0
    return raised.value


@pytest.mark.parametrize("batched", [False, True], ids=["add", "run"])
@pytest.mark.parametrize("edge", list(EDGES))
def test_an_edge_is_the_same_filter_error_on_both_paths(flight_cfg, samples, edge, batched):
    reference = failure(flight_cfg, samples, edge, False, batched)
    compiled = failure(flight_cfg, samples, edge, True, batched)
    t = (samples[10].stamp - samples[0].stamp) * 1e-9
    assert str(reference) == str(compiled) == f"{EDGES[edge][1]} at t = {t!r}"
    assert isinstance(reference, ValueError)  # what every caller of the filter catches
