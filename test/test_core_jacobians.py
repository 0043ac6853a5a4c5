"""Every model's analytic Jacobians against central differences of its own equations, on both
paths: the reference (the equations run as Python) and the compiled kernels (kernels/models.py).

The equations are written once (core/models.py, core/flight_models.py); what checks them is
this (the derivatives are the derivatives of what is computed), the Monte Carlo consistency
(test_core_montecarlo.py) and the independent truths (test_core_truth.py, test_core_models.py).
Every model of both forms; for the flight form each parameter beside Cm_alpha (which it always
estimates), the paper's pair and the whole vector, gravity carried or neglected, the velocities
measured or the IMU alone, the orientation measured or not.
"""

from dataclasses import replace

import numpy as np
import pytest
from conftest import central_jacobian, column_relative_error
from test_core_flight_models import a_state, steps_for
from test_core_models import ALTITUDE, STATES, augmented, fd_steps, model_of

from reentry_estimator.core.estimator import Sample, make_model
from reentry_estimator.core.flight_models import PARAMETERS
from reentry_estimator.core.parameters import MODELS

VECTORS = [("cm_alpha",)] + [("cm_alpha", p) for p in PARAMETERS if p != "cm_alpha"] + [PARAMETERS]


def compiled_rhs(model, x, exo):
    """(f, J) of the compiled kernel at x."""
    from reentry_estimator.core.kernels import models as kernel

    code, prm = kernel.pack(model)
    n = model.n_state
    f, J = np.zeros(n), np.zeros(n * n)
    assert kernel.rhs(code, prm, np.array(x, dtype=float), exo, f, J)
    return f, J.reshape(n, n)


def reference_rhs(model, x, exo):
    n = model.n_state
    J = np.full(n * n, np.nan)  # the paper's models leave their parameter rows: zero them
    J[6 * n :] = 0.0
    return np.array(model.rhs(list(x), exo, J)), J.reshape(n, n)


def compiled_measure(model, x, sample, n_att):
    from reentry_estimator.core.kernels import models as kernel

    code, prm = kernel.pack(model)
    z_in = np.array(model.measured(sample), dtype=float)
    m = len(z_in)
    z, h, H = np.zeros(m), np.zeros(m), np.zeros((m, model.n_state))
    assert kernel.measure(code, prm, np.array(x, dtype=float), sample.altitude, z_in, n_att, z, h, H)
    return h, H


def reference_measure(model, x, sample, n_att):
    _, h, H, _ = model.measure(list(x), sample, 0.01)
    return h, H


PATHS = {"reference": (reference_rhs, reference_measure), "compiled": (compiled_rhs, compiled_measure)}


def assert_derivative(J, fd, atol):
    assert np.all(np.isfinite(J))
    assert np.allclose(J, fd, rtol=1e-6, atol=atol * np.abs(fd).max()), np.abs(J - fd).max()


@pytest.mark.parametrize("state_name", STATES)
@pytest.mark.parametrize("model_name, exo", [("kelsey", ALTITUDE), ("ratio", 0.1), ("ratio", 5.0)])
def test_the_papers_models_compiled(cfg, model_name, exo, state_name):
    """As test_core_models.py's test of the reference, on the kernel (both atmospheres for the K-model)."""
    for atmosphere in ("kelsey", "us1976")[: 2 if model_name == "kelsey" else 1]:
        model = model_of(replace(cfg, atmosphere=atmosphere), model_name)
        x = augmented(model, STATES[state_name])
        f, J = compiled_rhs(model, x, exo)
        fd = central_jacobian(lambda y: compiled_rhs(model, y, exo)[0], x, fd_steps(model_name, state_name, x))
        assert np.all(np.isfinite(J)) and column_relative_error(J, fd).max() < 1e-6
        assert f[6] == f[7] == 0.0 and not J[6:].any()


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("measurements", ["velocity", "imu"])
@pytest.mark.parametrize("gravity", ["attitude", "neglect"])
@pytest.mark.parametrize("vector", VECTORS, ids=lambda v: "all" if v == PARAMETERS else "+".join(v))
@pytest.mark.parametrize("model_name", MODELS)
def test_the_flight_models(flight_cfg, path, model_name, vector, gravity, measurements):
    rhs, measure = PATHS[path]
    model = make_model(
        replace(flight_cfg, model=model_name, gravity=gravity, parameters=vector, measurements=measurements)
    )
    x = a_state(model)
    steps = steps_for(x)
    _, J = rhs(model, x, 29000.0)
    assert_derivative(J, central_jacobian(lambda y: rhs(model, y, 29000.0)[0], x, steps), 1e-7)
    for attitude in (None, (0.3, -0.2)):
        sample = Sample(
            0,
            (3601.0, 24.0, -47.0, 9.6, 0.31, -0.21),
            5.0,
            29000.0,
            specific_force=(-12.0, 3.0, 6.0),
            attitude=attitude,
        )
        n_att = 2 if attitude is not None and gravity == "attitude" else 0
        h, H = measure(model, x, sample, n_att)
        assert len(h) == H.shape[0] == (9 if measurements == "velocity" else 6) + n_att
        fd = central_jacobian(lambda y: measure(model, y, sample, n_att)[0], x, steps)
        assert_derivative(H, fd, 1e-9)
