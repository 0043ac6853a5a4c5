"""The truth simulator: physics checks, Dt independence, eta minima, A, the seeded noise, and
the terms beyond Eq. 2 (trim moment, cubic static moment, Mach slopes, random walks)."""

import hashlib
import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import CASE_FILE
from fluids.atmosphere import ATMOSPHERE_1976
from scipy.stats import norm

from reentry_estimator.core import jsbsim_truth
from reentry_estimator.core import truth as truth_module
from reentry_estimator.core.atmosphere import make_atmosphere
from reentry_estimator.core.case import MACH_COEFFICIENTS, WALK_COEFFICIENTS, Aero, read_case
from reentry_estimator.core.montecarlo import band
from reentry_estimator.core.params import ParameterError, load_params
from reentry_estimator.core.truth import TRUTH_STATES, TruthDynamics, fly, sample_times, simulate, true_coefficients

ZERO_AERO = Aero(cx=0.0, cn_alpha=0.0, cm_alpha=0.0, cm_q=0.0, cl=0.0)


def body_to_ned(phi, theta, psi):
    """Rotation matrices (n, 3, 3), 3-2-1 Euler angles, body FRD to NED."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.stack(
        [
            np.stack([ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp], -1),
            np.stack([ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp], -1),
            np.stack([-st, sf * ct, cf * ct], -1),
        ],
        -2,
    )


def ned_velocity(truth):
    return np.einsum("nij,nj->ni", body_to_ned(truth[:, 6], truth[:, 7], truth[:, 8]), truth[:, :3])


def rows_at(flight, times):
    idx = [int(np.argmin(np.abs(flight.t - t))) for t in times]
    assert np.allclose(flight.t[idx], times, rtol=0, atol=1e-12)
    return flight.truth[idx]


def rel_diff(a, b):
    """Largest difference, relative to each state's magnitude (floored at 1e-3 of its unit)."""
    scale = np.maximum(np.abs(b).max(axis=0), 1e-3)
    return float((np.abs(a - b) / scale).max())


@pytest.mark.parametrize("rates", [(10.0, 0.0, 0.0), (10.0, 0.3, -0.2)], ids=["pure-spin", "coning"])
def test_without_aerodynamics_the_flight_is_ballistic(case, rates):
    """Zero aero coefficients: the NED velocity is v0 + g t e_down whatever the body does."""
    state0 = case.state0[:3] + rates + case.state0[6:]
    flight = simulate(replace(case, aero=ZERO_AERO, state0=state0, dt=0.01))
    v_ned = ned_velocity(flight.truth)
    expected = v_ned[0] + case.gravity * flight.t[:, None] * np.array([0.0, 0.0, 1.0])
    err = np.abs(v_ned - expected).max() / np.linalg.norm(v_ned[0])
    assert err < 1e-9, err
    # Position: x0 + v0 t + g t^2 / 2 down.
    t = flight.t[:, None]
    pos = np.array([0.0, 0.0, -case.altitude0]) + v_ned[0] * t + 0.5 * case.gravity * t**2 * np.array([0, 0, 1.0])
    assert np.abs(flight.truth[:, 9:12] - pos).max() / np.abs(pos).max() < 1e-9
    rates_t = flight.truth[:, 3:6]
    if rates[1:] == (0.0, 0.0):
        assert np.array_equal(rates_t, np.tile(rates, (len(flight.t), 1)))
        # Pure spin about the axis: phi = p t, theta and psi fixed.
        assert np.allclose(flight.truth[:, 6], rates[0] * flight.t, rtol=1e-12, atol=1e-15)
        assert np.all(flight.truth[:, 7] == case.state0[7]) and np.all(flight.truth[:, 8] == case.state0[8])
    else:
        # Torque-free symmetric body: p constant, the transverse rate keeps its magnitude.
        assert np.allclose(rates_t[:, 0], rates[0], rtol=1e-13, atol=0)
        transverse = np.hypot(rates_t[:, 1], rates_t[:, 2])
        assert np.allclose(transverse, math.hypot(*rates[1:]), rtol=1e-9, atol=0)
    # Unfelt gravity: no aerodynamics, no specific force.
    assert not flight.specific_force.any()


@pytest.mark.parametrize(
    "dt_a, dt_b, times",
    [
        (0.02, 0.03, (0.06, 0.6, 1.2, 1.8)),
        (0.02, 0.0125, (0.1, 0.6, 1.2, 2.0)),  # 0.0125 s samples fall between truth grid points
    ],
    ids=["0.02-vs-0.03", "0.02-vs-0.0125"],
)
def test_trajectory_does_not_depend_on_dt(case, dt_a, dt_b, times):
    a = rows_at(simulate(replace(case, dt=dt_a)), times)
    b = rows_at(simulate(replace(case, dt=dt_b)), times)
    assert rel_diff(a, b) < 1e-9


def test_off_grid_samples_are_as_accurate_as_grid_samples(case):
    """A sample between grid points (one partial RK4 step) is as close to a 4x finer reference
    integration as the samples on grid points are (both about 1e-8 relative for RK4 at 1 ms)."""
    ref = simulate(replace(case, dt=0.0025, duration=1.0, truth_step=0.00025))
    scale = np.maximum(np.abs(ref.truth).max(axis=0), 1e-3)

    def error(flight):
        idx = np.rint(flight.t / 0.0025).astype(int)
        assert np.allclose(ref.t[idx], flight.t, rtol=0, atol=1e-12)
        return (np.abs(flight.truth - ref.truth[idx]) / scale).max(axis=0)

    off = error(simulate(replace(case, dt=0.0125, duration=1.0)))  # 12.5 ms: off the 1 ms grid
    on = error(simulate(replace(case, dt=0.01, duration=1.0)))  # 10 ms: on the grid
    assert np.all(off <= 1.05 * on + 1e-12), (off, on)
    assert off.max() < 1e-6


@pytest.fixture(scope="module")
def fine_flight(case):
    """The Table 1 flight sampled every millisecond (the truth grid)."""
    return simulate(replace(case, dt=0.001))


def eta_minima(flight):
    eta = flight.resultant_angle_of_attack
    i = np.where((eta[1:-1] < eta[:-2]) & (eta[1:-1] <= eta[2:]))[0] + 1
    return flight.t[i], eta[i]


def test_eta_dips_below_a_tenth_of_a_degree_at_least_three_times(fine_flight):
    _t_min, eta_min = eta_minima(fine_flight)
    deep = eta_min[eta_min < math.radians(0.1)]
    assert len(deep) >= 3, np.degrees(eta_min)
    # ... while the coning motion starts at its 1 deg maximum.
    eta = fine_flight.resultant_angle_of_attack
    assert math.degrees(eta.max()) == pytest.approx(1.0, abs=1e-3)


def test_lateral_acceleration_is_qbar_s_cna_eta_over_m(case, fine_flight):
    f = fine_flight
    u, v, w = f.truth[:, 0], f.truth[:, 1], f.truth[:, 2]
    rho = np.array([make_atmosphere(case.atmosphere).density(h) for h in -f.truth[:, 11]])
    qbar = 0.5 * rho * (u * u + v * v + w * w)
    eta = np.sqrt(np.arctan(w / u) ** 2 + np.arctan(v / u) ** 2)
    expected = qbar * case.vehicle.reference_area * case.aero.cn_alpha * eta / case.vehicle.mass
    assert np.allclose(f.true_lateral_acceleration, expected, rtol=1e-12, atol=0)
    # A is noise-free in Table 1, so the measured A is the true one.
    assert case.sigma_specific_force == 0.0 and case.specific_force_bias == (0.0, 0.0, 0.0)
    assert np.allclose(f.lateral_acceleration, f.true_lateral_acceleration, rtol=1e-15, atol=0)
    # The axial specific force is Cx qbar S / m.
    assert np.allclose(
        f.specific_force[:, 0],
        case.aero.cx * qbar * case.vehicle.reference_area / case.vehicle.mass,
        rtol=1e-12,
        atol=0,
    )
    # The altitude is measured noise-free, falling from 100,000 ft.
    assert np.array_equal(f.altitude, -f.truth[:, 11]) and f.altitude[0] == case.altitude0
    assert np.all(np.diff(f.altitude) < 0)


def test_dynamics_at_the_initial_state(case):
    """Spot-check the 12-state RHS at t = 0 against hand-written Table 1 physics."""
    dyn = TruthDynamics(case)
    x = tuple(case.state0) + (0.0, 0.0, -case.altitude0)
    d = dyn(x)
    assert len(d) == len(TRUTH_STATES) == 12
    u, _v, w, p = case.state0[:4]
    theta = case.state0[7]
    veh, aero, g = case.vehicle, case.aero, case.gravity
    qbar = 0.5 * make_atmosphere("kelsey").density(case.altitude0) * (u * u + w * w)
    alpha = math.atan(w / u)
    assert d[0] == pytest.approx(aero.cx * qbar * veh.reference_area / veh.mass - g * math.sin(theta), rel=1e-14)
    assert d[1] == pytest.approx(p * w, rel=1e-14)
    assert d[2] == pytest.approx(
        -aero.cn_alpha * alpha * qbar * veh.reference_area / veh.mass + g * math.cos(theta), rel=1e-14
    )
    assert d[4] == pytest.approx(qbar * veh.reference_area * veh.diameter / veh.iyy * aero.cm_alpha * alpha, rel=1e-14)
    assert d[3] == 0.0 and d[5] == 0.0
    assert d[11] == pytest.approx(-u * math.sin(theta) + w * math.cos(theta), rel=1e-14)


def test_same_seed_same_arrays_other_seed_other_noise(case):
    a, b = simulate(case), simulate(case)
    for name in (
        "t",
        "truth",
        "specific_force",
        "measured",
        "lateral_acceleration",
        "altitude",
        "measured_specific_force",
    ):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    c = simulate(replace(case, seed=case.seed + 1))
    assert np.array_equal(c.truth, a.truth)  # the flight itself does not change
    noise_a, noise_c = a.measured - a.truth[:, :6], c.measured - c.truth[:, :6]
    assert not np.any(noise_a == noise_c)


def test_accelerometer_axes_have_their_own_noise_and_bias_and_a_comes_from_them(case):
    """A real IMU: independent noise per axis, a constant bias, and A = hypot of the noisy a_y, a_z."""
    noisy = replace(case, sigma_specific_force=0.5, specific_force_bias=(0.1, -0.2, 0.3), dt=0.002)
    f = simulate(noisy)
    err = f.measured_specific_force - f.specific_force
    assert np.allclose(err.mean(axis=0), [0.1, -0.2, 0.3], atol=4 * 0.5 / math.sqrt(len(f.t)))
    assert np.allclose(err.std(axis=0), 0.5, rtol=0.1)
    assert abs(np.corrcoef(err.T)[0, 1]) < 0.1 and abs(np.corrcoef(err.T)[1, 2]) < 0.1
    assert np.array_equal(f.measured_lateral, f.measured_specific_force[:, 1:])
    assert np.allclose(f.lateral_acceleration, np.hypot(*f.measured_specific_force[:, 1:].T), rtol=1e-15, atol=0)
    # Noise on the components biases |A| upwards (E A^2 = A_true^2 + 2 sigma^2 without bias).
    clean = simulate(replace(noisy, specific_force_bias=(0.0, 0.0, 0.0)))
    excess = np.mean(clean.lateral_acceleration**2 - clean.true_lateral_acceleration**2)
    assert excess == pytest.approx(2 * 0.25, rel=0.15)


def test_noise_statistics(case):
    """Measured minus true over a densely sampled flight: zero mean, the configured sigma."""
    flight = simulate(replace(case, dt=0.002))  # 1001 samples x 3 components per group
    noise = flight.measured - flight.truth[:, :6]
    for cols, sigma in ((slice(0, 3), case.sigma_velocity), (slice(3, 6), case.sigma_rate)):
        e = noise[:, cols].ravel()
        n = e.size
        assert abs(e.mean()) < 4 * sigma / math.sqrt(n)
        assert e.std() == pytest.approx(sigma, rel=4 * math.sqrt(0.5 / n))  # 4 sigma of the sd
        # Components are uncorrelated.
        c = np.corrcoef(noise[:, cols].T)
        assert np.abs(c - np.eye(3)).max() < 4 / math.sqrt(len(flight.t))


def test_noise_streams_are_independent_of_each_other(case):
    """Changing the rate sigma does not change the velocity noise draws."""
    a = simulate(case)
    b = simulate(replace(case, sigma_rate=2 * case.sigma_rate, sigma_altitude=5.0))
    assert np.array_equal(a.measured[:, :3], b.measured[:, :3])
    assert np.allclose(
        b.measured[:, 3:] - b.truth[:, 3:6], 2 * (a.measured[:, 3:] - a.truth[:, 3:6]), rtol=1e-12, atol=1e-15
    )


def test_diverging_flight_raises(case):
    with pytest.raises((FloatingPointError, ValueError, OverflowError, ZeroDivisionError)):
        simulate(replace(case, state0=(3657.6, 0.0, 63.8, 1e200, 1e200, 0.0, 0.0, -0.5, 0.0)))


# The aero.* beyond Eq. 2, all non-zero (slopes large enough to show within a 2 s flight).
MACH_TERMS = dict(
    cm_0=0.004,
    cm_alpha3=-30.0,
    cx_per_mach=0.5,
    cn_alpha_per_mach=-2.0,
    cm_alpha_per_mach=0.3,
    cm_q_per_mach=40.0,
    cl_per_mach=0.01,
)
# Walk densities that move each coefficient by sqrt(q 0.5 s) within 0.5 s: Cx 0.01, CN_alpha 0.2,
# Cm_alpha 0.05, Cm_q 2, Cl 1e-3, Cm_0 1e-3, Cm_alpha3 5.
WALKS = dict(
    cx_walk=2e-4,
    cn_alpha_walk=0.08,
    cm_alpha_walk=5e-3,
    cm_q_walk=8.0,
    cl_walk=2e-6,
    cm_0_walk=2e-6,
    cm_alpha3_walk=50.0,
)
NEW_TERMS = dict(MACH_TERMS, **WALKS)

# sha256 of truth + specific force of config/table1.yaml's flight as commit 0e3cd30 flew it,
# before these terms: both atmospheres, either path (the two agreed to the bit there).
TODAY = {"kelsey": "e0d1fb56cde2e284", "us1976": "6b003e138809f135"}


@pytest.mark.parametrize("compiled", [False, True], ids=["reference", "compiled"])
@pytest.mark.parametrize("atmosphere", ["kelsey", "us1976"])
def test_with_the_new_terms_zero_the_flight_is_todays_to_the_bit(flight_case, monkeypatch, atmosphere, compiled):
    """And no Mach number is computed: the reference never asks for a speed of sound."""
    from reentry_estimator.core.kernels import truth as kernel

    c = replace(flight_case, atmosphere=atmosphere)
    assert c.aero == Aero(**{n: getattr(c.aero, n) for n in MACH_COEFFICIENTS})
    monkeypatch.setattr(truth_module, "ATMOSPHERE_1976", None)
    _, truth, sforce = fly(c, compiled=compiled)
    assert hashlib.sha256(truth.tobytes() + sforce.tobytes()).hexdigest()[:16] == TODAY[atmosphere]
    assert kernel.pack(TruthDynamics(c))[1] is None  # the march compiled without Mach code


def mach_of(x, altitude):
    """An independent M = V / a(h) from fluids' 1976 speed of sound."""
    return math.sqrt(x[0] ** 2 + x[1] ** 2 + x[2] ** 2) / ATMOSPHERE_1976(altitude).v_sonic


def test_the_new_terms_enter_the_rhs_as_defined(case):
    """Hand-written moments and forces at a state off the initial one (another Mach number), at
    a time between two grid points: the walks there are the line between their grid values."""
    c = replace(case, aero=replace(case.aero, **NEW_TERMS))
    dyn = TruthDynamics(c)
    x = (3500.0, 40.0, -60.0, 5.0, 0.3, -0.2, 0.3, -0.4, 0.1, 100.0, 20.0, -28000.0)
    i, s = 3, 0.25
    d = dyn(x, i, s)
    walk = dict(zip(WALK_COEFFICIENTS, 0.75 * dyn.walk[i] + 0.25 * dyn.walk[i + 1]))
    assert all(walk.values())
    veh, a, g = c.vehicle, c.aero, c.gravity
    u, v, w, p, q, r, phi, theta = x[:8]
    v2 = u * u + v * v + w * w
    qbar = 0.5 * make_atmosphere(c.atmosphere).density(28000.0) * v2
    alpha, beta = math.atan(w / u), math.atan(v / u)
    dm = mach_of(x, 28000.0) - mach_of(c.state0, c.altitude0)
    assert abs(dm) > 0.3
    cx, cna, cma, cmq, cl = (getattr(a, n) + getattr(a, n + "_per_mach") * dm + walk[n] for n in MACH_COEFFICIENTS)
    cm_0, cm_alpha3 = a.cm_0 + walk["cm_0"], a.cm_alpha3 + walk["cm_alpha3"]
    cma_eff = cma + cm_alpha3 * (alpha**2 + beta**2)
    qs_m, qsd_i = qbar * veh.reference_area / veh.mass, qbar * veh.reference_area * veh.diameter / veh.iyy
    k, rate = 1.0 - veh.ixx / veh.iyy, veh.diameter / (2.0 * math.sqrt(v2))
    expected = (
        cx * qs_m - g * math.sin(theta) - w * q + v * r,
        -cna * beta * qs_m + g * math.sin(phi) * math.cos(theta) - u * r + p * w,
        -cna * alpha * qs_m + g * math.cos(phi) * math.cos(theta) - v * p + q * u,
        cl * qbar * veh.reference_area * veh.diameter / veh.ixx,
        qsd_i * (cm_0 + cma_eff * alpha + cmq * q * rate) + k * p * r,
        qsd_i * (-cma_eff * beta + cmq * r * rate) - k * p * q,
    )
    assert d[:6] == pytest.approx(expected, rel=1e-13)
    # The trim moment is about the body y axis alone, qbar S d Cm_0 / I_y, whatever the roll angle.
    untrimmed = TruthDynamics(replace(c, aero=replace(c.aero, cm_0=0.0)))(x, i, s)
    assert d[4] - untrimmed[4] == pytest.approx(qsd_i * a.cm_0, rel=1e-9)  # its walk stays
    assert d[:4] + d[5:] == untrimmed[:4] + untrimmed[5:]
    # The accelerometer's specific force is the one of the Mach-dependent, walked Cx and CN_alpha.
    assert dyn.air(x, i, s)[3] == pytest.approx((cx * qs_m, -cna * beta * qs_m, -cna * alpha * qs_m), rel=1e-13)


def planar(case, alpha0=0.0):
    """The Table 1 case without roll, starting at incidence alpha0 in the pitch plane."""
    u = case.state0[0]
    return replace(case, state0=(u, 0.0, u * math.tan(alpha0), 0.0, 0.0, 0.0, 0.0, case.state0[7], 0.0), dt=0.001)


def test_a_trim_moment_holds_the_body_at_its_trim_incidence(case):
    """Without roll, Cm_0 > 0 makes the body oscillate about alpha_trim = -Cm_0 / Cm_alpha (the
    static balance; the pitch damping and the turning flight path move it by a few percent),
    nose up, and the path bends up: the mean pitch rate rises."""
    cm_0 = 0.01
    base = simulate(planar(case))
    trimmed = simulate(planar(replace(case, aero=replace(case.aero, cm_0=cm_0))))
    alpha_trim = -cm_0 / case.aero.cm_alpha
    mean_alpha = [np.arctan(f.truth[:, 2] / f.truth[:, 0]).mean() for f in (base, trimmed)]
    assert abs(mean_alpha[0]) < 0.01 * alpha_trim
    assert mean_alpha[1] == pytest.approx(alpha_trim, rel=0.05)
    assert trimmed.truth[:, 4].mean() - base.truth[:, 4].mean() > 0.005


def alpha_zero_crossings(flight):
    a = np.arctan(flight.truth[:, 2] / flight.truth[:, 0])
    i = np.where(np.sign(a[1:]) != np.sign(a[:-1]))[0]
    return flight.t[i] - a[i] * (flight.t[i + 1] - flight.t[i]) / (a[i + 1] - a[i])


def test_the_cubic_moment_stiffens_as_harmonic_balance_says(case):
    """A 5 deg pitch oscillation with Cm_alpha3 < 0 runs at the frequency of the linear moment
    Cm_alpha + 3/4 Cm_alpha3 A^2 (first harmonic of a Duffing oscillator of amplitude A), not at
    Cm_alpha's: the first quarter period agrees with the former to 0.5 %, 10 % off the latter."""
    A, cm_alpha3 = math.radians(5.0), MACH_TERMS["cm_alpha3"]
    cubic = replace(case.aero, cm_alpha3=cm_alpha3)
    equivalent = replace(case.aero, cm_alpha=case.aero.cm_alpha + 0.75 * cm_alpha3 * A * A)
    t_lin, t_cubic, t_eq = (
        alpha_zero_crossings(simulate(planar(replace(case, aero=a), A)))[0] for a in (case.aero, cubic, equivalent)
    )
    assert t_cubic == pytest.approx(t_eq, rel=0.005)
    assert t_lin / t_eq - 1.0 > 0.1


def independent_coefficients(flight):
    """c + slope (M - M0) per sample, M from the truth states and fluids."""
    c = flight.case
    mach = np.array([mach_of(x, -x[11]) for x in flight.truth])
    dm = mach - mach_of(c.state0, c.altitude0)
    return mach, {n: getattr(c.aero, n) + getattr(c.aero, n + "_per_mach") * dm for n in MACH_COEFFICIENTS}


def test_mach_slopes_move_the_coefficients_with_the_true_mach_number(case):
    """A level flight: drag slows it, so M falls from M0 and each coefficient moves by
    slope (M - M0); the accelerometer senses the Mach-dependent Cx and CN_alpha, and the
    extra drag of Cx's slope (Cx more negative as M falls) costs the speed it integrates to."""
    level = replace(case, state0=case.state0[:7] + (0.0, 0.0), dt=0.01)
    base = simulate(level)
    flight = simulate(replace(level, aero=replace(level.aero, **MACH_TERMS)))
    got = true_coefficients(flight)
    mach, expected = independent_coefficients(flight)
    assert np.all(np.diff(got["mach"]) < 0) and got["mach"][0] - got["mach"][-1] > 0.01
    assert np.allclose(got["mach"], mach, rtol=1e-14, atol=0)
    for n in MACH_COEFFICIENTS:
        assert got[n][0] == getattr(level.aero, n)  # the aero.* values hold at the start
        assert np.allclose(got[n], expected[n], rtol=1e-12, atol=1e-15), n
    assert np.all(got["cx"][1:] < level.aero.cx) and np.all(got["cn_alpha"][1:] > level.aero.cn_alpha)
    assert np.array_equal(got["cm_0"], np.full(len(flight.t), MACH_TERMS["cm_0"]))
    assert np.array_equal(got["cm_alpha3"], np.full(len(flight.t), MACH_TERMS["cm_alpha3"]))
    u, v, w = flight.truth[:, :3].T
    rho = np.array([make_atmosphere(level.atmosphere).density(h) for h in -flight.truth[:, 11]])
    qs_m = 0.5 * rho * (u * u + v * v + w * w) * level.vehicle.reference_area / level.vehicle.mass
    assert np.allclose(flight.specific_force[:, 0], got["cx"] * qs_m, rtol=1e-12, atol=0)
    assert np.allclose(
        flight.true_lateral_acceleration, got["cn_alpha"] * qs_m * flight.resultant_angle_of_attack, rtol=1e-12, atol=0
    )
    drag_only = simulate(replace(level, aero=replace(level.aero, cx_per_mach=MACH_TERMS["cx_per_mach"])))
    speed = [np.sqrt((f.truth[-1, :3] ** 2).sum()) for f in (base, drag_only)]
    extra = np.trapezoid(drag_only.specific_force[:, 0] - base.specific_force[:, 0], drag_only.t)
    assert extra < -0.1
    assert speed[1] - speed[0] == pytest.approx(extra, rel=0.01)


def test_without_slopes_the_true_coefficients_are_constant(case):
    """The Table 1 flight: descending into colder air its M rises (the speed of sound falls
    faster than drag and gravity change the speed), and with no slope nothing follows it."""
    flight = simulate(replace(case, aero=replace(case.aero, cm_0=0.001, cm_alpha3=-5.0)))
    got = true_coefficients(flight)
    mach, _ = independent_coefficients(flight)
    assert np.allclose(got["mach"], mach, rtol=1e-14, atol=0) and got["mach"][-1] > got["mach"][0]
    for n in MACH_COEFFICIENTS + ("cm_0", "cm_alpha3"):
        assert np.array_equal(got[n], np.full(len(flight.t), getattr(flight.case.aero, n))), n
    assert set(got) == set(MACH_COEFFICIENTS) | {"cm_0", "cm_alpha3", "mach"}


def walking(case, **walks):
    """The Table 1 case, 0.5 s at 80 Hz (Dt not a multiple of the truth step: samples between
    grid points), its coefficients walking with ``walks`` (WALKS by default)."""
    return replace(case, dt=0.0125, duration=0.5, aero=replace(case.aero, **(walks or WALKS)))


def test_a_walk_is_the_flights_coefficients_drawn_from_its_seed(case):
    """The forces the truth flies and the accelerometers sense are those of the walked
    coefficients true_coefficients gives; the walk comes from the seed (the same seed, the same
    flight; another, another), in a stream of its own: the measurement noise is the seed's
    without a walk, and one coefficient's density does not change another's draws."""
    c = walking(case)
    f = simulate(c)
    got = true_coefficients(f)
    for n in WALK_COEFFICIENTS:
        assert got[n][0] == getattr(c.aero, n) and np.all(got[n][1:] != got[n][0]), n
    u, v, w = f.truth[:, :3].T
    rho = np.array([make_atmosphere(c.atmosphere).density(h) for h in -f.truth[:, 11]])
    qs_m = 0.5 * rho * (u * u + v * v + w * w) * c.vehicle.reference_area / c.vehicle.mass
    assert np.allclose(f.specific_force[:, 0], got["cx"] * qs_m, rtol=1e-12, atol=0)
    assert np.allclose(
        f.true_lateral_acceleration, got["cn_alpha"] * qs_m * f.resultant_angle_of_attack, rtol=1e-12, atol=0
    )
    assert np.array_equal(simulate(c).truth, f.truth)
    assert not np.any(simulate(replace(c, seed=c.seed + 1)).truth[1:] == f.truth[1:])
    still = simulate(walking(case, cx_walk=0.0))
    assert np.allclose(f.measured - f.truth[:, :6], still.measured - still.truth[:, :6], rtol=0, atol=1e-9)
    assert np.allclose(
        f.measured_specific_force - f.specific_force,
        still.measured_specific_force - still.specific_force,
        rtol=0,
        atol=1e-12,
    )
    # The walk's increments (normalised: standard normal) are none of the noise's draws.
    z_walk = np.diff(TruthDynamics(c).walk, axis=0) / np.sqrt(np.array(list(WALKS.values())) * c.truth_step)
    z_noise = np.hstack(
        [(f.measured - f.truth[:, :6])[:, :3] / c.sigma_velocity, (f.measured - f.truth[:, :6])[:, 3:] / c.sigma_rate]
    )
    assert np.abs(np.subtract.outer(z_noise.ravel(), z_walk.ravel())).min() > 1e-11
    alone = TruthDynamics(walking(case, cm_alpha_walk=WALKS["cm_alpha_walk"])).walk
    assert np.array_equal(alone[:, 2], TruthDynamics(c).walk[:, 2]) and not alone[:, [0, 1, 3, 4, 5, 6]].any()


def test_a_walking_flight_compiled_is_the_references(case):
    """The walks without Mach slopes (test_core_compiled flies them with the slopes)."""
    c = walking(case)
    ref, got = fly(c, compiled=False), fly(c, compiled=True)
    assert np.array_equal(ref[0], got[0])
    for a, b in zip(ref[1:], got[1:]):
        assert np.all(np.abs(a - b) <= 3e-12 * np.maximum(np.abs(a), np.abs(a).max(axis=0))), "truth"


WALK_RUNS = 200


def test_the_walks_are_wiener_processes_of_their_densities(case):
    """Over WALK_RUNS seeds the walks at the samples have a Wiener process's moments. Normalised,
    Z = W(T) / sqrt(q T), H = W(T/2) / sqrt(q T / 2) and D = (W(T) - W(T/2)) / sqrt(q T / 2) are
    standard normal, each coefficient's H and D independent, different coefficients' Z
    independent. So mean Z^2 and mean D^2 over the seeds are chi-square(N) / N, and mean H D and
    mean Z_a Z_b are 0 with sd 1/sqrt(N). Each of those 42 checks at 5% / 42 (Bonferroni), so a
    right walk fails any with at most 5%."""
    checks = 2 * 7 + 7 + 21
    lo, hi = band(WALK_RUNS, WALK_RUNS, level=1.0 - 0.05 / checks)
    z_max = norm.ppf(1.0 - 0.025 / checks) / math.sqrt(WALK_RUNS)
    q = np.array([WALKS[n + "_walk"] for n in WALK_COEFFICIENTS])
    c = walking(case)
    base = np.array([getattr(c.aero, n) for n in WALK_COEFFICIENTS])
    half = len(sample_times(c)) // 2
    T = float(sample_times(c)[-1])
    walks = []
    for seed in range(1, WALK_RUNS + 1):
        got = true_coefficients(simulate(replace(c, seed=seed)))
        walks.append([got[n][[half, -1]] for n in WALK_COEFFICIENTS])
    w = np.array(walks) - base[None, :, None]  # (runs, coefficients, (T/2, T))
    Z = w[:, :, 1] / np.sqrt(q * T)
    H = w[:, :, 0] / np.sqrt(q * T / 2)
    D = (w[:, :, 1] - w[:, :, 0]) / np.sqrt(q * T / 2)
    failed = [f"{n}: mean Z^2 {m:.3f}" for n, m in zip(WALK_COEFFICIENTS, (Z**2).mean(0)) if not lo <= m <= hi]
    failed += [f"{n}: mean D^2 {m:.3f}" for n, m in zip(WALK_COEFFICIENTS, (D**2).mean(0)) if not lo <= m <= hi]
    failed += [f"{n}: mean H D {m:+.3f}" for n, m in zip(WALK_COEFFICIENTS, (H * D).mean(0)) if abs(m) > z_max]
    C = Z.T @ Z / WALK_RUNS
    failed += [
        f"{WALK_COEFFICIENTS[a]} {WALK_COEFFICIENTS[b]}: mean Z Z {C[a, b]:+.3f}"
        for a in range(7)
        for b in range(a + 1, 7)
        if abs(C[a, b]) > z_max
    ]
    assert not failed, (f"band [{lo:.3f}, {hi:.3f}], |mean product| <= {z_max:.3f}", failed)


def test_a_walk_density_must_be_a_nonnegative_number():
    params = load_params(str(CASE_FILE))
    params["aero.cm_alpha_walk"] = -1e-9
    with pytest.raises(ParameterError, match=r"aero\.cm_alpha_walk"):
        read_case(params)


def test_jsbsim_refuses_a_walk(case):
    """JSBSim's aircraft file has coefficients of its state: it cannot fly a drawn walk."""
    with pytest.raises(ValueError, match=r"aero\.cl_walk: JSBSim flies no random walk"):
        jsbsim_truth.fly(walking(case, cl_walk=1e-6))
