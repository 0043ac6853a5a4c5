"""The truth: a flat-earth rigid-body 6-DOF flight with gravity, and its measurements.

Conventions. Inertial frame NED (x north, y east, z down), body frame FRD (x forward along
the axis of symmetry, y right, z down), Euler angles 3-2-1 (psi, theta, phi); altitude h = -z.
Angle of attack alpha = atan(w/u), sideslip beta = atan(v/u) (Eqs. 4-5). The aerodynamic force
in body axes is X = Cx qS, Y = -CN_alpha beta qS, Z = -CN_alpha alpha qS: the side force
*restores* (a positive v pushes back toward -y), the physical sign noted under Eq. 2, and it
mirrors the normal force, as a body of revolution requires. Moments: L = Cl qSd,
M = qSd (Cm_0 + Cm_alpha' alpha + Cm_q q d/2V), N = qSd (-Cm_alpha' beta + Cm_q r d/2V).

Beyond Eq. 2 (each 0 in Table 1, where these reduce to the paper's):

* Cubic static moment: Cm = Cm_alpha eta + Cm_alpha3 eta^3 along the resultant incidence,
  eta^2 = alpha^2 + beta^2, so that Cm_alpha' = Cm_alpha + Cm_alpha3 eta^2 in both planes.
* Trim moment Cm_0 (a centre-of-gravity offset, a small asymmetry): fixed in the body, about
  its y axis: dq/dt gains qbar S d Cm_0 / I_y. Being body-fixed it rolls with the body: in
  non-rolling axes it appears in pitch and in yaw alike, turning at the roll rate p (the trim
  incidence a non-rolling body would hold becomes a coning at p; roll resonance where p nears
  the pitch frequency).
* Mach dependence: c(M) = c + c_per_mach (M - M0) for c in Cx, CN_alpha, Cm_alpha, Cm_q, Cl,
  with M = V / a(h) and M0 the initial state's, so the ``aero.*`` values hold at the start.
  The speed of sound a = sqrt(gamma R T) is the 1976 Standard Atmosphere's (fluids'
  ``v_sonic``) whichever atmosphere gives the density: Eq. 7 has a density and no temperature,
  and one speed of sound keeps a case's Mach numbers the same whichever density it flies.
  With every slope 0, M is not computed (the flight is Eq. 2's to the bit).
* Random walks: c(t) = c(M) + W_c(t) for c in WALK_COEFFICIENTS (those of the Mach slopes,
  ``cm_0`` and ``cm_alpha3``), W_c a Wiener process of density ``aero.<c>_walk`` (the model
  the filter has of every coefficient it estimates, ``estimator.process_noise.<c>``), W_c(0) =
  0. It is drawn exactly where the march needs it: at the grid points t_i = i h of the RK4
  step h, W_c(t_i) sums independent increments N(0, q_c h); between them (the RK4 stages, a
  partial step to a sample time) W_c is the straight line between its grid values, which RK4
  integrates as it is. The increments come from the case's seed (``noise.seed``), in a stream
  of their own (a child of the seed's SeedSequence), so each seed is one reproducible flight,
  seeds are independent, and the measurement noise draws (:func:`measure`) are those of a
  flight without a walk. With every density 0 nothing is drawn (the flight is the same for
  every seed, to the bit).

The accelerometers sense the specific force of the aerodynamic force alone (gravity is not
felt): a = (X, Y, Z)/m, and A = sqrt(a_y^2 + a_z^2) is Eq. 12. As a real IMU does, each axis
gets its own noise (``noise.specific_force``) and constant bias (``noise.specific_force_bias``),
and the measured A comes from those noisy components (so |A| is biased upwards by the noise,
as it is in flight; the paper's A is noise-free, which is the zero-noise case).

The state is integrated with classical RK4 on a fixed grid of step ``truth_step``; a sample
time between grid points is reached by one partial step from the grid point before it, so the
trajectory is the same whatever the sample interval Dt.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from fluids.atmosphere import ATMOSPHERE_1976

from .atmosphere import make_atmosphere
from .case import MACH_COEFFICIENTS, WALK_COEFFICIENTS, Case
from .kernels import wanted as compiled_wanted

TRUTH_STATES = ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi", "north", "east", "down")
# A true flight as fly() gives it: (times (N+1,), truth (N+1, 12), specific force (N+1, 3)).
FlightPath = tuple[np.ndarray, np.ndarray, np.ndarray]
WALK_STREAM = 0  # the random walks' child of the seed's SeedSequence (spawn key)


def sample_times(case: Case) -> np.ndarray:
    """The sample times k Dt, k = 0..N, N = round(duration / Dt)."""
    return case.dt * np.arange(round(case.duration / case.dt) + 1)


def grid_positions(times: np.ndarray, h: float) -> list[tuple[int, float]]:
    """Where the march of step h reaches each sample time: (i, s), t_i = i h the last grid point
    at or before it (to 1e-9 h), s the fraction of a step beyond it (0 on the grid)."""
    out, i = [], 0
    for tk in times.tolist():
        while (i + 1) * h <= tk + 1e-9 * h:
            i += 1
        partial = tk - i * h
        out.append((i, 0.0 if partial <= 1e-9 * h else partial / h))
    return out


def draw_walk(case: Case, densities: Sequence[float]) -> np.ndarray:
    """W (grid points, len(WALK_COEFFICIENTS)): the walks at t_i = i h, from W(0) = 0 by
    increments N(0, q h) per step, one more grid point than the last sample needs. Every
    column is drawn whatever its density, so one density never changes another's draws."""
    h = case.truth_step
    steps = int(sample_times(case)[-1] / h) + 2
    rng = np.random.default_rng(np.random.SeedSequence(case.seed, spawn_key=(WALK_STREAM,)))
    z = rng.standard_normal((steps, len(WALK_COEFFICIENTS)))
    return np.vstack([np.zeros(len(WALK_COEFFICIENTS)), np.cumsum(z * np.sqrt(np.asarray(densities) * h), axis=0)])


class TruthDynamics:
    """Right-hand side of the 12-state rigid-body equations for one case."""

    def __init__(self, case: Case) -> None:
        v = case.vehicle
        self.case = case
        self.atmosphere = make_atmosphere(case.atmosphere)
        self.s_m = v.reference_area / v.mass
        self.sd_ix = v.reference_area * v.diameter / v.ixx
        self.sd_i = v.reference_area * v.diameter / v.iyy
        self.k = 1.0 - v.ixx / v.iyy
        self.half_d = 0.5 * v.diameter
        self.g = case.gravity
        a = case.aero
        self.coefficients0 = tuple(getattr(a, c) for c in WALK_COEFFICIENTS)
        self.slopes = tuple(getattr(a, f"{c}_per_mach") for c in MACH_COEFFICIENTS)
        self.x0 = tuple(case.state0) + (0.0, 0.0, -case.altitude0)
        self.mach0 = self.mach(self.x0) if any(self.slopes) else None
        densities = [getattr(a, f"{c}_walk") for c in WALK_COEFFICIENTS]
        self.walk = draw_walk(case, densities) if any(densities) else None

    @staticmethod
    def mach(x: Sequence[float]) -> float:
        """M = V / a(h), a the 1976 Standard Atmosphere's speed of sound whatever gives the density."""
        u, v, w = x[0], x[1], x[2]
        return math.sqrt(u * u + v * v + w * w) / ATMOSPHERE_1976(-x[11]).v_sonic

    def coefficients(self, x: Sequence[float], i: int = 0, s: float = 0.0) -> tuple[float, ...]:
        """Cx CN_alpha Cm_alpha Cm_q Cl Cm_0 Cm_alpha3 (WALK_COEFFICIENTS) at state x and time
        t = (i + s) h: the ``aero.*`` values moved along their Mach slopes from M0, plus the
        walks at t ((1 - s) W(t_i) + s W(t_i+1)); those values themselves when there are neither."""
        c = self.coefficients0
        if self.mach0 is not None:
            dm = self.mach(x) - self.mach0
            c = tuple(c0 + slope * dm for c0, slope in zip(c, self.slopes)) + c[len(self.slopes) :]
        if self.walk is not None:
            w = ((1.0 - s) * self.walk[i] + s * self.walk[i + 1]).tolist()
            c = tuple(cj + wj for cj, wj in zip(c, w))
        return c

    def air(
        self, x: Sequence[float], i: int = 0, s: float = 0.0
    ) -> tuple[float, float, float, tuple[float, float, float], tuple[float, ...]]:
        """Dynamic pressure, alpha, beta, the body aerodynamic specific force and the coefficients
        (:meth:`coefficients`) at state x and time (i + s) h."""
        u, v, w = x[0], x[1], x[2]
        speed2 = u * u + v * v + w * w
        qbar = 0.5 * self.atmosphere.density(-x[11]) * speed2
        alpha = math.atan(w / u)
        beta = math.atan(v / u)
        c = self.coefficients(x, i, s)
        f = qbar * self.s_m
        return qbar, alpha, beta, (c[0] * f, -c[1] * beta * f, -c[1] * alpha * f), c

    def __call__(self, x: Sequence[float], i: int = 0, s: float = 0.0) -> tuple[float, ...]:
        """The rate of the state x at time (i + s) h (time enters through the walks alone)."""
        u, v, w, p, q, r, phi, theta, psi = x[:9]
        qbar, alpha, beta, (ax, ay, az), (_, _, cm_alpha, cm_q, cl, cm_0, cm_alpha3) = self.air(x, i, s)
        cm_alpha += cm_alpha3 * (alpha * alpha + beta * beta)
        inv_v = 1.0 / math.sqrt(u * u + v * v + w * w)
        sphi, cphi = math.sin(phi), math.cos(phi)
        sth, cth = math.sin(theta), math.cos(theta)
        spsi, cpsi = math.sin(psi), math.cos(psi)
        g = self.g
        du = ax - g * sth - w * q + v * r
        dv = ay + g * sphi * cth - u * r + p * w
        dw = az + g * cphi * cth - v * p + q * u
        dp = cl * qbar * self.sd_ix
        dq = qbar * self.sd_i * (cm_0 + cm_alpha * alpha + cm_q * q * self.half_d * inv_v) + self.k * p * r
        dr = qbar * self.sd_i * (-cm_alpha * beta + cm_q * r * self.half_d * inv_v) - self.k * p * q
        dphi = p + (q * sphi + r * cphi) * math.tan(theta)
        dtheta = q * cphi - r * sphi
        dpsi = (q * sphi + r * cphi) / cth
        dn = u * cth * cpsi + v * (sphi * sth * cpsi - cphi * spsi) + w * (cphi * sth * cpsi + sphi * spsi)
        de = u * cth * spsi + v * (sphi * sth * spsi + cphi * cpsi) + w * (cphi * sth * spsi - sphi * cpsi)
        dd = -u * sth + v * sphi * cth + w * cphi * cth
        return (du, dv, dw, dp, dq, dr, dphi, dtheta, dpsi, dn, de, dd)


def rk4_step(
    f: Callable[[tuple[float, ...], int, float], Sequence[float]], x: tuple[float, ...], h: float, i: int, s: float
) -> tuple[float, ...]:
    """One classical Runge-Kutta step of length h = s h_grid for a tuple state from grid point
    t_i, of f(x, i, s') at the stages' times (i + s') h_grid, s' = 0, s/2, s/2, s."""
    k1 = f(x, i, 0.0)
    k2 = f(tuple(xi + 0.5 * h * ki for xi, ki in zip(x, k1)), i, 0.5 * s)
    k3 = f(tuple(xi + 0.5 * h * ki for xi, ki in zip(x, k2)), i, 0.5 * s)
    k4 = f(tuple(xi + h * ki for xi, ki in zip(x, k3)), i, s)
    return tuple(xi + h / 6.0 * (a + 2.0 * b + 2.0 * c + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4))


@dataclass
class Flight:
    """One simulated flight: true values and measurements at every sample time.

    Arrays are indexed by sample k = 0..N at t[k] = k Dt. ``measured`` holds u v w p q r.
    """

    case: Case
    t: np.ndarray
    truth: np.ndarray  # (N+1, 12) TRUTH_STATES
    specific_force: np.ndarray  # (N+1, 3) true a_x a_y a_z
    measured: np.ndarray  # (N+1, 6) u v w p q r with noise
    measured_specific_force: np.ndarray  # (N+1, 3) a_x a_y a_z with per-axis noise and bias
    altitude: np.ndarray  # (N+1,) measured h

    @property
    def measured_lateral(self) -> np.ndarray:
        """Measured (a_y, a_z): the lateral components of the accelerometer."""
        return self.measured_specific_force[:, 1:3]

    @property
    def lateral_acceleration(self) -> np.ndarray:
        """Measured A = hypot(a_y, a_z) (Eq. 12) from the noisy components, by math.hypot exactly
        as a receiver computes it from the lateral_acceleration message (numpy's may differ in the last bit)."""
        return np.array([math.hypot(y, z) for y, z in self.measured_specific_force[:, 1:3].tolist()])

    @property
    def true_lateral_acceleration(self) -> np.ndarray:
        return np.hypot(self.specific_force[:, 1], self.specific_force[:, 2])

    @property
    def resultant_angle_of_attack(self) -> np.ndarray:
        """True eta = sqrt(alpha^2 + beta^2) (Eq. 13) with alpha, beta of Eqs. 4-5."""
        u, v, w = self.truth[:, 0], self.truth[:, 1], self.truth[:, 2]
        return np.hypot(np.arctan(w / u), np.arctan(v / u))


def simulate(case: Case, compiled: bool | None = None) -> Flight:
    """Fly ``case`` and sample it every Dt; noise (and the walks, if any) come from ``case.seed`` alone."""
    return measure(case, fly(case, compiled))


def fly(case: Case, compiled: bool | None = None) -> FlightPath:
    """The true flight of ``case`` sampled every Dt: (times, truth (N+1, 12), specific force (N+1, 3)).

    ``compiled``: march in core/kernels/truth.py (the default, see ``kernels.wanted``) or here.
    """
    dyn = TruthDynamics(case)
    times = sample_times(case)
    n = len(times) - 1
    h = case.truth_step
    if compiled_wanted(compiled):
        from .kernels import truth as kernel  # numba loads only for this path

        truth, sforce = np.empty((n + 1, 12)), np.empty((n + 1, 3))
        if kernel.fly(*kernel.pack(dyn), np.array(dyn.x0, dtype=float), times, float(h), truth, sforce):
            return times, truth, sforce
        # Not finite somewhere: the reference below raises its own error there.
    x = dyn.x0
    grid_i = 0
    truth = np.empty((n + 1, 12))
    sforce = np.empty((n + 1, 3))
    for k, (tk, (i, s)) in enumerate(zip(times.tolist(), grid_positions(times, h))):
        while grid_i < i:
            x = rk4_step(dyn, x, h, grid_i, 1.0)
            grid_i += 1
        xs = x if s == 0.0 else rk4_step(dyn, x, tk - i * h, i, s)
        if not all(math.isfinite(xi) for xi in xs):
            raise FloatingPointError(f"truth flight diverged at t = {tk:.6f} s")
        truth[k] = xs
        sforce[k] = dyn.air(xs, i, s)[3]
    return times, truth, sforce


def true_coefficients(flight: Flight) -> dict[str, np.ndarray]:
    """The truth's coefficients at every sample of ``flight``, at its true Mach number and with
    its walks there, as an estimate is to be judged against: {name: (N+1,) array} for
    WALK_COEFFICIENTS (constant where nothing moves them), and ``mach``.

    The walks are redrawn from ``flight.case.seed``: the flight's own when it was simulated
    (a path flown under another seed and measured under this one has that seed's walks)."""
    dyn = TruthDynamics(flight.case)
    rows = flight.truth.tolist()
    at = grid_positions(flight.t, flight.case.truth_step)
    out = dict(zip(WALK_COEFFICIENTS, np.array([dyn.coefficients(x, i, s) for x, (i, s) in zip(rows, at)]).T))
    out["mach"] = np.array([dyn.mach(x) for x in rows])
    return out


def measure(case: Case, path: FlightPath) -> Flight:
    """What the sensors make of a true flight ``path`` (from :func:`fly`), with the noise of
    ``case.seed``: another seed is the same flight measured again. (A walking truth's flight is
    its seed's too: :func:`true_coefficients` of such a measurement gives this seed's walks, so
    measure a walking path with the seed it was flown with.)"""
    times, truth, sforce = path
    n = len(times) - 1
    rng = np.random.default_rng(case.seed)
    # Draw every noise stream, always in this order, so one sigma never changes another's draws.
    z_vel = rng.standard_normal((n + 1, 3))
    z_rate = rng.standard_normal((n + 1, 3))
    rng.standard_normal(n + 1)  # measures nothing: drawn so that the streams after it keep their draws
    z_alt = rng.standard_normal(n + 1)
    z_sf = rng.standard_normal((n + 1, 3))
    measured = np.hstack([truth[:, 0:3] + case.sigma_velocity * z_vel, truth[:, 3:6] + case.sigma_rate * z_rate])
    return Flight(
        case=case,
        t=times,
        truth=truth,
        specific_force=sforce,
        measured=measured,
        measured_specific_force=sforce + case.sigma_specific_force * z_sf + np.asarray(case.specific_force_bias),
        altitude=-truth[:, 11] + case.sigma_altitude * z_alt,
    )


def quaternion_from_euler(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the body FRD attitude relative to NED for 3-2-1 Euler angles."""
    cr, sr = math.cos(0.5 * phi), math.sin(0.5 * phi)
    cp, sp = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cy, sy = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )
