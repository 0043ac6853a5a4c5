"""The flight-grade models (core/flight_models.py): Jacobians, measurements, attitude, excitation.

The statistics over many seeds (mean error, NEES, NIS against their bands) are in
test_core_montecarlo.py; here each piece is checked on its own.
"""

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest

from reentry_estimator.core.estimator import Estimator, flight_samples, make_model
from reentry_estimator.core.flight_models import PARAMETERS, wrap
from reentry_estimator.core.parameters import MODELS
from reentry_estimator.core.truth import simulate

VECTORS = (("cl", "cm_alpha"), PARAMETERS)  # the paper's pair, and every parameter at once


def central_jacobian(f, x, steps):
    cols = []
    for i, h in enumerate(steps):
        xp, xm = list(x), list(x)
        xp[i] += h
        xm[i] -= h
        cols.append((np.array(f(xp)) - np.array(f(xm))) / (2 * h))
    return np.array(cols).T


def a_state(model):
    """A plausible mid-flight state in the model's layout, away from any symmetry."""
    values = {
        "u": 3600.0,
        "v": 25.0,
        "w": -48.0,
        "p": 9.7,
        "q": 0.3,
        "r": -0.2,
        "phi": 1.1,
        "theta": -0.52,
        "ln_g": math.log(450.0),
        "ln_g_rate": 0.45,
        "cx": -0.061,
        "cl": 0.002,
        "cm_alpha": -0.68,
        "cm_q": -19.0,
        "cm_0": 0.003,
        "cm_alpha3": 40.0,
        "bias_ax": 0.05,
        "bias_ay": -0.07,
        "bias_az": 0.11,
    }
    values.update({f"{k}_ratio": values[k] / 4.0 for k in ("cx", "cl", "cm_alpha", "cm_q", "cm_0", "cm_alpha3")})
    return [values[n] for n in model.state_names]


def steps_for(x):
    return [1e-6 * max(abs(v), 1.0) for v in x]


@pytest.mark.parametrize("vector", VECTORS)
@pytest.mark.parametrize("gravity", ["attitude", "neglect"])
@pytest.mark.parametrize("model_name", MODELS)
def test_rhs_jacobian_is_the_derivative_of_rhs(flight_cfg, model_name, gravity, vector):
    model = make_model(replace(flight_cfg, model=model_name, gravity=gravity, parameters=vector))
    n = model.n_state
    assert n == 6 + 2 * (gravity == "attitude") + 2 * (model_name == "ratio") + len(vector)
    x = a_state(model)
    J = np.zeros((n, n))
    model.rhs(x, 29000.0, J.reshape(-1))
    fd = central_jacobian(lambda y: model.rhs(y, 29000.0, np.zeros(n * n)), x, steps_for(x))
    assert np.allclose(J, fd, rtol=1e-6, atol=1e-7 * np.abs(fd).max()), np.abs(J - fd).max()


def test_the_ratio_models_roll_equation_does_not_tilt_with_ln_g(flight_cfg):
    """Cl carried as X_l = (Cl/CN_alpha) G (issue 14): p_dot = e X_l, so d p_dot / d ln G is 0
    whatever Cl_hat (as a ratio it was e G Cl_hat, tilted by each sample's noisy Cl_hat, and the
    gyro then pinned ln G), and d p_dot / d X_l is e. What it reports, X_l / G with T P T^T, and
    the filter's coordinates map into each other."""
    model = make_model(replace(flight_cfg, model="ratio", parameters=PARAMETERS))
    n, ig, icl = model.n_state, model.i_g, model.index["cl"]
    x = a_state(model)
    J = np.zeros((n, n))
    model.rhs(x, 0.0, J.reshape(-1))
    tilt = model.e * math.exp(x[ig]) * abs(x[icl])  # what the ratio form's row has there
    assert abs(J[3, ig]) < 1e-12 * tilt, (J[3, ig], tilt)
    assert J[3, icl] == pytest.approx(model.e, rel=1e-15)
    P = np.diag(np.linspace(1.0, 2.0, n)) + 0.1
    r, Pr = model.reported(x, P)
    assert r[icl] == pytest.approx(x[icl] / math.exp(x[ig]), rel=1e-15)
    y, Py = model.internal(r.tolist(), Pr)
    assert np.allclose(y, x, rtol=1e-13, atol=0.0) and np.allclose(Py, P, rtol=1e-13, atol=1e-13)


def test_the_ratio_models_axial_rows_do_not_tilt_with_ln_g(flight_cfg, flight_case):
    """Cx carried as X_x = (Cx/CN_alpha) G (issue 14): a_x = X_x + b_x and u_dot = X_x - w q +
    v r - g sin(theta), so neither has a derivative by ln G whatever Cx_hat (as a ratio it was G
    Cx_hat, at a Cx_hat uncertain by a fifth of itself: with the IMU alone ln G's NEES was 2.9-3.6),
    and both have 1 by X_x."""
    model = make_model(replace(flight_cfg, model="ratio", parameters=PARAMETERS))
    n, ig, icx = model.n_state, model.i_g, model.index["cx"]
    x = a_state(model)
    J = np.zeros((n, n))
    model.rhs(x, 0.0, J.reshape(-1))
    sample = flight_samples(simulate(replace(flight_case, duration=0.04)))[1]
    H = model.measure(x, sample, 0.01)[2]
    ax = model.n_meas - 3  # the accelerometer's first row
    tilt = math.exp(x[ig]) * abs(x[icx])  # what the ratio form's rows have there
    assert abs(J[0, ig]) < 1e-12 * tilt and abs(H[ax, ig]) < 1e-12 * tilt, (J[0, ig], H[ax, ig], tilt)
    assert J[0, icx] == pytest.approx(1.0, rel=1e-15) and H[ax, icx] == pytest.approx(1.0, rel=1e-15)


@pytest.mark.parametrize("compiled", [False, True])
def test_cls_random_walk_is_the_ratios_at_every_g(flight_case, flight_cfg, compiled):
    """estimator.process_noise.cl is the density of Cl/CN_alpha's random walk, so X_l = (Cl/CN_alpha) G
    gets G^2 times it in each step's Q, at that step's G (taken at the start's G alone, the 10 s
    flight's Cl was 165 times over-confident at 10 s, G having risen meanwhile)."""
    samples = flight_samples(simulate(replace(flight_case, duration=0.1)))
    est = Estimator(flight_cfg, compiled=compiled)
    for sample in samples[:4]:
        est.add(sample)
    ekf, i, ig = est.ekf, est.model.index["cl"], est.model.i_g
    dt = (samples[3].stamp - samples[2].stamp) * 1e-9
    G = math.exp(ekf.x_pred[ig])
    assert ekf.Q_pred[i, i] == pytest.approx(est.process_noise()[i] * G * G * dt, rel=1e-12)


@pytest.mark.parametrize("vector", VECTORS)
@pytest.mark.parametrize("attitude", [False, True])
@pytest.mark.parametrize("model_name", MODELS)
def test_measurement_jacobian_is_the_derivative_of_the_prediction(
    flight_cfg, flight_case, model_name, attitude, vector
):
    model = make_model(replace(flight_cfg, model=model_name, parameters=vector))
    sample = flight_samples(simulate(replace(flight_case, duration=0.04)), attitude=attitude)[1]
    x = a_state(model)
    z, h, H, extra = model.measure(x, sample, 0.01)
    assert len(z) == len(h) == H.shape[0] == 9 + 2 * attitude and len(extra) == 2 * attitude
    fd = central_jacobian(lambda y: model.measure(y, sample, 0.01)[1], x, steps_for(x))
    assert np.allclose(H, fd, rtol=1e-6, atol=1e-9 * np.abs(fd).max())


def test_the_flight_ratio_model_predicts_the_truths_accelerations_exactly(flight_case, flight_cfg):
    """a = (Cx/CN_alpha, -beta, -alpha) G with G = qbar S CN_alpha / m is the truth's own force law."""
    from reentry_estimator.core.truth import TruthDynamics

    case = replace(flight_case, duration=0.1)
    f = simulate(case)
    model = make_model(replace(flight_cfg, model="ratio", parameters=("cx", "cl", "cm_alpha")))
    dyn = TruthDynamics(case)
    a = case.aero
    for k in (0, 3, 5):
        row = f.truth[k]
        qbar = dyn.air(row)[0]
        g = qbar * case.vehicle.reference_area * a.cn_alpha / case.vehicle.mass
        y = list(row[:8]) + [math.log(g), 0.0, a.cx / a.cn_alpha, 0.0, a.cm_alpha / a.cn_alpha]
        x = model.internal(y, np.eye(len(y)))[0]  # the filter's coordinates: Cx and Cl as products
        h = model.measure(x, flight_samples(f)[k], 0.01)[1]
        assert np.allclose(h[6:9], f.specific_force[k], rtol=1e-12, atol=1e-12)


def test_angle_innovations_go_the_short_way_round():
    assert wrap(2 * math.pi + 0.1) == pytest.approx(0.1)
    assert wrap(-math.pi - 0.1) == pytest.approx(math.pi - 0.1)
    assert -math.pi <= wrap(math.pi) < math.pi


def run(cfg, flight, **kwargs):
    est = Estimator(cfg)
    out = [e for e in est.run(flight_samples(flight, **kwargs)) if e is not None]
    return est, out


def test_an_imu_orientation_is_used_and_sharpens_the_attitude(flight_case, flight_cfg):
    """Measured roll and pitch (REP 145 orientation present): smaller attitude sigma, 11 measurements."""
    f = simulate(flight_case)
    est_a, out_a = run(flight_cfg, f)
    _est_b, out_b = run(flight_cfg, f, attitude=True)
    i = est_a.model.state_names.index("theta")
    assert out_a[-1].nis_dof == 9 and out_b[-1].nis_dof == 11
    assert math.sqrt(out_b[-1].P[i, i]) < 0.5 * math.sqrt(out_a[-1].P[i, i])
    assert abs(out_b[-1].x[i] - f.truth[-1, 7]) < 3 * math.sqrt(out_b[-1].P[i, i])


def test_gravity_neglect_drops_the_attitude_and_is_biased_with_gravity_in_the_truth(flight_case, flight_cfg):
    f = simulate(flight_case)
    est, out = run(replace(flight_cfg, gravity="neglect"), f)
    assert "phi" not in est.model.state_names and "theta" not in est.model.state_names
    # The neglected g sin(theta) makes the filter inconsistent: its own windowed NIS says so.
    assert not out[-1].consistent


def test_a_first_sample_without_specific_force_is_refused_with_the_reason(flight_case, flight_cfg):
    sample = replace(flight_samples(simulate(replace(flight_case, duration=0.04)))[0], specific_force=None)
    with pytest.raises(ValueError, match="specific force"):
        Estimator(replace(flight_cfg, model="ratio")).add(sample)


@pytest.fixture(scope="module")
def damped_coning(flight_case):
    """Level flight, no gravity, a stiff damping: the coning dies out and eta falls to zero."""
    case = replace(
        flight_case,
        gravity=0.0,
        duration=8.0,
        dt=0.02,
        truth_step=0.002,
        aero=replace(flight_case.aero, cm_q=-2000.0),
        state0=(3657.6, 0.0, 63.843408, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    )
    return case, simulate(case)


def test_cm_alpha_is_held_once_the_incidence_is_gone(damped_coning, flight_cfg):
    """No drift with a shrinking sigma where the data cannot resolve Cm_alpha: it is held instead."""
    case, f = damped_coning
    eta = f.resultant_angle_of_attack
    assert math.degrees(eta[-1]) < 0.001 and math.degrees(eta[0]) > 0.9
    cfg = replace(flight_cfg, model="ratio", gravity="neglect", cm_q=case.aero.cm_q)
    _est, out = run(cfg, f)
    held = [e for e in out if not e.excited]
    assert len(held) > len(out) // 3  # most of the late flight is held
    first = held[0]
    truth = case.aero.cm_alpha
    for a, b in itertools.pairwise(held):  # sigma grows by its process noise alone
        assert b.coefficient_sigmas[1] >= a.coefficient_sigmas[1]
    assert held[-1].coefficient_sigmas[1] < 1.01 * first.coefficient_sigmas[1]
    for e in held[len(held) // 10 :]:
        assert e.coefficients[1] == pytest.approx(held[len(held) // 10].coefficients[1], rel=1e-4)
    assert abs(out[-1].coefficients[1] - truth) < 3 * out[-1].coefficient_sigmas[1]


@pytest.mark.parametrize("vector, ln_g_rows", [(("cl", "cm_alpha"), (6,)), (("cx", "cl", "cm_alpha"), (7, 8))])
def test_ln_g_starts_from_the_accelerometers_once_with_their_noise_in_its_sigma(
    flight_case, flight_cfg, vector, ln_g_rows
):
    """With Cx known, ln G comes from the drag a_x; with Cx estimated, from A / eta (a_y, a_z and
    the velocity state). Either way those rows do not update the first sample again, ln G's
    variance holds the accelerometer noise (and the velocity's through eta), and its covariance
    with the states it came from is the relation's gradient. At the start itself ln G is taken
    again, after the rows it does not depend on (velocity, rates), from their posterior."""
    cfg = replace(flight_cfg, parameters=vector + ("bias_ax", "bias_ay", "bias_az"))
    sample = flight_samples(simulate(replace(flight_case, duration=0.04)))[0]
    est = Estimator(cfg)
    x0, P0, rows = est.initial(sample)
    assert rows == [i for i in range(9) if i not in ln_g_rows]
    ig = est.model.i_g
    ax, ay, az = sample.specific_force
    sf2, b2 = cfg.sigma_specific_force**2, cfg.sigma0_bias**2
    if ln_g_rows == (6,):
        assert math.exp(x0[ig]) == pytest.approx(ax / (cfg.cx / cfg.cn_alpha), rel=1e-12)
        meas = (sf2 + b2) / ax**2
    else:
        u, v, w = x0[:3]
        lat2, a2 = v * v + w * w, ay * ay + az * az
        assert math.exp(x0[ig]) == pytest.approx(math.sqrt(a2 / lat2) * u, rel=1e-12)
        s = cfg.sigma0_state
        meas = sf2 / a2 + (s[0] / u) ** 2 + (v * s[1] / lat2) ** 2 + (w * s[2] / lat2) ** 2 + b2 / a2
        assert P0[ig, 1] == pytest.approx(-v / lat2 * s[1] ** 2, rel=1e-12)
        assert P0[ig, 2] == pytest.approx(-w / lat2 * s[2] ** 2, rel=1e-12)
    assert P0[ig, ig] == pytest.approx(cfg.sigma0_ln_g**2 + meas, rel=1e-12)
    np.linalg.cholesky(P0)
    est.add(sample)
    assert list(est.consistency._dof) == [9 - len(ln_g_rows)]  # the start's rows, each once
    x, P = est.ekf.x, est.ekf.P
    if ln_g_rows == (7, 8):  # from the posterior velocity, then moved by a_x alone
        before = math.log(math.sqrt(a2 / (x[1] ** 2 + x[2] ** 2)) * x[0])
        assert abs(x[ig] - before) < 3 * math.sqrt(P[ig, ig])
        assert math.sqrt(P[ig, ig]) < math.sqrt(P0[ig, ig])


def test_a_state_started_from_the_first_sample_is_not_updated_with_it(flight_case, flight_cfg):
    """initial_estimate.state 'first_sample': u v w p q r are that sample's measurement, with the
    measurement's sigmas, and its first update uses only what started nothing."""
    sample = flight_samples(simulate(replace(flight_case, duration=0.04)))[0]
    x0, P0, rows = Estimator(replace(flight_cfg, initial_state=None)).initial(sample)
    assert x0[:6] == list(sample.measured)
    assert np.sqrt(np.diag(P0)[:6]).tolist() == [flight_cfg.sigma_velocity] * 3 + [flight_cfg.sigma_rate] * 3
    assert rows == [6]  # a_x: a_y, a_z started ln G (Cx estimated)


def test_the_imu_alone_measures_rates_and_specific_force(flight_case, flight_cfg):
    """estimator.measurements 'imu': h = [p q r a_x a_y a_z], the velocity never read (NaN here)."""
    cfg = replace(flight_cfg, measurements="imu")
    model = make_model(cfg)
    f = simulate(replace(flight_case, duration=0.2))
    samples = [replace(s, measured=(math.nan,) * 3 + s.measured[3:]) for s in flight_samples(f)]
    z, h, H, _extra = model.measure(a_state(model), samples[1], 0.01)
    assert len(z) == len(h) == 6 and H.shape == (6, model.n_state)
    assert z == list(samples[1].measured[3:]) + list(samples[1].specific_force)
    est = Estimator(cfg)
    out = [e for e in est.run(samples) if e is not None]
    assert len(out) == len(samples) - 1 and all(e.nis_dof == 6 for e in out)
    assert all(math.isfinite(v) for e in out for v in e.x)
