"""The truth simulator: physics checks, Dt independence, eta minima, A, and the seeded noise."""

import math
from dataclasses import replace

import numpy as np
import pytest

from reentry_estimator.core.atmosphere import make_atmosphere
from reentry_estimator.core.case import Aero
from reentry_estimator.core.truth import TRUTH_STATES, TruthDynamics, simulate

ZERO_AERO = Aero(cx=0.0, cn_alpha=0.0, cm_alpha=0.0, cm_q=0.0, cl=0.0)


def body_to_ned(phi, theta, psi):
    """Rotation matrices (n, 3, 3), 3-2-1 Euler angles, body FRD to NED."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.stack([
        np.stack([ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp], -1),
        np.stack([ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp], -1),
        np.stack([-st, sf * ct, cf * ct], -1)], -2)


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
    pos = np.array([0.0, 0.0, -case.altitude0]) + v_ned[0] * t + 0.5 * case.gravity * t ** 2 * np.array([0, 0, 1.0])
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


@pytest.mark.parametrize("dt_a, dt_b, times", [
    (0.02, 0.03, (0.06, 0.6, 1.2, 1.8)),
    (0.02, 0.0125, (0.1, 0.6, 1.2, 2.0)),    # 0.0125 s samples fall between truth grid points
], ids=["0.02-vs-0.03", "0.02-vs-0.0125"])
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

    off = error(simulate(replace(case, dt=0.0125, duration=1.0)))   # 12.5 ms: off the 1 ms grid
    on = error(simulate(replace(case, dt=0.01, duration=1.0)))      # 10 ms: on the grid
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
    t_min, eta_min = eta_minima(fine_flight)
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
    assert np.allclose(f.specific_force[:, 0], case.aero.cx * qbar * case.vehicle.reference_area
                       / case.vehicle.mass, rtol=1e-12, atol=0)
    # The altitude is measured noise-free, falling from 100,000 ft.
    assert np.array_equal(f.altitude, -f.truth[:, 11]) and f.altitude[0] == case.altitude0
    assert np.all(np.diff(f.altitude) < 0)


def test_dynamics_at_the_initial_state(case):
    """Spot-check the 12-state RHS at t = 0 against hand-written Table 1 physics."""
    dyn = TruthDynamics(case)
    x = tuple(case.state0) + (0.0, 0.0, -case.altitude0)
    d = dyn(x)
    assert len(d) == len(TRUTH_STATES) == 12
    u, v, w, p = case.state0[:4]
    theta = case.state0[7]
    veh, aero, g = case.vehicle, case.aero, case.gravity
    qbar = 0.5 * make_atmosphere("kelsey").density(case.altitude0) * (u * u + w * w)
    alpha = math.atan(w / u)
    assert d[0] == pytest.approx(aero.cx * qbar * veh.reference_area / veh.mass - g * math.sin(theta), rel=1e-14)
    assert d[1] == pytest.approx(p * w, rel=1e-14)
    assert d[2] == pytest.approx(-aero.cn_alpha * alpha * qbar * veh.reference_area / veh.mass
                                 + g * math.cos(theta), rel=1e-14)
    assert d[4] == pytest.approx(qbar * veh.reference_area * veh.diameter / veh.iyy * aero.cm_alpha * alpha,
                                 rel=1e-14)
    assert d[3] == 0.0 and d[5] == 0.0
    assert d[11] == pytest.approx(-u * math.sin(theta) + w * math.cos(theta), rel=1e-14)


def test_same_seed_same_arrays_other_seed_other_noise(case):
    a, b = simulate(case), simulate(case)
    for name in ("t", "truth", "specific_force", "measured", "lateral_acceleration", "altitude",
                 "measured_specific_force"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    c = simulate(replace(case, seed=case.seed + 1))
    assert np.array_equal(c.truth, a.truth)                 # the flight itself does not change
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
    excess = np.mean(clean.lateral_acceleration ** 2 - clean.true_lateral_acceleration ** 2)
    assert excess == pytest.approx(2 * 0.25, rel=0.15)


def test_noise_statistics(case):
    """Measured minus true over a densely sampled flight: zero mean, the configured sigma."""
    flight = simulate(replace(case, dt=0.002))              # 1001 samples x 3 components per group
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
    assert np.allclose(b.measured[:, 3:] - b.truth[:, 3:6], 2 * (a.measured[:, 3:] - a.truth[:, 3:6]),
                       rtol=1e-12, atol=1e-15)


def test_diverging_flight_raises(case):
    with pytest.raises((FloatingPointError, ValueError, OverflowError, ZeroDivisionError)):
        simulate(replace(case, state0=(3657.6, 0.0, 63.8, 1e200, 1e200, 0.0, 0.0, -0.5, 0.0)))
