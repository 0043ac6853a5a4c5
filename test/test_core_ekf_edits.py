"""What a caller edits on a filter between steps (x, P, R, Q, in place or replaced), the compiled
filter honours as the reference does: the kernel's buffer is written from the filter's attributes
at every call, never kept by identity. Each edit must also change the estimates that follow, so
that a path ignoring it on both filters cannot pass."""

from dataclasses import replace

import numpy as np
import pytest
from test_core_compiled import assert_estimates_agree

from reentry_estimator.core.estimator import BATCH, Estimator, flight_samples
from reentry_estimator.core.truth import simulate

K = 40  # samples before the edit


def shift_v(ekf):
    ekf.x[1] += 5.0


def shift_v_as_array(ekf):
    ekf.x = np.array(ekf.x) + 5.0 * np.eye(ekf.n)[1]


def widen_p(ekf):
    ekf.P[1, 1] *= 4.0
    ekf.P[4, 4] *= 9.0


def replace_p(ekf):
    ekf.P = ekf.P * 2.0


def scale_r(ekf):
    ekf.R[0, 0] *= 0.25
    ekf.R[4, 4] *= 16.0


def raise_q(ekf):
    ekf.Q[1] += 4.0
    ekf.Q[4] += 0.01


EDITS = {
    "x[1] += 5": shift_v,
    "x an array": shift_v_as_array,
    "P in place": widen_p,
    "P replaced": replace_p,
    "R in place": scale_r,
    "Q in place": raise_q,
}


@pytest.fixture(scope="module")
def flights(case, flight_case):
    return {"paper": simulate(case), "flight": simulate(flight_case)}


def edited_run(c, samples, init, compiled, edit, batched):
    """The estimates after sample K of a run whose filter gets ``edit`` there (None: no edit),
    stepped one sample a call or in batches (an outlier the edit makes is skipped alike)."""
    est = Estimator(c, initial_state=init, compiled=compiled)
    list(est.run(samples[:K]))
    if edit is not None:
        edit(est.ekf)
    return list(est.run(samples[K:], batch=BATCH if batched else 1))


@pytest.mark.parametrize("form", ["paper", "flight"])
@pytest.mark.parametrize("name", list(EDITS))
def test_an_edit_between_steps_is_honoured_alike(cfg, flight_cfg, flights, form, name):
    edit = EDITS[name]
    flight = flights[form]
    c, init = (cfg, flight.case.state0[:6]) if form == "paper" else (replace(flight_cfg, model="ratio"), None)
    samples = flight_samples(flight, attitude=form == "flight")[: K + 30]
    ref = edited_run(c, samples, init, False, edit, False)
    untouched = edited_run(c, samples, init, False, None, False)
    assert [e.x for e in ref] != [e.x for e in untouched], "the edit changes nothing: the test cannot fail"
    for batched in (False, True):
        assert_estimates_agree(ref, edited_run(c, samples, init, True, edit, batched))
