"""Identification models: analytic Jacobians vs finite differences, the regularised A/eta, and
agreement of the model equations with the truth's equations.

API: ``model.rhs(x, exo, jac)`` returns f (8 floats) and fills the first six rows of the flat
8x8 buffer ``jac``; ``models.jacobian(model, x, exo)`` returns (f, full 8x8 J).
"""

import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import central_jacobian, column_relative_error

from reentry_estimator.core import models
from reentry_estimator.core.models import N_STATE, jacobian, make_paper_model
from reentry_estimator.core.truth import TruthDynamics

U0 = 3657.6  # Table 1 u, m/s
ALTITUDE = 30480.0  # Table 1 altitude, m
_rng = np.random.default_rng(20240611)
STATES = {
    # u v w p q r: the Table 1 initial state; a random coning state; eta = 1e-4 rad (half the
    # eta floor); exactly v = w = 0 (eta = 0: A/eta is 0/0 there).
    "table1": [U0, 0.0, 63.843408, 10.0, 0.0, 0.0],
    "coning": [3600.0, *_rng.normal(0.0, 40.0, 2), 10.0 + _rng.normal(), *_rng.normal(0.0, 1.0, 2)],
    "eta=1e-4": [U0, 1e-4 * U0 * math.cos(0.3), 1e-4 * U0 * math.sin(0.3), 10.0, 0.2, -0.3],
    "v=w=0": [U0, 0.0, 0.0, 10.0, 0.2, -0.3],
}
COEFFICIENTS = (0.01, -0.7)  # (Cl, Cm_alpha); the ratio model carries them over CN_alpha


def model_of(cfg, name):
    return make_paper_model(replace(cfg, model=name))


def augmented(model, state):
    return list(state) + [c / model.parameter_scale for c in COEFFICIENTS]


def fd_steps(model_name, state_name, x):
    """Central-difference steps: relative 1e-6 for u, 1e-5 m/s for v and w (well below the
    0.7 m/s over which the regularised A/eta varies near eta = 0), 1e-4 for rates and parameters
    (f is at most quadratic in them, so only round-off limits the difference).
    At v = w = 0, beta G behaves like v |v|, whose central difference errs by O(h), not O(h^2):
    a 1e-7 m/s step there for the ratio model (the K-model is smooth there)."""
    h_vw = 1e-7 if (model_name, state_name) == ("ratio", "v=w=0") else 1e-5
    return [1e-6 * abs(x[0]), h_vw, h_vw, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4]


CASES = [(m, s, exo) for s in STATES for m, exo in (("kelsey", ALTITUDE), ("ratio", 0.1), ("ratio", 5.0))]


@pytest.mark.parametrize("model_name, state_name, exo", CASES, ids=[f"{m}-{s}-exo{e:g}" for m, s, e in CASES])
def test_analytic_jacobian_matches_central_differences(cfg, model_name, state_name, exo):
    model = model_of(cfg, model_name)
    x = augmented(model, STATES[state_name])
    f, J = jacobian(model, x, exo)
    assert len(f) == N_STATE and J.shape == (N_STATE, N_STATE)
    assert np.all(np.isfinite(f)) and np.all(np.isfinite(J))
    J_fd = central_jacobian(lambda y: jacobian(model, y, exo)[0], x, fd_steps(model_name, state_name, x))
    err = column_relative_error(J, J_fd)
    assert err.max() < 1e-6, err
    # Constant parameters: zero rows, and zero derivative.
    assert f[6] == f[7] == 0.0 and not J[6:].any()


@pytest.mark.parametrize("model_name, exo", [("kelsey", ALTITUDE), ("ratio", 3.0)])
def test_rhs_fills_only_the_six_state_rows_of_the_buffer(cfg, model_name, exo):
    model = model_of(cfg, model_name)
    x = augmented(model, STATES["coning"])
    buf = np.full(N_STATE * N_STATE, 7.0)
    f = model.rhs(x, exo, buf)
    f_ref, J_ref = jacobian(model, x, exo)
    assert list(f) == list(f_ref)
    assert np.array_equal(buf[: 6 * N_STATE], J_ref[:6].ravel())
    assert np.all(buf[6 * N_STATE :] == 7.0)


def ratio_G(model, eta, A, u=U0, direction=0.3):
    """The model's regularised A/eta at resultant angle eta (read off f[0] = Cx_bar G, q = r = 0)."""
    lat = eta * u
    x = [u, lat * math.cos(direction), lat * math.sin(direction), 10.0, 0.0, 0.0, 0.0, -0.175]
    f, J = jacobian(model, x, A)
    return f[0] / model.cx_bar, f, J


@pytest.mark.parametrize("eta", [1e-2, 1e-3, 2e-4, 1e-4, 1e-6, 1e-9, 1e-12, 0.0])
def test_regularised_ratio_is_bounded_as_eta_goes_to_zero(cfg, eta):
    model = model_of(cfg, "ratio")
    A = 5.0
    G, f, J = ratio_G(model, eta, A)
    assert np.all(np.isfinite(f)) and np.all(np.isfinite(J))
    floor = cfg.eta_floor
    assert 0.0 <= G <= A / (2.0 * floor) * (1 + 1e-12)  # max of A eta/(eta^2+floor^2)
    # dG/d(v, w) is bounded by A / (floor^2 u): so is the Cx_bar row of J apart from -q, r.
    bound = abs(model.cx_bar) * A / (floor**2 * U0) * (1 + 1e-12)
    assert abs(J[0, 1]) <= bound and abs(J[0, 2]) <= bound
    if eta == 0.0:
        assert G == 0.0


@pytest.mark.parametrize("multiple", [3.0, 10.0, 30.0, 100.0, 1000.0])
def test_regularised_ratio_equals_a_over_eta_when_eta_is_large(cfg, multiple):
    model = model_of(cfg, "ratio")
    eta = multiple * cfg.eta_floor
    A = 226.0 * eta  # qbar S CN_alpha / m is about 226 m/s^2 at Table 1
    G, _, _ = ratio_G(model, eta, A)
    rel = 1.0 - G / (A / eta)
    assert 0.0 < rel <= (cfg.eta_floor / eta) ** 2
    assert rel == pytest.approx((cfg.eta_floor / eta) ** 2, rel=(cfg.eta_floor / eta) ** 2 + 1e-9)


def test_kelsey_model_is_the_truth_without_gravity(case, cfg):
    """With the truth's coefficients and atmosphere, the K-model's f is the truth's first six
    derivatives with gravity removed (same atan angles, same restoring side force)."""
    truth = TruthDynamics(replace(case, gravity=0.0))
    model = models.KelseyModel(
        case.vehicle, case.aero.cx, case.aero.cn_alpha, case.aero.cm_q, atmosphere=case.atmosphere
    )
    for state in STATES.values():
        xt = tuple(state) + (0.1, -0.4, 0.0, 0.0, 0.0, -ALTITUDE)
        f, _ = jacobian(model, list(state) + [case.aero.cl, case.aero.cm_alpha], ALTITUDE)
        assert np.allclose(f[:6], truth(xt)[:6], rtol=1e-13, atol=1e-12)


def test_ratio_model_matches_the_truth_to_small_angle_error(case, cfg):
    """Fed the true A and the true ratios, the ratio model's aerodynamic terms equal the truth's
    to the small-angle approximations (alpha = w/u vs atan: eta^2 at most) and the eta floor
    ((eta_floor/eta)^2), both about 1e-4 at 1 deg."""
    truth = TruthDynamics(replace(case, gravity=0.0))
    no_aero = TruthDynamics(
        replace(case, gravity=0.0, aero=replace(case.aero, cx=0.0, cn_alpha=0.0, cm_alpha=0.0, cm_q=0.0, cl=0.0))
    )
    model = models.RatioModel(case.vehicle, case.aero.cx, case.aero.cn_alpha, case.aero.cm_q, eta_floor=cfg.eta_floor)
    cna = case.aero.cn_alpha
    for name in ("table1", "coning"):
        state = STATES[name]
        xt = tuple(state) + (0.0, -0.5, 0.0, 0.0, 0.0, -ALTITUDE)
        A = math.hypot(*truth.air(xt)[3][1:])
        x = list(state) + [case.aero.cl / cna, case.aero.cm_alpha / cna]
        aero_model = np.subtract(jacobian(model, x, A)[0][:6], jacobian(model, x, 0.0)[0][:6])
        aero_truth = np.subtract(truth(xt)[:6], no_aero(xt)[:6])
        # Kinematic terms are identical: with A = 0 the model is the aero-free truth.
        assert np.allclose(jacobian(model, x, 0.0)[0][:6], no_aero(xt)[:6], rtol=1e-14, atol=1e-12)
        eta = math.hypot(state[1], state[2]) / state[0]
        tol = 1.5 * ((cfg.eta_floor / eta) ** 2 + eta**2)  # 6e-4 at 1 deg, 2e-3 at 0.36 deg
        for part in (slice(0, 3), slice(3, 6)):  # forces, moments
            scale = np.abs(aero_truth[part]).max()
            assert np.abs(aero_model[part] - aero_truth[part]).max() < tol * scale, (aero_model, aero_truth)


def test_unknown_model_name(cfg):
    with pytest.raises(ValueError, match="ratio, kelsey"):
        make_paper_model(replace(cfg, model="nope"))
