"""The flight-grade identification models: the paper's two, with gravity and real accelerometers.

What they add to :mod:`models` (which stays the paper's form, for Tables 2 and 3):

* **Gravity** (``gravity = "attitude"``). Gravity in body axes, g (-sin theta, sin phi cos theta,
  cos phi cos theta), needs only the roll phi and pitch theta of the 3-2-1 Euler angles (yaw never
  enters a flat-earth model), so the filter carries those two, propagated from its own rate states
  by the Euler kinematics. Euler angles rather than a quaternion: two states, no norm constraint,
  and a re-entry never flies near theta = +-90 deg, their only singularity. The Table 1 truth
  neglected in the paper's models puts g sin(theta) = 4.7 m/s^2 into the u equation.
  An ``Imu.orientation`` (REP 145) is used as a measurement of (phi, theta) when the message has one.
* **Accelerometers as sensors** (ratio model). The paper feeds A as an exact input and divides by
  eta = sqrt(alpha^2 + beta^2), which is 0/0 where the coning passes through zero incidence and
  puts the accelerometer noise into the dynamics as an error in a regressor (a bias towards zero
  in Cm_alpha). Here G = qbar S CN_alpha / m (Eq. 11's A/eta) is a state, carried as ln G with its
  rate (dynamic pressure grows smoothly on the way down), and the three specific forces are
  *measurements*: a_x = Cx/CN_alpha G, a_y = -beta G, a_z = -alpha G (Eq. 10 with the restoring
  side force). Each axis has its own white noise in R; no |A| or A^2 is ever formed, so the noise
  puts no bias into it, and nothing is divided by eta. The model still needs neither altitude nor
  an atmosphere: it estimates the same ratios Cl/CN_alpha and Cm_alpha/CN_alpha. alpha and beta are
  atan(w/u), atan(v/u) (Eqs. 4-5) rather than the small-angle Eqs. 17-18.
* The K-model keeps the altitude and its assumed atmosphere (that is its premise), and gains
  gravity and attitude the same way, and the accelerometers as measurements of the forces its
  qbar implies (a = (Cx, -CN_alpha beta, -CN_alpha alpha) qbar S / m): a flight carries them,
  and they expose a wrong density law at once, which the velocities alone reveal only slowly
  (a 2x error in qbar is absorbed by a 0.002 rad/s bias in q and a Cm_alpha twice too large).

State layout: u v w p q r [phi theta] [ln G, d ln G/dt] c1 c2, the parameters last.
``rhs(x, exo, jac)`` fills the whole n x n Jacobian ``jac`` (flat) and returns the derivative;
``measure(x, sample)`` gives the measurement vector, its prediction and Jacobian.
"""

import math

import numpy as np

from .atmosphere import make_atmosphere

GRAVITY_MODES = ("attitude", "neglect")


def wrap(angle):
    """An angle difference in [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class _FlightModel:
    """Gravity, attitude kinematics and the measurements that both flight-grade models share."""

    form = "flight"

    def __init__(self, vehicle, cx, cn_alpha, cm_q, gravity, g, extra_states):
        if gravity not in GRAVITY_MODES:
            raise ValueError(f"gravity {gravity!r}: one of {', '.join(GRAVITY_MODES)}")
        self.attitude = gravity == "attitude"
        self.g = float(g) if self.attitude else 0.0
        self.k = 1.0 - vehicle.ixx / vehicle.iyy
        self.half_d = 0.5 * vehicle.diameter
        self.cx, self.cn_alpha, self.cm_q = cx, cn_alpha, cm_q
        names = ["u", "v", "w", "p", "q", "r"] + (["phi", "theta"] if self.attitude else []) + list(extra_states)
        self.i_att = 6 if self.attitude else None
        self.i_extra = 8 if self.attitude else 6
        self.state_names = tuple(names + list(self.parameter_names))
        self.n_state = len(self.state_names)
        self.i_param = self.n_state - 2

    def _gravity(self, x, f, J):
        """Add gravity to f[0:3] and the Euler kinematics f[phi], f[theta], with their Jacobian rows."""
        if not self.attitude:
            return
        n, a = self.n_state, self.i_att
        p, q, r = x[3], x[4], x[5]
        phi, theta = x[a], x[a + 1]
        sf, cf = math.sin(phi), math.cos(phi)
        st, ct = math.sin(theta), math.cos(theta)
        tt = st / ct
        g = self.g
        f[0] -= g * st
        f[1] += g * sf * ct
        f[2] += g * cf * ct
        J[a + 1] -= g * ct
        J[n + a] += g * cf * ct
        J[n + a + 1] -= g * sf * st
        J[2 * n + a] -= g * sf * ct
        J[2 * n + a + 1] -= g * cf * st
        qs_rc = q * sf + r * cf
        f[a] = p + qs_rc * tt
        f[a + 1] = q * cf - r * sf
        row = a * n
        J[row + 3] = 1.0
        J[row + 4] = sf * tt
        J[row + 5] = cf * tt
        J[row + a] = (q * cf - r * sf) * tt
        J[row + a + 1] = qs_rc / (ct * ct)
        row += n
        J[row + 4] = cf
        J[row + 5] = -sf
        J[row + a] = -qs_rc

    def measurement(self, sample, sigma_attitude):
        """What the filter measures at ``sample`` (see :class:`Measurement`)."""
        return Measurement(self, sample, sigma_attitude)

    def excited(self, x, P, threshold):
        """Whether the incidence is resolved from zero (see :func:`incidence_resolved`)."""
        return incidence_resolved(x, P, threshold)

    def specific_force(self, sample):
        if sample.specific_force is None:
            raise ValueError(f"sample at {sample.stamp} ns has no specific force (the IMU's linear "
                             f"acceleration), which the flight-grade {self.name} model measures")
        return list(sample.specific_force)

    def with_attitude(self, x, sample, sigma_attitude, z, h, H):
        """(z, h, H, extra variances) with the orientation's roll and pitch appended when it came."""
        if not self.attitude or sample.attitude is None:
            return z, np.array(h), H, np.zeros(0)
        a = self.i_att
        phi_m, theta_m = sample.attitude
        # The innovation of an angle is taken the short way round.
        z = z + [x[a] + wrap(phi_m - x[a]), x[a + 1] + wrap(theta_m - x[a + 1])]
        rows = np.zeros((2, self.n_state))
        rows[0, a] = rows[1, a + 1] = 1.0
        return z, np.array(h + [x[a], x[a + 1]]), np.vstack([H, rows]), np.full(2, sigma_attitude ** 2)


class Measurement:
    """One sample as a flight-grade model measures it: the EKF's ``measurement(x) -> (z, h, H, r)``
    (:meth:`measure`), and the model and sample themselves, from which the compiled filter
    (core/kernels) evaluates the same measurement inside its step."""

    __slots__ = ("model", "sample", "sigma_attitude")

    def __init__(self, model, sample, sigma_attitude):
        self.model, self.sample, self.sigma_attitude = model, sample, sigma_attitude

    def __call__(self, x):
        return self.model.measure(x, self.sample, self.sigma_attitude)


class FlightKelseyModel(_FlightModel):
    """Eqs. 2-7 with gravity: qbar from the measured altitude and an assumed density law."""

    name = "kelsey"
    exo_name = "altitude"
    exo_smooth = (float, float)
    parameter_names = ("cl", "cm_alpha")
    n_meas = 9

    def __init__(self, vehicle, cx, cn_alpha, cm_q, gravity, g, atmosphere="kelsey"):
        super().__init__(vehicle, cx, cn_alpha, cm_q, gravity, g, ())
        self.atmosphere = make_atmosphere(atmosphere)
        self.s_m = vehicle.reference_area / vehicle.mass
        self.sd_ix = vehicle.reference_area * vehicle.diameter / vehicle.ixx
        self.sd_i = vehicle.reference_area * vehicle.diameter / vehicle.iyy
        self.parameter_scale = 1.0

    def rhs(self, x, altitude, J):
        n, c = self.n_state, self.i_param
        u, v, w, p, q, r = x[:6]
        cl, cma = x[c], x[c + 1]
        J.fill(0.0)
        rho = self.atmosphere.density(altitude)
        v2 = u * u + v * v + w * w
        inv_v = 1.0 / math.sqrt(v2)
        inv_v3 = inv_v / v2
        qbar = 0.5 * rho * v2
        uw, uv = u * u + w * w, u * u + v * v
        alpha, beta = math.atan(w / u), math.atan(v / u)
        a_u, a_w = -w / uw, u / uw
        b_u, b_v = -v / uv, u / uv
        qr = (rho * u, rho * v, rho * w)          # d qbar / d(u, v, w)
        cxa, cna = self.cx * self.s_m, self.cn_alpha * self.s_m
        b, k, dq_ = self.sd_i, self.k, self.cm_q * self.half_d
        m4 = cma * alpha + dq_ * q * inv_v
        m5 = -cma * beta + dq_ * r * inv_v
        f = [0.0] * n
        f[0] = cxa * qbar - w * q + v * r
        f[1] = -cna * beta * qbar - u * r + p * w
        f[2] = -cna * alpha * qbar - v * p + q * u
        f[3] = cl * qbar * self.sd_ix
        f[4] = b * qbar * m4 + k * p * r
        f[5] = b * qbar * m5 - k * p * q
        d_alpha = (a_u, 0.0, a_w)
        d_beta = (b_u, b_v, 0.0)
        dvel = ((u, v, w), inv_v3)
        for j in range(3):
            J[j] = cxa * qr[j]
            J[n + j] = -cna * (d_beta[j] * qbar + beta * qr[j])
            J[2 * n + j] = -cna * (d_alpha[j] * qbar + alpha * qr[j])
            J[3 * n + j] = cl * self.sd_ix * qr[j]
            J[4 * n + j] = b * (qr[j] * m4 + qbar * (cma * d_alpha[j] - dq_ * q * dvel[0][j] * dvel[1]))
            J[5 * n + j] = b * (qr[j] * m5 + qbar * (-cma * d_beta[j] - dq_ * r * dvel[0][j] * dvel[1]))
        J[1] += r
        J[2] -= q
        J[4] = -w
        J[5] = v
        J[n] -= r
        J[n + 2] += p
        J[n + 3] = w
        J[n + 5] = -u
        J[2 * n] += q
        J[2 * n + 1] -= p
        J[2 * n + 3] = -v
        J[2 * n + 4] = u
        J[3 * n + c] = qbar * self.sd_ix
        J[4 * n + 3], J[4 * n + 4], J[4 * n + 5] = k * r, b * qbar * dq_ * inv_v, k * p
        J[4 * n + c + 1] = b * qbar * alpha
        J[5 * n + 3], J[5 * n + 4], J[5 * n + 5] = -k * q, -k * p, b * qbar * dq_ * inv_v
        J[5 * n + c + 1] = -b * qbar * beta
        self._gravity(x, f, J)
        return f

    def measure(self, x, sample, sigma_attitude):
        """u v w p q r, then a_x a_y a_z as qbar(altitude) implies them, then the orientation."""
        z = list(sample.measured) + self.specific_force(sample)
        u, v, w = x[0], x[1], x[2]
        rho = self.atmosphere.density(sample.altitude)
        qbar = 0.5 * rho * (u * u + v * v + w * w)
        uw, uv = u * u + w * w, u * u + v * v
        alpha, beta = math.atan(w / u), math.atan(v / u)
        d_alpha = (-w / uw, 0.0, u / uw)
        d_beta = (-v / uv, u / uv, 0.0)
        cxa, cna = self.cx * self.s_m, self.cn_alpha * self.s_m
        h = list(x[:6]) + [cxa * qbar, -cna * beta * qbar, -cna * alpha * qbar]
        H = np.zeros((9, self.n_state))
        H[:6, :6] = np.eye(6)
        for j in range(3):
            qr = rho * x[j]
            H[6, j] = cxa * qr
            H[7, j] = -cna * (d_beta[j] * qbar + beta * qr)
            H[8, j] = -cna * (d_alpha[j] * qbar + alpha * qr)
        return self.with_attitude(x, sample, sigma_attitude, z, h, H)


class FlightRatioModel(_FlightModel):
    """Eqs. 14-16 with gravity, G = qbar S CN_alpha / m as a state and a_x a_y a_z as measurements."""

    name = "ratio"
    exo_name = None
    exo_smooth = (float, float)
    parameter_names = ("cl_ratio", "cm_alpha_ratio")
    n_meas = 9

    def __init__(self, vehicle, cx, cn_alpha, cm_q, gravity, g):
        super().__init__(vehicle, cx, cn_alpha, cm_q, gravity, g, ("ln_g", "ln_g_rate"))
        self.e = vehicle.mass * vehicle.diameter / vehicle.ixx
        self.j = vehicle.mass * vehicle.diameter / vehicle.iyy
        self.cx_bar = cx / cn_alpha
        self.cmq_bar = cm_q / cn_alpha
        self.parameter_scale = cn_alpha
        self.i_g = self.i_extra

    def rhs(self, x, _exo, J):
        n, c, ig = self.n_state, self.i_param, self.i_g
        u, v, w, p, q, r = x[:6]
        clb, cmab = x[c], x[c + 1]
        J.fill(0.0)
        G = math.exp(x[ig])
        v2 = u * u + v * v + w * w
        inv_v = 1.0 / math.sqrt(v2)
        inv_v3 = inv_v / v2
        uw, uv = u * u + w * w, u * u + v * v
        alpha, beta = math.atan(w / u), math.atan(v / u)
        d_alpha = (-w / uw, 0.0, u / uw)
        d_beta = (-v / uv, u / uv, 0.0)
        cxb, e, jj, k = self.cx_bar, self.e, self.j, self.k
        dq_ = self.cmq_bar * self.half_d
        m4 = cmab * alpha + dq_ * q * inv_v
        m5 = -cmab * beta + dq_ * r * inv_v
        f = [0.0] * n
        f[0] = cxb * G - w * q + v * r
        f[1] = -beta * G - u * r + p * w
        f[2] = -alpha * G - v * p + q * u
        f[3] = clb * e * G
        f[4] = jj * G * m4 + k * p * r
        f[5] = jj * G * m5 - k * p * q
        f[ig] = x[ig + 1]
        vel = (u, v, w)
        for i in range(3):
            J[n + i] = -d_beta[i] * G
            J[2 * n + i] = -d_alpha[i] * G
            J[4 * n + i] = jj * G * (cmab * d_alpha[i] - dq_ * q * vel[i] * inv_v3)
            J[5 * n + i] = jj * G * (-cmab * d_beta[i] - dq_ * r * vel[i] * inv_v3)
        J[1], J[2], J[4], J[5] = r, -q, -w, v
        J[ig] = cxb * G
        J[n] -= r
        J[n + 2] += p
        J[n + 3], J[n + 5], J[n + ig] = w, -u, -beta * G
        J[2 * n] += q
        J[2 * n + 1] -= p
        J[2 * n + 3], J[2 * n + 4], J[2 * n + ig] = -v, u, -alpha * G
        J[3 * n + ig], J[3 * n + c] = clb * e * G, e * G
        J[4 * n + 3], J[4 * n + 4], J[4 * n + 5] = k * r, jj * G * dq_ * inv_v, k * p
        J[4 * n + ig], J[4 * n + c + 1] = jj * G * m4, jj * G * alpha
        J[5 * n + 3], J[5 * n + 4], J[5 * n + 5] = -k * q, -k * p, jj * G * dq_ * inv_v
        J[5 * n + ig], J[5 * n + c + 1] = jj * G * m5, -jj * G * beta
        J[ig * n + ig + 1] = 1.0
        self._gravity(x, f, J)
        return f

    def measure(self, x, sample, sigma_attitude):
        """u v w p q r, then the accelerometer's a_x a_y a_z, then the orientation if it came."""
        z = list(sample.measured) + self.specific_force(sample)
        n, ig = self.n_state, self.i_g
        u, v, w = x[0], x[1], x[2]
        G = math.exp(x[ig])
        uw, uv = u * u + w * w, u * u + v * v
        alpha, beta = math.atan(w / u), math.atan(v / u)
        h = list(x[:6]) + [self.cx_bar * G, -beta * G, -alpha * G]
        H = np.zeros((9, n))
        H[:6, :6] = np.eye(6)
        H[6, ig] = self.cx_bar * G
        H[7, 0], H[7, 1], H[7, ig] = v / uv * G, -u / uv * G, -beta * G
        H[8, 0], H[8, 2], H[8, ig] = w / uw * G, -u / uw * G, -alpha * G
        return self.with_attitude(x, sample, sigma_attitude, z, h, H)


def incidence_resolved(x, P, threshold):
    """Whether the estimated lateral velocity (v, w) is distinguishable from zero.

    Cm_alpha acts through alpha and beta alone: where the resultant incidence is not resolved
    from zero by the filter's own covariance, the Jacobian d f / d Cm_alpha (proportional to
    alpha-hat, beta-hat) is noise, and updating Cm_alpha on it makes the estimate wander while its
    sigma shrinks. The test statistic [v w] P_vw^-1 [v w]^T is chi-square with 2 dof when the
    true lateral velocity is zero; ``threshold`` is its quantile (estimator.excitation).
    """
    v, w = x[1], x[2]
    a, b, d = P.item(1, 1), P.item(1, 2), P.item(2, 2)     # floats: numpy scalars' arithmetic is slower
    det = a * d - b * b
    if not det > 0.0:
        return False
    return (d * v * v - 2.0 * b * v * w + a * w * w) / det > threshold
