"""The continuous-discrete EKF: its transition matrix, covariance health over every Table 2 run,
input validation that leaves the filter untouched, and bit-for-bit determinism."""

import copy
import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import central_jacobian, column_relative_error

from reentry_estimator.core import paper
from reentry_estimator.core.ekf import ContinuousDiscreteEKF, interpolator
from reentry_estimator.core.estimator import Estimator, Sample, flight_samples
from reentry_estimator.core.models import N_STATE, make_paper_model
from reentry_estimator.core.truth import simulate


@pytest.fixture(scope="module")
def flight(case):
    return simulate(case)


def started_estimator(cfg, flight, model, n_steps, substeps=1):
    est = Estimator(replace(cfg, model=model, substeps=substeps), initial_state=flight.case.state0[:6])
    samples = flight_samples(flight)
    for s in samples[: n_steps + 1]:
        est.add(s)
    return est, samples[n_steps + 1]


def exo_of(est, sample):
    return sample.altitude if est.model.exo_name == "altitude" else sample.lateral_acceleration


PHI_CASES = [(m, n, sub) for m in ("kelsey", "ratio") for n, sub in ((0, 1), (7, 1), (7, 4), (40, 1))]


@pytest.mark.parametrize("model, n_steps, substeps", PHI_CASES, ids=[f"{m}-after{n}-sub{s}" for m, n, s in PHI_CASES])
def test_transition_matrix_is_the_jacobian_of_the_propagation(cfg, flight, model, n_steps, substeps):
    """Phi from propagate() against central differences of the propagated state. n_steps = 0 is
    the first interval (linear input interpolation), later ones use the three-point parabola."""
    est, nxt = started_estimator(cfg, flight, model, n_steps, substeps)
    ekf = est.ekf
    exo1 = exo_of(est, nxt)
    x0 = list(ekf.x)
    x1, phi = ekf.propagate(x0, (nxt.stamp - est.stamp0) * 1e-9, exo1)
    phi = np.array(phi)
    steps = [1e-6 * abs(x0[0]), 1e-5, 1e-5, 1e-5, 1e-5, 1e-5, 1e-5, 1e-5]
    phi_fd = central_jacobian(lambda x: ekf.propagate(x, (nxt.stamp - est.stamp0) * 1e-9, exo1)[0], x0, steps)
    err = column_relative_error(phi, phi_fd)
    assert err.max() < 1e-6, err
    # The parameters are constants of the motion.
    assert np.array_equal(phi[6:], np.eye(N_STATE)[6:])
    assert x1[6:] == x0[6:]
    # propagate() is a pure function of its arguments: the filter is untouched.
    assert ekf.x == x0 and ekf.k == n_steps


def run_with_covariance_checks(flight, cfg, compiled=None):
    """Step an Estimator over the flight; check P after every step; return its estimates.

    P must be exactly symmetric: every update averages the Joseph form with its transpose, and
    float addition commutes, so any asymmetry at all is a step that did not symmetrise (with the
    average removed it was 1e-16 relative here, which the former bound of 1e-12 let through, and
    numpy's Cholesky reads one triangle only)."""
    est = Estimator(cfg, initial_state=flight.case.state0[:6], compiled=compiled)
    samples = flight_samples(flight)
    est.add(samples[0])
    estimates = []
    prev_param_var = np.diag(est.ekf.P)[6:].copy()
    for sample in samples[1:]:
        estimates.append(est.add(sample))
        P = est.ekf.P
        assert P.shape == (N_STATE, N_STATE) and np.all(np.isfinite(P))
        assert np.array_equal(P, P.T), (sample.stamp, np.abs(P - P.T).max() / np.abs(P).max())
        np.linalg.cholesky(P)  # raises LinAlgError unless positive definite
        assert np.all(np.diag(P) > 0.0)
        # No process noise on the parameters: their variances can only shrink.
        param_var = np.diag(P)[6:]
        assert np.all(param_var <= prev_param_var * (1.0 + 1e-9)), (sample.stamp, param_var, prev_param_var)
        prev_param_var = param_var.copy()
    return estimates


@pytest.mark.parametrize("model", paper.TABLE_ORDER)
@pytest.mark.parametrize("group_number", range(1, 8))
def test_covariance_stays_symmetric_positive_definite_in_every_table2_run(
    case, cfg, groups, table2, group_number, model
):
    g = groups[group_number - 1]
    assert g.number == group_number
    flight = simulate(replace(case.scaled_noise(g.noise_variance), dt=g.dt))
    gcfg = replace(cfg.scaled(noise_variance=g.noise_variance, p0=g.p0), model=model)
    estimates = run_with_covariance_checks(flight, gcfg)
    # These are the very runs of Table 2 (same arithmetic, bit for bit).
    assert estimates == table2[group_number][model].estimates


@pytest.mark.parametrize("model", paper.TABLE_ORDER)
def test_the_reference_filter_keeps_p_symmetric_positive_definite_too(case, cfg, model):
    """The same checks on the Python reference, which symmetrises P in its own code (group 1)."""
    run_with_covariance_checks(simulate(case), replace(cfg, model=model), compiled=False)


def make_filter(cfg, model="ratio", P0=None, R=None):
    m = make_paper_model(replace(cfg, model=model))
    x0 = [3657.6, 0.0, 63.843408, 10.0, 0.0, 0.0, 0.1 / m.parameter_scale, -0.435 / m.parameter_scale]
    P0 = np.diag(np.square([4.3, 3.0, 3.0, 0.7, 0.7, 0.7, 0.1, 0.265])) if P0 is None else P0
    R = np.diag(np.square([0.96] * 3 + [0.1] * 3)) if R is None else R
    exo0 = 30480.0 if model == "kelsey" else 4.0
    return ContinuousDiscreteEKF(m, x0, P0, R, 0.0, exo0)


def _bad_pd():
    good = np.diag(np.square([4.3, 3.0, 3.0, 0.7, 0.7, 0.7, 0.1, 0.265]))
    negative, singular, nan, asym = good.copy(), good.copy(), good.copy(), good.copy()
    negative[3, 3] = -0.49
    singular[2, 2] = 0.0
    nan[0, 0] = np.nan
    asym[0, 1] = 1.0
    indefinite = good.copy()
    indefinite[0, 1] = indefinite[1, 0] = 20.0  # |correlation| > 1
    return {"negative": negative, "singular": singular, "nan": nan, "asymmetric": asym, "indefinite": indefinite}


@pytest.mark.parametrize("kind", list(_bad_pd()))
def test_non_positive_definite_p0_raises(cfg, kind):
    with pytest.raises(ValueError, match="P0"):
        make_filter(cfg, P0=_bad_pd()[kind])


@pytest.mark.parametrize("kind", ["negative", "singular", "nan"])
def test_non_positive_definite_r_raises(cfg, kind):
    R = _bad_pd()[kind][:6, :6]
    with pytest.raises(ValueError, match="R"):
        make_filter(cfg, R=R)


def test_wrong_shapes_raise(cfg):
    with pytest.raises(ValueError):
        make_filter(cfg, P0=np.eye(6))
    with pytest.raises(ValueError):
        make_filter(cfg, R=np.eye(8))


def snapshot(ekf):
    return (
        list(ekf.x),
        ekf.P.copy(),
        ekf.t,
        ekf.k,
        ekf.eps.copy(),
        ekf.nu.copy(),
        copy.deepcopy(ekf.__dict__.get("_times")),
        copy.deepcopy(ekf.__dict__.get("_values")),
    )


def assert_same(a, b):
    assert a[0] == b[0]
    for i in (1, 4, 5):
        assert np.array_equal(a[i], b[i])
    assert a[2:4] == b[2:4] and a[6:] == b[6:]


GOOD_Z = [3657.0, 0.5, 63.0, 10.0, 0.05, -0.02]
BAD_STEPS = {
    "same time": (0.02, GOOD_Z, 4.0, True),
    "earlier time": (0.01, GOOD_Z, 4.0, True),
    "nan time": (float("nan"), GOOD_Z, 4.0, False),
    "nan u": (0.04, [float("nan")] + GOOD_Z[1:], 4.0, False),
    "nan r": (0.04, GOOD_Z[:5] + [float("nan")], 4.0, False),
    "inf q": (0.04, GOOD_Z[:4] + [float("inf")] + GOOD_Z[5:], 4.0, False),
    "nan exo": (0.04, GOOD_Z, float("nan"), False),
    "inf exo": (0.04, GOOD_Z, float("-inf"), False),
}


@pytest.mark.parametrize("model", ["ratio", "kelsey"])
@pytest.mark.parametrize("kind", list(BAD_STEPS))
def test_bad_sample_raises_and_leaves_the_filter_untouched(cfg, model, kind):
    ekf = make_filter(cfg, model)
    exo_ok = 30480.0 if model == "kelsey" else 4.0
    ekf.step(0.02, GOOD_Z, exo_ok)  # one good step first: t = 0.02, k = 1
    t, z, exo, _ = BAD_STEPS[kind]
    if model == "kelsey" and math.isfinite(exo):
        exo = exo_ok
    before = snapshot(ekf)
    with pytest.raises(ValueError):
        ekf.step(t, z, exo)
    assert_same(snapshot(ekf), before)
    # ... and the filter carries on as if the bad sample had never come.
    twin = make_filter(cfg, model)
    twin.step(0.02, GOOD_Z, exo_ok)
    ekf.step(0.04, GOOD_Z, exo_ok)
    twin.step(0.04, GOOD_Z, exo_ok)
    assert_same(snapshot(ekf), snapshot(twin))


def test_estimator_skips_a_nan_sample_without_trace(cfg, flight):
    samples = flight_samples(flight)
    clean = Estimator(cfg, initial_state=flight.case.state0[:6])
    dirty = Estimator(cfg, initial_state=flight.case.state0[:6])
    out_clean, out_dirty = [], []
    for i, s in enumerate(samples):
        if i == 20:
            bad = Sample(s.stamp, (float("nan"),) + s.measured[1:], s.lateral_acceleration, s.altitude)
            with pytest.raises(ValueError):
                dirty.add(bad)
        out_clean.append(clean.add(s))
        out_dirty.append(dirty.add(s))
    assert out_clean == out_dirty


def test_first_sample_must_be_finite(cfg, flight):
    s = flight_samples(flight)[0]
    est = Estimator(cfg)
    with pytest.raises(ValueError):
        est.add(Sample(s.stamp, s.measured, float("nan"), s.altitude))
    assert est.ekf is None


@pytest.mark.parametrize("model", paper.TABLE_ORDER)
def test_two_runs_are_bit_for_bit_identical(case, cfg, model):
    a = paper.run_filter(simulate(case), replace(cfg, model=model))
    b = paper.run_filter(simulate(case), replace(cfg, model=model))
    assert a.estimates == b.estimates
    assert (a.k, a.cm_alpha, a.cl) == (b.k, b.cm_alpha, b.cl)
    c = paper.run_filter(simulate(replace(case, seed=case.seed + 1)), replace(cfg, model=model))
    assert c.estimates[-1].coefficients != a.estimates[-1].coefficients


def test_interpolator_is_exact_for_lines_and_parabolas():
    ident = (float, float)
    line = interpolator([0.0, 0.02], [1.0, 3.0], ident)
    assert [line(s) for s in (0.0, 0.5, 1.0)] == pytest.approx([1.0, 2.0, 3.0], rel=1e-15)

    def quad(t):
        return 2.0 - 3.0 * t + 40.0 * t * t

    ts = [0.0, 0.02, 0.04]
    par = interpolator(ts, [quad(t) for t in ts], ident)
    for s in (0.0, 0.25, 0.5, 1.0):
        assert par(s) == pytest.approx(quad(0.02 + 0.02 * s), rel=1e-13)
    # The ratio model interpolates A^2 and returns A (never the root of a negative number).
    square = (lambda a: a * a, lambda y: math.sqrt(y) if y > 0.0 else 0.0)
    a = interpolator(ts, [3.0, 0.1, 3.0], square)
    assert a(0.0) == pytest.approx(0.1) and a(1.0) == pytest.approx(3.0) and a(0.5) >= 0.0


@pytest.mark.parametrize("model", ["ratio", "kelsey"])
def test_infinite_sample_time_raises_and_leaves_the_filter_untouched(cfg, model):
    ekf = make_filter(cfg, model)
    exo = 30480.0 if model == "kelsey" else 4.0
    ekf.step(0.02, GOOD_Z, exo)
    before = snapshot(ekf)
    with np.errstate(all="ignore"), pytest.raises(ValueError):
        ekf.step(float("inf"), GOOD_Z, exo)
    assert_same(snapshot(ekf), before)


@pytest.mark.parametrize("model", ["ratio", "kelsey"])
def test_a_copied_reference_filter_steps_as_the_original(flight_cfg, flight_case, model):
    """deepcopy (and pickle) copy numpy views as arrays of their own: a filter that kept flat
    views of its Jacobian buffers stepped its copy with a stale transition matrix (NIS 6.0903
    against the original's 6.0828 at sample 50, helper-5's find)."""
    samples = flight_samples(simulate(flight_case))
    est = Estimator(replace(flight_cfg, model=model), compiled=False)
    for s in samples[:50]:
        est.add(s)
    twin = copy.deepcopy(est)
    a, b = est.add(samples[50]), twin.add(samples[50])
    assert (a.nis, a.values, a.sigmas) == (b.nis, b.values, b.sigmas)
    assert np.array_equal(est.ekf.phi, twin.ekf.phi)
