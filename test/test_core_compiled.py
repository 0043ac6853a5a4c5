"""The compiled hot paths (core/kernels) against the plain-Python reference they restate.

The models' equations are one source (core/models.py, core/flight_models.py, core/atmosphere.py),
which the reference runs as Python and the kernels compile: what these tests compare is the
compiled EKF step, RTS pass and truth march with their references (core/ekf.py, smoother.py,
truth.py), on every model. The equations themselves are checked by their Jacobians
(test_core_jacobians.py), the Monte Carlo consistency and the truths.

Every estimate of every model, both forms, and the truth agree to 3e-12 relative: each
component relative to its own size, or, where it passes through zero, to its standard deviation
(a covariance entry to sqrt(P_ii P_jj)), since a relative error of a zero is no measure (the
flight form's 16 states, Eq. 20's vector and the biases, carry the two orders of rounding apart to
1.03e-12 in Cl/CN_alpha after 100 samples, where the paper's 8 stayed under 1e-12). The
smoother is held to what its conditioning allows: its gain solves with P- of condition ~1e12
(variances from ~1 m^2/s^2 to ~1e-12 for the coefficients) and subtracts nearly equal
covariances, so the two orders of rounding (our loops, LAPACK's) part at ~1e-11 in x and ~1e-8
in P; SMOOTHED_X and SMOOTHED_P bound that. The batched path (Estimator.run, many samples a
kernel call) gives what the per-sample one gives, bit for bit. Also: the models' 1976
atmosphere against fluids' (the truth's), the errors the reference raises, how the path is
selected, and that the reference path never loads numba.
"""

import math
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from fluids.atmosphere import ATMOSPHERE_1976
from test_core_truth import NEW_TERMS

from reentry_estimator.core import atmosphere, kernels, long_runs
from reentry_estimator.core.atmosphere import KELSEY_CEILING, make_atmosphere
from reentry_estimator.core.ekf import ContinuousDiscreteEKF, Jump
from reentry_estimator.core.estimator import OUTLIER, Estimator, Rejected, flight_samples
from reentry_estimator.core.flight_models import PARAMETERS
from reentry_estimator.core.kernels import models as kernel_models
from reentry_estimator.core.kernels.ekf import CompiledEKF
from reentry_estimator.core.smoother import rts_smooth, smooth_records
from reentry_estimator.core.truth import fly, simulate

REL = 3e-12
SMOOTHED_X, SMOOTHED_P = 1e-10, 1e-7


def assert_close(ref, got, scale, what, rel=REL):
    ref, got = np.asarray(ref, dtype=float), np.asarray(got, dtype=float)
    bound = rel * np.maximum(np.abs(ref), scale)
    bad = np.abs(ref - got) > bound
    assert not bad.any(), (what, ref[bad], got[bad], bound[bad])


def assert_estimates_agree(ref, got):
    assert len(ref) == len(got)
    for k, (a, b) in enumerate(zip(ref, got)):
        sigma = np.sqrt(np.diag(a.P))
        assert_close(a.x, b.x, sigma, ("x", k))
        assert_close(a.P, b.P, np.outer(sigma, sigma), ("P", k))
        assert_close(a.eps, b.eps, sigma[-2:], ("eps", k))
        assert_close(a.coefficients, b.coefficients, a.coefficient_sigmas, ("coefficients", k))
        assert_close(a.coefficient_sigmas, b.coefficient_sigmas, 0.0, ("sigmas", k))
        assert_close(a.nis, b.nis, 0.0, ("nis", k))
        assert_close(a.mean_chi2, b.mean_chi2, 1.0, ("mean_chi2", k))  # the whitened innovations'
        assert (a.stamp, a.k, a.nis_dof, a.converged, a.excited, a.consistent) == (
            b.stamp,
            b.k,
            b.nis_dof,
            b.converged,
            b.excited,
            b.consistent,
        ), k


def run(cfg, samples, compiled, initial_state=None):
    """Every estimate, and the smoother's records, of one run (a rejected sample skipped, as
    Estimator.run skips it)."""
    est = Estimator(cfg, initial_state=initial_state, compiled=compiled)
    estimates, records = [], []
    for s in samples:
        try:
            e = est.add(s)
        except Rejected:
            continue
        if e is not None:
            estimates.append(e)
            ekf = est.ekf
            records.append((ekf.x, ekf.P, ekf.x_pred, ekf.P_pred, ekf.phi, ekf.Q_pred))
    assert isinstance(est.ekf, CompiledEKF if compiled else ContinuousDiscreteEKF)
    return estimates, records, est


@pytest.fixture(scope="module")
def paper_flight(case):
    return simulate(case)


@pytest.fixture(scope="module")
def imu_flight(flight_case):
    return simulate(flight_case)


@pytest.mark.parametrize("model, atmosphere", [("ratio", "kelsey"), ("kelsey", "kelsey"), ("kelsey", "us1976")])
def test_paper_form_estimates_agree(cfg, paper_flight, model, atmosphere):
    c = replace(cfg, model=model, atmosphere=atmosphere)
    samples = flight_samples(paper_flight)
    ref, ref_records, _ = run(c, samples, False, paper_flight.case.state0[:6])
    got, got_records, _ = run(c, samples, True, paper_flight.case.state0[:6])
    assert_estimates_agree(ref, got)
    for k, (a, b) in enumerate(zip(ref_records, got_records)):
        sigma = np.sqrt(np.diag(a[3]))
        assert_close(a[2], b[2], sigma, ("x-", k))
        assert_close(a[3], b[3], np.outer(sigma, sigma), ("P-", k))
        assert_close(a[4], b[4], 1.0, ("Phi", k))
    assert_smoothed_agree(ref_records)


@pytest.mark.parametrize(
    "model, gravity, attitude",
    [
        ("ratio", "attitude", True),
        ("ratio", "neglect", False),
        ("kelsey", "attitude", False),
        ("kelsey", "attitude", True),
    ],
)
def test_flight_form_estimates_agree(flight_cfg, imu_flight, model, gravity, attitude):
    """Process noise, every sensor measured (the IMU's orientation too), the jump gate armed."""
    c = replace(flight_cfg, model=model, gravity=gravity)
    samples = flight_samples(imu_flight, attitude=attitude)
    ref, ref_records, _ = run(c, samples, False)
    got, _, _ = run(c, samples, True)
    assert_estimates_agree(ref, got)
    assert_smoothed_agree(ref_records)


@pytest.mark.parametrize("measurements", ["velocity", "imu"])
@pytest.mark.parametrize("model", ["ratio", "kelsey"])
def test_every_parameter_and_the_imu_alone_agree(flight_cfg, imu_flight, model, measurements):
    """The whole vector (Eq. 20, the trim and cubic moments, the biases), and the IMU-only model."""
    c = replace(flight_cfg, model=model, measurements=measurements, parameters=PARAMETERS)
    samples = flight_samples(imu_flight, attitude=True)
    ref, _, _ = run(c, samples, False)
    got, _, _ = run(c, samples, True)
    assert_estimates_agree(ref, got)
    batched = [e for e in Estimator(c, compiled=True).run(samples) if e is not None]
    assert [e.x for e in batched] == [e.x for e in got]


@pytest.mark.parametrize("model", ["ratio", "kelsey"])
def test_a_held_coefficient_is_held_alike(flight_case, flight_cfg, model):
    """The damped flight: the incidence dies out and Cm_alpha's gain row is zeroed. At constant
    altitude F is constant, so Cx and a_x's bias are one unknown (P singular along their
    difference, which rounding then follows): the vector here leaves bias_ax out."""
    cfg = replace(flight_cfg, model=model, parameters=("cx", "cl", "cm_alpha", "bias_ay", "bias_az"))
    samples, c = long_runs.scenario("damped", flight_case, cfg, 1200)
    ref, _, _ = run(c, samples, False)
    got, _, _ = run(c, samples, True)
    assert sum(not e.excited for e in ref) > 100, sum(not e.excited for e in ref)
    assert_estimates_agree(ref, got)


def test_a_jump_restarts_both_paths_alike(flight_case, flight_cfg):
    """The looped replay: each pass starts with a jump the gate catches, and the states restart."""
    samples, c = long_runs.scenario("looped", flight_case, flight_cfg, 230)
    ref, _, ref_est = run(c, samples, False)
    got, _, got_est = run(c, samples, True)
    assert ref_est.jumps == got_est.jumps == 2
    assert_estimates_agree(ref, got)


def assert_smoothed_agree(records):
    xs, Ps = smooth_records(records, compiled=False)
    xc, Pc = smooth_records(records, compiled=True)
    sigma = np.sqrt(np.diagonal(Ps, axis1=1, axis2=2))
    assert_close(xs, xc, sigma, "smoothed x", SMOOTHED_X)
    assert_close(Ps, Pc, sigma[:, :, None] * sigma[:, None, :], "smoothed P", SMOOTHED_P)
    print(
        "smoothed: x",
        (np.abs(xs - xc) / np.maximum(np.abs(xs), sigma)).max(),
        "P",
        (np.abs(Ps - Pc) / (sigma[:, :, None] * sigma[:, None, :])).max(),
    )


def test_smoother_rejects_what_the_reference_rejects():
    n, N = 3, 5
    x = np.zeros((N, n))
    P = np.broadcast_to(np.eye(n), (N, n, n)).copy()
    bad = P.copy()
    bad[3] = -np.eye(n)
    for compiled in (False, True):
        with pytest.raises(ValueError, match=r"P_pred\[3\] is not positive definite.*k = 2"):
            rts_smooth(x, P, x, bad, P, 0 * P, compiled=compiled)


@pytest.mark.parametrize("terms", [{}, NEW_TERMS, dict(cx_per_mach=0.5)], ids=["eq2", "new-terms", "one-slope"])
@pytest.mark.parametrize("atmosphere", ["kelsey", "us1976"])
def test_truth_agrees(case, atmosphere, terms):
    """Off-grid samples too (Dt not a multiple of the truth step)."""
    c = replace(case, atmosphere=atmosphere, dt=0.0125, duration=0.5, aero=replace(case.aero, **terms))
    ref, got = fly(c, compiled=False), fly(c, compiled=True)
    assert np.array_equal(ref[0], got[0])
    for a, b in zip(ref[1:], got[1:]):
        assert_close(a, b, np.abs(a).max(axis=0), "truth")


def test_a_truth_the_kernel_cannot_fly_raises_as_the_reference_does(case):
    with pytest.raises(ValueError, match="ceiling"):
        fly(replace(case, altitude0=KELSEY_CEILING + 10.0, duration=0.1), compiled=True)


@pytest.mark.parametrize("path", ["reference", "compiled"])
def test_the_models_1976_atmosphere_is_fluids(path):
    """The restatement of ATMOSPHERE_1976's arithmetic that the models use (core/atmosphere.py),
    as Python and compiled, against fluids itself, which the truth flies."""
    source = atmosphere if path == "reference" else kernel_models
    for z in np.linspace(-500.0, 120e3, 997).tolist():
        assert source.us1976_density(z) == pytest.approx(ATMOSPHERE_1976(z).rho, rel=REL)
        assert source.us1976_sonic_speed(z) == pytest.approx(ATMOSPHERE_1976(z).v_sonic, rel=REL)
    assert math.isnan(source.us1976_sonic_speed(math.nan)) and math.isnan(source.us1976_density(math.inf))
    assert math.isnan(source.kelsey_density(KELSEY_CEILING + 1.0))
    with pytest.raises(ValueError, match="ceiling"):
        make_atmosphere("kelsey").density(KELSEY_CEILING + 1.0)


def started_filters(cfg, flight):
    """The paper's ratio-model filter, Python and compiled, after the first sample."""
    out = []
    for compiled in (False, True):
        est = Estimator(cfg, initial_state=flight.case.state0[:6], compiled=compiled)
        est.add(flight_samples(flight)[0])
        out.append(est.ekf)
    return out


def test_gate_and_errors_leave_both_filters_untouched(cfg, paper_flight):
    sample = flight_samples(paper_flight)[1]
    for ekf in started_filters(cfg, paper_flight):
        before = (list(ekf.x), ekf.P.copy(), ekf.t, ekf.k)
        with pytest.raises(Jump):
            ekf.step(0.02, [v + 100.0 for v in sample.measured], sample.lateral_acceleration, gate=20.0)
        with pytest.raises(ValueError, match="7 measurements"):
            ekf.step(0.02, list(sample.measured) + [0.0], sample.lateral_acceleration)
        with pytest.raises(ValueError, match="non-finite"):
            ekf.step(0.02, sample.measured, math.nan)
        assert (ekf.x, ekf.t, ekf.k) == (before[0], before[2], before[3])
        assert np.array_equal(ekf.P, before[1])


def test_compiled_filter_refuses_a_measurement_it_cannot_evaluate(cfg, paper_flight):
    ekf = started_filters(cfg, paper_flight)[1]
    sample = flight_samples(paper_flight)[1]
    with pytest.raises(TypeError, match="ContinuousDiscreteEKF"):
        ekf.step(0.02, None, sample.lateral_acceleration, measurement=lambda x: None)


def test_the_environment_selects_the_path(monkeypatch, cfg):
    monkeypatch.delenv(kernels.ENV, raising=False)
    assert kernels.wanted() and Estimator(cfg).compiled
    monkeypatch.setenv(kernels.ENV, "0")
    assert not kernels.wanted() and not Estimator(cfg).compiled
    assert kernels.wanted(True) and Estimator(cfg, compiled=True).compiled
    monkeypatch.setenv(kernels.ENV, "maybe")
    with pytest.raises(ValueError, match=kernels.ENV):
        kernels.wanted()


def test_the_reference_path_imports_no_numba(tmp_path):
    """The equations' one source is plain Python to the reference: with the compiled path off,
    both forms of both models run (the truth and the filter) and numba never loads."""
    from conftest import CASE_FILE, ESTIMATOR_FILE

    script = f"""
import sys
from dataclasses import replace
from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.estimator import Estimator, flight_samples
from reentry_estimator.core.params import load_params
from reentry_estimator.core.truth import simulate
case = read_case(load_params({str(CASE_FILE)!r}))
cfg = read_estimator(load_params({str(CASE_FILE)!r}, {str(ESTIMATOR_FILE)!r}))
samples = flight_samples(simulate(replace(case, duration=0.1)))
for form in ("flight", "paper"):
    for model in ("ratio", "kelsey"):
        c = replace(cfg, form=form, model=model, parameters=("cl", "cm_alpha"))
        est = Estimator(c, initial_state=case.state0[:6])
        assert len(list(est.run(samples))) == len(samples)
assert "numba" not in sys.modules, sorted(m for m in sys.modules if "numba" in m)
"""
    subprocess.run([sys.executable, "-c", script], env={**os.environ, kernels.ENV: "0"}, cwd=tmp_path, check=True)


def assert_identical(ref, got):
    """Bit for bit: every field, and the covariance."""
    assert len(ref) == len(got)
    for k, (a, b) in enumerate(zip(ref, got)):
        assert a == b, k
        if a is not None:
            assert np.array_equal(a.P, b.P), k


def batched_scenarios(cfg, flight_cfg, paper_flight, flight_case, imu_flight):
    """(name, cfg, samples, initial state): both forms, every model, held rows and jumps."""
    yield "paper ratio", cfg, flight_samples(paper_flight), paper_flight.case.state0[:6]
    yield (
        "paper kelsey us1976",
        replace(cfg, model="kelsey", atmosphere="us1976"),
        flight_samples(paper_flight),
        paper_flight.case.state0[:6],
    )
    for model, gravity, attitude in (
        ("ratio", "attitude", True),
        ("kelsey", "attitude", False),
        ("ratio", "neglect", True),
    ):  # angles given, not used
        yield (
            f"flight {model} {gravity}",
            replace(flight_cfg, model=model, gravity=gravity),
            flight_samples(imu_flight, attitude=attitude),
            None,
        )
    for name in ("damped", "looped"):
        samples, c = long_runs.scenario(name, flight_case, flight_cfg, 1200 if name == "damped" else 230)
        yield name, c, samples, None


def test_batched_steps_are_the_per_sample_steps(cfg, flight_cfg, paper_flight, flight_case, imu_flight):
    """Estimator.run (runs of samples in one kernel call) gives what add gives sample by sample."""
    for name, c, samples, init in batched_scenarios(cfg, flight_cfg, paper_flight, flight_case, imu_flight):
        ref, ref_records, one = run(c, samples, True, init)
        many, got_records = Estimator(c, initial_state=init), []
        got = list(many.run(samples, batch=97, history=got_records))  # batches that end anywhere, jumps too
        assert got[0] is None
        assert_identical(ref, got[1:])
        assert len(ref_records) == len(got_records)
        for k, (a, b) in enumerate(zip(ref_records, got_records)):
            assert all(np.array_equal(u, v) for u, v in zip(a, b)), (name, k)
        assert (one.tf, one.jumps, one.ekf.x, one.ekf.t, one.ekf.k) == (
            many.tf,
            many.jumps,
            many.ekf.x,
            many.ekf.t,
            many.ekf.k,
        ), name
        assert many.tc is not None and 0.0 < many.tc <= many.clock, name


@pytest.mark.parametrize("form", ["paper", "flight"])
def test_a_batch_stops_where_a_sample_is_refused(cfg, flight_cfg, paper_flight, imu_flight, form):
    """A non-finite input raises at its own sample, the ones before it stepped; the run goes on
    after it as add's would; the variances a sample brings change R from there on, alike."""
    c, flight, init = (
        (cfg, paper_flight, paper_flight.case.state0[:6]) if form == "paper" else (flight_cfg, imu_flight, None)
    )
    samples = flight_samples(flight)
    samples[5:9] = [replace(s, variances=(0.2, 0.3, 0.4, 1e-4, -1.0, math.nan, 0.01, 0.02, 0.03)) for s in samples[5:9]]
    samples[30] = replace(samples[30], measured=(math.nan,) + samples[30].measured[1:])
    one, many = Estimator(c, initial_state=init), Estimator(c, initial_state=init)

    def add(s):
        try:
            return [one.add(s)]
        except Rejected:  # the variances of samples 5-9 make outliers of some (skipped alike)
            return []

    ref = [e for s in samples[:30] for e in add(s)]
    before = sum(one.rejected.values())
    with pytest.raises(ValueError, match="non-finite"):
        one.add(samples[30])
    ref += [e for s in samples[31:] for e in add(s)]
    got, run = [], many.run(samples)
    with pytest.raises(ValueError, match="non-finite"):
        for e in run:
            got.append(e)
    assert len(got) == 30 - before
    got += list(many.run(samples[31:]))
    assert_identical(ref, got)
    assert np.array_equal(one.ekf.R, many.ekf.R) and one.ekf.R[0, 0] == 0.2


@pytest.mark.parametrize("form", ["paper", "flight"])
def test_the_default_path_steps_in_the_compiled_kernels(monkeypatch, cfg, flight_cfg, paper_flight, imu_flight, form):
    """With numba installed, an Estimator left to its default steps every sample after the first
    in the compiled kernels, batched (run) and one by one (add), the reference's update running
    only for a flight-form start's own partial update. Counted by calls, never by time: a bypass
    once showed only as a run five times slower, with every test still green."""
    from reentry_estimator.core.kernels import ekf as kernel_ekf

    monkeypatch.delenv(kernels.ENV, raising=False)
    calls = {"steps": [], "step": [], "_update": []}

    def counted(name, function, record):
        def wrapper(*args, **kwargs):
            out = function(*args, **kwargs)
            calls[name].append(record(out))
            return out

        return wrapper

    def stepped():
        return len(calls["steps"]) + len(calls["step"])

    monkeypatch.setattr(kernel_ekf, "steps", counted("steps", kernel_ekf.steps, lambda done: done))
    monkeypatch.setattr(kernel_ekf, "step", counted("step", kernel_ekf.step, lambda status: status))
    monkeypatch.setattr(
        ContinuousDiscreteEKF, "_update", counted("_update", ContinuousDiscreteEKF._update, lambda out: stepped())
    )
    c, flight, init = (
        (cfg, paper_flight, paper_flight.case.state0[:6]) if form == "paper" else (flight_cfg, imu_flight, None)
    )
    samples = flight_samples(flight)
    est = Estimator(c, initial_state=init)
    assert len(list(est.run(samples))) == len(samples)
    one = Estimator(c, initial_state=init)
    for s in samples:
        one.add(s)
    assert type(est.ekf) is type(one.ekf) is CompiledEKF
    assert sum(calls["steps"]) == len(samples) - 1, calls["steps"]
    assert calls["step"] == [0] * (len(samples) - 1), calls["step"]  # each completed (status 0)
    starts = [0, len(calls["steps"])]  # where each estimator started: no kernel call had been made yet
    assert set(calls["_update"]) <= (set() if form == "paper" else set(starts)), calls["_update"]


# The jump gate's dof: the measurements of one update, stated per configuration (the flight form's
# model.measured: u v w p q r a_x a_y a_z, or p q r a_x a_y a_z with the IMU alone, then the IMU's
# roll and pitch when it gives them). The paper's form has no gate (Eqs. 2-7 as they are).
GATED = {"velocity": 9, "velocity, orientation": 11, "imu": 6, "imu, orientation": 8}


@pytest.mark.parametrize("what", list(GATED))
def test_the_gate_is_the_chi_square_quantile_of_its_dof(flight_cfg, imu_flight, what):
    """An update whose NIS is the gate chi2.isf(jump_false_alarm, m) times (1 + 1e-6) is rejected
    as an outlier, one at (1 - 1e-6) times it is taken, on both paths, for the m of each
    configuration. The perturbation that puts the NIS there is found on the reference, ungated:
    the NIS is a quadratic in an offset d added to the measured q (S does not depend on z)."""
    from scipy.stats import chi2

    m = GATED[what]
    c = replace(flight_cfg, measurements=what.split(",")[0])
    samples = flight_samples(imu_flight, attitude="orientation" in what)
    k = 50
    assert len(Estimator(c).model.measured(samples[k])) == m
    gate = chi2.isf(c.jump_false_alarm, m)

    def offset(d):
        s = samples[k]
        return replace(s, measured=s.measured[:4] + (s.measured[4] + d,) + s.measured[5:])

    def ungated_nis(d):
        est = Estimator(c, compiled=False)  # replayed: a deepcopy shares the filter's workspaces
        est._gate = lambda dof: math.inf
        list(est.run(samples[:k]))
        return est.add(offset(d)).nis

    h = 10 * c.sigma_rate
    lo, mid, hi = (ungated_nis(d) for d in (-h, 0.0, h))
    a, b = (hi + lo - 2 * mid) / (2 * h * h), (hi - lo) / (2 * h)
    for factor, outlier in ((1 + 1e-6, True), (1 - 1e-6, False)):
        d = (-b + math.sqrt(b * b - 4 * a * (mid - factor * gate))) / (2 * a)
        assert ungated_nis(d) == pytest.approx(factor * gate, rel=1e-9)
        for compiled in (False, True):
            est = Estimator(c, compiled=compiled)
            out = list(est.run(samples[:k] + [offset(d)]))
            assert est.rejected[OUTLIER] == outlier and est.jumps == 0, (what, factor, compiled)
            assert len(out) == k + (not outlier)
