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

* **The whole coefficient vector** (Eq. 20 and the paper's closing paragraph). Any of
  :data:`PARAMETERS` is a state (``estimator.parameters``); the rest are taken as known. Both
  models are written once (:func:`flight_rhs`, :func:`measure`) around a force scale F, the specific force of
  CN_alpha at unit incidence: the ratio model's state G, or the K-model's qbar(h) S CN_alpha / m.
  So every coefficient enters as its ratio over CN_alpha: the ratio model's states are the
  ratios, the K-model's the coefficients (divided by its known CN_alpha). With ``cx`` estimated
  the ratio model assumes no aerodynamic coefficient at all: a_x no longer pins G through an
  assumed Cx/CN_alpha, and G comes from the lateral accelerometers and the lateral dynamics.
* **Bias and nonlinear moment terms.** ``cm_0`` is a trim moment fixed in the body about its y
  axis (a centre-of-gravity offset, a small asymmetry): dq/dt gains (m d / I) F Cm_0/CN_alpha.
  Being body-fixed it rolls with the body, so in non-rolling axes it is a pitch and a yaw moment
  turning at the roll rate. ``cm_alpha3`` makes the static moment cubic along the resultant
  incidence, Cm = Cm_alpha eta + Cm_alpha3 eta^3: Cm_alpha becomes Cm_alpha + Cm_alpha3
  (alpha^2 + beta^2) in both moment equations.
* **Accelerometer biases** (``bias_ax``, ``bias_ay``, ``bias_az``): constant body-axis offsets
  of the measured specific force, each a random-walk state.
* **The IMU alone** (``measurements = "imu"``, the paper's closing model): h = [p q r a_x a_y
  a_z], no velocity measured; u v w start from an entry state (tracking before the flight) and
  are then carried by the dynamics, which the accelerometers and gyros observe.

State layout: u v w p q r [phi theta] [ln G, d ln G/dt], then the estimated parameters in
:data:`PARAMETERS` order (the ratio model's Cx, Cl and Cm_0 as products with G: :class:`FlightRatioModel`).
``rhs(x, exo, jac)`` fills the whole n x n Jacobian ``jac`` (flat) and returns the derivative;
``measure(x, sample)`` gives the measurement vector, its prediction and Jacobian.

The equations are written once, as the functions marked :func:`kernels.kernel` (numba's subset:
:func:`flight_rhs`, :func:`measure` and what they call), over the model's code and its flat
parameter vector (``prm``, layout ``P_*``, sized by :data:`COEFFICIENTS` and :data:`BIASES`):
the classes below are the configuration (state layout, the vector) and the reference path's
call of them; kernels/models.py compiles the same functions for the compiled filter. A new
coefficient is a name in :data:`COEFFICIENTS`, its term in :func:`flight_rhs` (and
:func:`measure` if it enters a measurement) with its Jacobian entries, and its entries in the
configuration (core/case.py, config/).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .atmosphere import density, make_atmosphere
from .kernels import kernel
from .models import P_N, Floats, MutableFloats, parameter_vector

if TYPE_CHECKING:
    from .case import Vehicle
    from .estimator import Sample

GRAVITY_MODES = ("attitude", "neglect")
COEFFICIENTS = ("cx", "cl", "cm_alpha", "cm_q", "cm_0", "cm_alpha3")
BIASES = ("bias_ax", "bias_ay", "bias_az")
PARAMETERS = COEFFICIENTS + BIASES
MEASUREMENTS = ("velocity", "imu")  # u v w and the IMU, or the IMU alone
INCIDENCE = ("cm_alpha", "cm_alpha3")  # act through alpha and beta alone: held while those are unresolved
# The ratio model carries these as (c/CN_alpha) G, those whose every term is the ratio times G
# alone, so that as products their rows are linear: see FlightRatioModel.
PRODUCTS = ("cx", "cl", "cm_0")

FLIGHT_KELSEY, FLIGHT_RATIO = 2, 3  # the models' codes (after models.PAPER_*; kernels/models.py dispatches)

# The parameter vector: P_N (the state count, models.P_N) first, then these scalars; then per
# coefficient (COEFFICIENTS order) its state index (-1: known), its ratio over CN_alpha where
# known, and 1 where its state is its product with G (PRODUCTS); then per accelerometer axis its
# bias state (-1: none).
(P_ATTITUDE, P_I_ATT, P_G, P_K, P_HALF_D, P_ATM, P_E, P_J, P_I_G, P_TO_RATIO, P_F_QBAR, P_VELOCITY) = range(1, 13)
P_C_INDEX = 13
P_C_FIXED = P_C_INDEX + len(COEFFICIENTS)
P_PRODUCT = P_C_FIXED + len(COEFFICIENTS)
P_B_INDEX = P_PRODUCT + len(COEFFICIENTS)
N_PARAMS = P_B_INDEX + len(BIASES)
CX, CL, CM_ALPHA, CM_Q, CM_0, CM_ALPHA3 = range(len(COEFFICIENTS))  # their places in those


@kernel("float64(float64)")
def wrap(angle: float) -> float:
    """An angle difference in [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@kernel("UniTuple(float64, 4)(int64, float64[::1], float64[::1], float64)")
def force(code: int, prm: Floats, x: Floats, altitude: float) -> tuple[float, float, float, float]:
    """(F, its gradient): the specific force of CN_alpha at unit incidence, by u v w for the
    K-model (qbar(h) S CN_alpha / m), by ln G (then 0, 0) for the ratio model (G = exp(ln G));
    F NaN where the altitude is outside the K-model's atmosphere. Tuples, not arrays: the
    compiled step calls this many times and an array would be a heap allocation each."""
    if code == FLIGHT_KELSEY:
        rho = density(int(prm[P_ATM]), altitude)
        fr = rho * prm[P_F_QBAR]
        u, v, w = x[0], x[1], x[2]
        return 0.5 * fr * (u * u + v * v + w * w), fr * u, fr * v, fr * w
    G = math.exp(x[int(prm[P_I_G])])
    return G, G, 0.0, 0.0


@kernel("float64(float64[::1], float64[::1], int64, float64)")
def ratio(prm: Floats, x: Floats, c: int, g_inv: float) -> float:
    """Coefficient c's ratio over CN_alpha at the filter's x, estimated or known (a product's
    state times ``g_inv``, 1/G)."""
    i = int(prm[P_C_INDEX + c])
    if i < 0:
        return prm[P_C_FIXED + c]
    if prm[P_PRODUCT + c] != 0.0:
        return x[i] * g_inv * prm[P_TO_RATIO]
    return x[i] * prm[P_TO_RATIO]


@kernel("float64(int64, float64[::1], float64[::1], int64)")
def noise_scale(code: int, prm: Floats, x: Floats, a: int) -> float:
    """What state a's process noise density (given in ratio coordinates) is multiplied by in the
    filter's: G^2 for a product state of the ratio model, else 1."""
    if code != FLIGHT_RATIO:
        return 1.0
    for c in range(len(COEFFICIENTS)):
        if prm[P_PRODUCT + c] != 0.0 and int(prm[P_C_INDEX + c]) == a:
            G = math.exp(x[int(prm[P_I_G])])
            return G * G
    return 1.0


@kernel("void(float64[::1], float64[::1], float64, float64[:, ::1])")
def chain(prm: Floats, x: Floats, g_inv: float, A: np.ndarray) -> None:
    """d/dy = d/dx dx/dy: A's columns, derivatives by the ratio coordinates, made derivatives by
    the filter's x, with a product's ratio its state over G and G = exp(x_g): column i times
    1/G, and column g less the ratio times the old column i (nothing where no state is a product)."""
    ig = int(prm[P_I_G])
    for c in range(len(COEFFICIENTS)):
        if prm[P_PRODUCT + c] == 0.0 or prm[P_C_INDEX + c] < 0:
            continue
        i = int(prm[P_C_INDEX + c])
        xi = x[i] * g_inv
        for row in range(A.shape[0]):
            A[row, ig] -= xi * A[row, i]
            A[row, i] *= g_inv


@kernel("void(float64[::1], float64[::1], float64[::1], float64[::1])")
def gravity(prm: Floats, x: Floats, f: MutableFloats, J: np.ndarray) -> None:
    """Gravity into f[0:3] and the Euler kinematics f[phi], f[theta], with their Jacobian rows
    (nothing with gravity neglected)."""
    if prm[P_ATTITUDE] == 0.0:
        return
    n, a = int(prm[P_N]), int(prm[P_I_ATT])
    p, q, r = x[3], x[4], x[5]
    phi, theta = x[a], x[a + 1]
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    tt = st / ct
    g = prm[P_G]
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


@kernel("boolean(int64, float64[::1], float64[::1], float64, float64[::1], float64[::1])")
def flight_rhs(code: int, prm: Floats, x: Floats, altitude: float, f: MutableFloats, J: np.ndarray) -> bool:
    """Both models' derivative into f and its whole Jacobian into J (flat, row-major), at the
    filter's x; False where F is not a number (no atmosphere at that altitude)."""
    n, s = int(prm[P_N]), prm[P_TO_RATIO]
    u, v, w, p, q, r = x[0], x[1], x[2], x[3], x[4], x[5]
    J[:] = 0.0
    F, dF0, dF1, dF2 = force(code, prm, x, altitude)
    if math.isnan(F):
        return False
    g_inv = math.exp(-x[int(prm[P_I_G])]) if code == FLIGHT_RATIO else 1.0
    cxb, clb, cmab = ratio(prm, x, CX, g_inv), ratio(prm, x, CL, g_inv), ratio(prm, x, CM_ALPHA, g_inv)
    cmqb, cm0b, cma3b = ratio(prm, x, CM_Q, g_inv), ratio(prm, x, CM_0, g_inv), ratio(prm, x, CM_ALPHA3, g_inv)
    v2 = u * u + v * v + w * w
    inv_v = 1.0 / math.sqrt(v2)
    inv_v3 = inv_v / v2
    uw, uv = u * u + w * w, u * u + v * v
    alpha, beta = math.atan(w / u), math.atan(v / u)
    eta2 = alpha * alpha + beta * beta
    d_alpha = (-w / uw, 0.0, u / uw)
    d_beta = (-v / uv, u / uv, 0.0)
    e, jj, k, hd = prm[P_E], prm[P_J], prm[P_K], prm[P_HALF_D]
    dq_ = cmqb * hd
    cm = cmab + cma3b * eta2  # the static moment's slope at this incidence
    m4 = cm * alpha + dq_ * q * inv_v + cm0b
    m5 = -cm * beta + dq_ * r * inv_v
    for i in range(n):
        f[i] = 0.0
    f[0] = cxb * F - w * q + v * r
    f[1] = -beta * F - u * r + p * w
    f[2] = -alpha * F - v * p + q * u
    f[3] = clb * e * F
    f[4] = jj * F * m4 + k * p * r
    f[5] = jj * F * m5 - k * p * q
    vel = (u, v, w)
    for i in range(3):
        d_cm = 2.0 * cma3b * (alpha * d_alpha[i] + beta * d_beta[i])
        J[n + i] = -d_beta[i] * F
        J[2 * n + i] = -d_alpha[i] * F
        J[4 * n + i] = jj * F * (d_cm * alpha + cm * d_alpha[i] - dq_ * q * vel[i] * inv_v3)
        J[5 * n + i] = jj * F * (-d_cm * beta - cm * d_beta[i] - dq_ * r * vel[i] * inv_v3)
    if code == FLIGHT_KELSEY:  # through F itself: by u v w, or by ln G
        first, count = 0, 3
    else:
        first, count = int(prm[P_I_G]), 1
    dF = (dF0, dF1, dF2)
    for a in range(count):
        i, d = first + a, dF[a]
        J[i] += cxb * d
        J[n + i] -= beta * d
        J[2 * n + i] -= alpha * d
        J[3 * n + i] += clb * e * d
        J[4 * n + i] += jj * m4 * d
        J[5 * n + i] += jj * m5 * d
    J[1] += r
    J[2] -= q
    J[4], J[5] = -w, v
    J[n] -= r
    J[n + 2] += p
    J[n + 3], J[n + 5] = w, -u
    J[2 * n] += q
    J[2 * n + 1] -= p
    J[2 * n + 3], J[2 * n + 4] = -v, u
    J[4 * n + 3], J[4 * n + 4], J[4 * n + 5] = k * r, jj * F * dq_ * inv_v, k * p
    J[5 * n + 3], J[5 * n + 4], J[5 * n + 5] = -k * q, -k * p, jj * F * dq_ * inv_v
    i_cx, i_cl, i_cma = int(prm[P_C_INDEX + CX]), int(prm[P_C_INDEX + CL]), int(prm[P_C_INDEX + CM_ALPHA])
    i_cmq, i_cm0, i_cma3 = int(prm[P_C_INDEX + CM_Q]), int(prm[P_C_INDEX + CM_0]), int(prm[P_C_INDEX + CM_ALPHA3])
    sF = s * F
    if i_cx >= 0:
        J[i_cx] = sF
    if i_cl >= 0:
        J[3 * n + i_cl] = sF * e
    if i_cma >= 0:
        J[4 * n + i_cma], J[5 * n + i_cma] = sF * jj * alpha, -sF * jj * beta
    if i_cmq >= 0:
        J[4 * n + i_cmq], J[5 * n + i_cmq] = sF * jj * hd * q * inv_v, sF * jj * hd * r * inv_v
    if i_cm0 >= 0:
        J[4 * n + i_cm0] = sF * jj
    if i_cma3 >= 0:
        J[4 * n + i_cma3], J[5 * n + i_cma3] = sF * jj * eta2 * alpha, -sF * jj * eta2 * beta
    gravity(prm, x, f, J)
    if code == FLIGHT_RATIO:
        # The rows so far are by the ratio coordinates: by the filter's; then ln G at its rate,
        # and a product X = (c/CN_alpha) G of a constant ratio grows with G: dX/dt = X d lnG/dt.
        chain(prm, x, g_inv, J.reshape((n, n)))
        ig = int(prm[P_I_G])
        f[ig] = x[ig + 1]
        J[ig * n + ig + 1] = 1.0
        for c in range(len(COEFFICIENTS)):
            i = int(prm[P_C_INDEX + c])
            if prm[P_PRODUCT + c] != 0.0 and i >= 0:
                f[i] = x[i] * x[ig + 1]
                J[i * n : (i + 1) * n] = 0.0
                J[i * n + i], J[i * n + ig + 1] = x[ig + 1], x[i]
    return True


@kernel(
    "boolean(int64, float64[::1], float64[::1], float64, float64[::1], int64, float64[::1], float64[::1],"
    " float64[:, ::1])"
)
def measure(
    code: int,
    prm: Floats,
    x: Floats,
    altitude: float,
    z_in: Floats,
    n_att: int,
    z: MutableFloats,
    h: MutableFloats,
    H: np.ndarray,
) -> bool:
    """[u v w] p q r, then the accelerometer's a_x a_y a_z (the aerodynamic force over the mass,
    plus the biases), then (phi, theta) when ``n_att`` = 2. ``z_in`` holds the sample's values
    (the angles as measured); z gets them with the angles' innovations taken the short way
    round, h the prediction, H its Jacobian (zeroed here). False where F is not a number (no
    atmosphere at that altitude)."""
    u, v, w = x[0], x[1], x[2]
    nv = 3 if prm[P_VELOCITY] != 0.0 else 0
    H[:, :] = 0.0
    for i in range(nv + 3):
        z[i] = z_in[i]
        h[i] = x[3 - nv + i]
        H[i, 3 - nv + i] = 1.0
    ra = nv + 3  # the accelerometer's rows
    for i in range(ra, ra + 3):
        z[i] = z_in[i]
    F, dF0, dF1, dF2 = force(code, prm, x, altitude)
    if math.isnan(F):
        return False
    g_inv = math.exp(-x[int(prm[P_I_G])]) if code == FLIGHT_RATIO else 1.0
    cxb = ratio(prm, x, CX, g_inv)
    dF = (dF0, dF1, dF2)
    uw, uv = u * u + w * w, u * u + v * v
    alpha, beta = math.atan(w / u), math.atan(v / u)
    h[ra], h[ra + 1], h[ra + 2] = cxb * F, -beta * F, -alpha * F
    H[ra + 1, 0], H[ra + 1, 1] = v / uv * F, -u / uv * F
    H[ra + 2, 0], H[ra + 2, 2] = w / uw * F, -u / uw * F
    if code == FLIGHT_KELSEY:
        first, count = 0, 3
    else:
        first, count = int(prm[P_I_G]), 1
    for a in range(count):
        i, d = first + a, dF[a]
        H[ra, i] += cxb * d
        H[ra + 1, i] -= beta * d
        H[ra + 2, i] -= alpha * d
    i_cx = int(prm[P_C_INDEX + CX])
    if i_cx >= 0:
        H[ra, i_cx] = prm[P_TO_RATIO] * F
    for row in range(len(BIASES)):
        i = int(prm[P_B_INDEX + row])
        if i >= 0:
            h[ra + row] += x[i]
            H[ra + row, i] = 1.0
    if code == FLIGHT_RATIO:
        chain(prm, x, g_inv, H)
    if n_att:
        a = int(prm[P_I_ATT])
        for i in range(2):
            z[ra + 3 + i] = x[a + i] + wrap(z_in[ra + 3 + i] - x[a + i])
            h[ra + 3 + i] = x[a + i]
            H[ra + 3 + i, a + i] = 1.0
    return True


class _FlightModel:
    """Both flight-grade models: gravity and attitude, the coefficient vector and the
    accelerometers, around a force scale F (:func:`force`); a subclass gives its ``code`` and
    its entries of the parameter vector (:meth:`_pack`)."""

    form = "flight"
    exo_smooth = (float, float)
    name: str  # a subclass's, with its code and parameter vector
    code: int
    prm: list[float]

    def __init__(
        self,
        vehicle,
        known: dict,
        cn_alpha: float,
        estimated,
        gravity: str,
        g: float,
        extra_states,
        to_ratio: float,
        measurements: str = "velocity",
    ) -> None:
        """``known``: each of :data:`COEFFICIENTS` in coefficient form, taken where it is not
        estimated; ``estimated``: the names of :data:`PARAMETERS` that are states; a parameter
        state times ``to_ratio`` is its ratio over CN_alpha; ``measurements``: of
        :data:`MEASUREMENTS`."""
        if gravity not in GRAVITY_MODES:
            raise ValueError(f"gravity {gravity!r}: one of {', '.join(GRAVITY_MODES)}")
        if measurements not in MEASUREMENTS:
            raise ValueError(f"measurements {measurements!r}: one of {', '.join(MEASUREMENTS)}")
        self.velocity = measurements == "velocity"
        self.n_meas = 9 if self.velocity else 6
        estimated = tuple(estimated)
        if any(p not in PARAMETERS for p in estimated) or len(set(estimated)) != len(estimated):
            raise ValueError(f"parameters {list(estimated)!r}: each at most once, of {', '.join(PARAMETERS)}")
        self.attitude = gravity == "attitude"
        self.g = float(g) if self.attitude else 0.0
        self.k = 1.0 - vehicle.ixx / vehicle.iyy
        self.half_d = 0.5 * vehicle.diameter
        self.e = vehicle.mass * vehicle.diameter / vehicle.ixx
        self.j = vehicle.mass * vehicle.diameter / vehicle.iyy
        self.cn_alpha = float(cn_alpha)
        self.known = {c: float(known[c]) for c in COEFFICIENTS}
        self.to_ratio = float(to_ratio)
        self.parameter_scale = self.cn_alpha * self.to_ratio  # a coefficient's state times this
        names = ["u", "v", "w", "p", "q", "r"] + (["phi", "theta"] if self.attitude else []) + list(extra_states)
        self.i_att = 6 if self.attitude else None
        self.i_extra = 8 if self.attitude else 6
        self.i_param = len(names)
        self.estimated = tuple(p for p in PARAMETERS if p in estimated)
        self.index = {p: self.i_param + i for i, p in enumerate(self.estimated)}
        self.parameter_names = tuple(self.state_name(p) for p in self.estimated)
        self.state_names = tuple(names) + self.parameter_names
        self.n_state = len(self.state_names)
        # Per coefficient its state (-1: known) and, where known, its ratio; per axis its bias state.
        self.c_index = tuple(self.index.get(c, -1) for c in COEFFICIENTS)
        self.c_fixed = tuple(0.0 if c in self.index else self.known[c] / self.cn_alpha for c in COEFFICIENTS)
        self.b_index = tuple(self.index.get(b, -1) for b in BIASES)
        self.held = tuple(self.index[c] for c in INCIDENCE if c in self.index)
        self.products: tuple[int, ...] = ()  # coefficient states carried as their product with F

    def _pack(self, entries: dict) -> list:
        """The equations' parameter vector (layout ``P_*``), with a subclass's own ``entries``."""
        prm = parameter_vector(
            N_PARAMS,
            {
                P_N: self.n_state,
                P_ATTITUDE: self.attitude,
                P_I_ATT: self.i_att or 0,
                P_G: self.g,
                P_K: self.k,
                P_HALF_D: self.half_d,
                P_E: self.e,
                P_J: self.j,
                P_TO_RATIO: self.to_ratio,
                P_VELOCITY: self.velocity,
                **entries,
            },
        )
        nc = len(COEFFICIENTS)
        prm[P_C_INDEX : P_C_INDEX + nc] = [float(i) for i in self.c_index]
        prm[P_C_FIXED : P_C_FIXED + nc] = self.c_fixed
        prm[P_PRODUCT : P_PRODUCT + nc] = [float(i in self.products) for i in self.c_index]
        prm[P_B_INDEX : P_B_INDEX + len(BIASES)] = [float(i) for i in self.b_index]
        return prm

    def state_name(self, parameter: str) -> str:
        """A parameter's name among the states."""
        return parameter

    def scale(self, parameter: str) -> float:
        """A parameter's state times this is its value: the coefficient, or the bias in m/s^2."""
        return 1.0 if parameter in BIASES else self.parameter_scale

    def rhs(self, x, exo: float, J: np.ndarray) -> list:
        f = [0.0] * self.n_state
        if not flight_rhs(self.code, self.prm, x, exo, f, J):
            self._no_force(exo)
            f = [math.nan] * self.n_state
            J.fill(math.nan)
        return f

    def _no_force(self, exo):
        """Where the equations found F not a number: raise what the inputs make of it (the
        K-model's atmosphere, an altitude outside it); else the state is not finite, and so is
        what rhs and measure return, for the filter's own check to name."""

    def reported(self, y, P, d=None) -> tuple:
        """(x, P) in ratio coordinates, what estimates, runs and the smoother's output report
        (and ``d``, a step of y such as the gain-innovation product, to first order); x an array."""
        y = np.asarray(y, dtype=float)
        return (y, P) if d is None else (y, P, d)

    def internal(self, x, P) -> tuple:
        """The inverse of :meth:`reported`: ratio coordinates into the filter's."""
        return x, P

    def tangent(self, y) -> np.ndarray:
        """dx/dy at y: the ratio coordinates' Jacobian by the filter's."""
        return np.eye(self.n_state)

    def reported_records(self, records) -> tuple:
        """The smoother's records (x, P, x-, P-, Phi, Q per sample, the filter's coordinates) as six
        stacks in ratio coordinates, where the smoother runs (core/smoother.smooth_records)."""
        return tuple(np.array([r[i] for r in records], dtype=float) for i in range(6))

    def noise_scale(self, x) -> np.ndarray:
        """Per state of x (one or a stack), what its process noise density (Q, given in ratio
        coordinates) is multiplied by in the filter's: 1 but for a product, G^2."""
        return np.ones(np.asarray(x, dtype=float).shape)

    def inverse_tangent(self, x) -> np.ndarray:
        """dy/dx at ratio coordinates x."""
        return np.eye(self.n_state)

    def measured(self, sample) -> list:
        """The sample's values this model measures: [u v w] p q r a_x a_y a_z [phi theta]."""
        att = sample.attitude if self.attitude and sample.attitude is not None else ()
        return list(sample.measured[0 if self.velocity else 3 :]) + self.specific_force(sample) + list(att)

    def measure(self, x, sample, sigma_attitude: float) -> tuple:
        """(z, h, H, the variances of rows beyond R's): [u v w] p q r, then the accelerometer's
        a_x a_y a_z (the aerodynamic force over the mass, plus the biases), then the orientation
        if it came."""
        z_in = self.measured(sample)
        n_att = 2 if self.attitude and sample.attitude is not None else 0
        m = len(z_in)
        z, h, H = [0.0] * m, [0.0] * m, np.zeros((m, self.n_state))
        if not measure(self.code, self.prm, x, sample.altitude, z_in, n_att, z, h, H):
            self._no_force(sample.altitude)
            h = [math.nan] * m
            H.fill(math.nan)
        return z, np.array(h), H, np.full(n_att, sigma_attitude**2)

    def measurement(self, sample, sigma_attitude: float) -> Measurement:
        """What the filter measures at ``sample`` (see :class:`Measurement`)."""
        return Measurement(self, sample, sigma_attitude)

    def excited(self, x, P, threshold: float) -> bool:
        """Whether the incidence is resolved from zero (see :func:`incidence_resolved`)."""
        return incidence_resolved(x, P, threshold)

    def specific_force(self, sample) -> list:
        if sample.specific_force is None:
            raise ValueError(
                f"sample at {sample.stamp} ns has no specific force (the IMU's linear "
                f"acceleration), which the flight-grade {self.name} model measures"
            )
        return list(sample.specific_force)


class Measurement:
    """One sample as a flight-grade model measures it: the EKF's ``measurement(x) -> (z, h, H, r)``
    (:meth:`measure`), and the model and sample themselves, from which the compiled filter
    (core/kernels) evaluates the same measurement inside its step."""

    __slots__ = ("model", "sample", "sigma_attitude")

    def __init__(self, model: _FlightModel, sample: Sample, sigma_attitude: float) -> None:
        self.model, self.sample, self.sigma_attitude = model, sample, sigma_attitude

    def __call__(self, x: Floats) -> tuple:
        return self.model.measure(x, self.sample, self.sigma_attitude)


class FlightKelseyModel(_FlightModel):
    """Eqs. 2-7 with gravity: F = qbar S CN_alpha / m from the measured altitude and an assumed
    density law; the states are the coefficients themselves."""

    name = "kelsey"
    code = FLIGHT_KELSEY
    exo_name = "altitude"

    def __init__(
        self,
        vehicle: Vehicle,
        known: dict,
        cn_alpha: float,
        estimated: Iterable[str],
        gravity: str,
        g: float,
        atmosphere: str = "kelsey",
        measurements: str = "velocity",
    ) -> None:
        super().__init__(vehicle, known, cn_alpha, estimated, gravity, g, (), 1.0 / cn_alpha, measurements)
        self.atmosphere = make_atmosphere(atmosphere)
        self.f_qbar = vehicle.reference_area * cn_alpha / vehicle.mass  # F per unit qbar
        self.prm = self._pack({P_ATM: self.atmosphere.code, P_F_QBAR: self.f_qbar})

    def _no_force(self, altitude):
        self.atmosphere.density(altitude)  # raises where the altitude is outside the atmosphere


class FlightRatioModel(_FlightModel):
    """Eqs. 14-16 with gravity: F = G = qbar S CN_alpha / m a state (ln G and its rate), no
    altitude, no atmosphere; the states are the coefficient ratios, but for :data:`PRODUCTS`.

    A coefficient whose every term is its ratio times G alone (Cl, Cx, Cm_0) is carried as that
    product, X_c = (c/CN_alpha) G (its state keeps the name ``<c>_ratio``). As a ratio, the
    roll equation p_dot = e G Cl/CN_alpha has the Jacobian d p_dot / d ln G = e G Cl_hat, taken at
    an estimate that is noise about the true 0 and changes sign every sample, so successive gyro
    updates pin ln G although roll says nothing of it (the EKF inconsistency of Jacobians at
    different estimates): the filter grew over-confident in G, and in Cx and Cm_alpha through it,
    with noisy accelerometers (issue 14). Cx's row a_x = G Cx/CN_alpha is the same with a Cx_hat
    uncertain by a fifth of itself, which with the IMU alone (no velocity pinning G through
    a_y, a_z) made ln G's NEES 2.9-3.6 (2.0-2.3 as a product). As products these rows are linear,
    p_dot = e X_l, a_x = X_x + b_x, and dX/dt = X d ln G/dt. Cm_alpha and Cm_q multiply a state
    besides G (alpha, q): as products their rows stay bilinear, and Cm_alpha's did worse (with the
    IMU alone ln G's NEES 2.7 at 2 s against 2.3), so they stay ratios. Everything outside the
    filter reads ratio coordinates (:meth:`reported`); the filter, its records and the smoother
    run in these."""

    name = "ratio"
    code = FLIGHT_RATIO
    exo_name = None

    def __init__(
        self,
        vehicle: Vehicle,
        known: dict,
        cn_alpha: float,
        estimated: Iterable[str],
        gravity: str,
        g: float,
        measurements: str = "velocity",
    ) -> None:
        super().__init__(vehicle, known, cn_alpha, estimated, gravity, g, ("ln_g", "ln_g_rate"), 1.0, measurements)
        self.i_g = self.i_extra
        self.products = tuple(self.index[c] for c in PRODUCTS if c in self.index)
        self.prm = self._pack({P_I_G: self.i_g})

    def state_name(self, parameter: str) -> str:
        return parameter if parameter in BIASES else f"{parameter}_ratio"

    def reported(self, y: Floats, P: np.ndarray, d: Floats | None = None) -> tuple:
        """As the base's; y (n,) or a stack (k, n) with P (k, n, n). T P T^T with T = dx/dy,
        the identity but for the products' rows (1/G at i, -x_i at g), as row then column
        operations in place on a copy, no n x n product: one state in Python floats, a stack (the
        compiled batch's) as rows of states across its samples, the same arithmetic (math.exp in
        both: the batch is the per-sample path bit for bit)."""
        if not self.products:
            return super().reported(y, P, d)
        ig = self.i_g
        P = np.array(P, dtype=float)
        x: Any  # a list of floats (one state) or an array (the stack): the same arithmetic on both
        X: Any
        g: Any
        if not (isinstance(y, np.ndarray) and y.ndim > 1):  # one state (a list or a 1-d array)
            x = X = [float(v) for v in y]
            g = math.exp(-X[ig])
            rows, cols, column = P, P.T, lambda v: v
        else:
            x = np.array(y, dtype=float)
            X = x.T  # X[i]: state i over the samples
            g = np.array([math.exp(-v) for v in X[ig].tolist()])
            rows, cols, column = P.transpose(1, 0, 2), P.transpose(2, 0, 1), lambda v: v[:, None]
        for i in self.products:
            X[i] *= g
        for A in (rows, cols):  # A[i]: P's row (then column) i, a view
            for i in self.products:
                A[i] *= column(g)
                A[i] -= column(X[i]) * A[ig]
        if d is None:
            return np.asarray(x), P
        d = np.array(d, dtype=float)
        D = d.T if d.ndim > 1 else d
        for i in self.products:
            D[i] = g * D[i] - X[i] * D[ig]
        return np.asarray(x), P, d

    def internal(self, x: Floats, P: np.ndarray) -> tuple:
        if not self.products:
            return x, P
        y, G = list(x), math.exp(x[self.i_g])
        for i in self.products:
            y[i] = x[i] * G
        A = self.inverse_tangent(x)
        return y, A.dot(P).dot(A.T)

    def reported_records(self, records: Sequence[tuple]) -> tuple:
        """As the base's. The smoother is linear, and a product's dynamics are not (dX_l/dt = X_l
        d lnG/dt): linearised at the filter's first estimates, far off, they tilted the backward
        pass at t0 (Cl/CN_alpha -2.9e-4, 16 sigma, on Table 1's flight); as a ratio Cl is
        constant and its Phi the identity. The records re-expressed: x, P and x-, P- by
        :meth:`reported`, Phi_k by T(x-_k) Phi_k A(x_k-1) and Q_k by T(x-_k) Q_k T(x-_k)^T (T = dx/dy,
        A = dy/dx), so that P- = Phi P Phi^T + Q holds in these coordinates as in the filter's."""
        X, P, XP, PP, PHI, Q = super().reported_records(records)
        if not self.products:
            return X, P, XP, PP, PHI, Q
        ig, n = self.i_g, self.n_state
        (Xr, Pr), (XPr, PPr), Qr = self.reported(X, P), self.reported(XP, PP), self.reported(XP, Q)[1]
        T, A = np.tile(np.eye(n), (len(X), 1, 1)), np.tile(np.eye(n), (len(X), 1, 1))
        for i in self.products:
            T[:, i, i], T[:, i, ig] = np.exp(-XP[:, ig]), -XPr[:, i]
            A[:, i, i], A[:, i, ig] = np.exp(X[:, ig]), X[:, i]
        PHI[1:] = T[1:] @ PHI[1:] @ A[:-1]
        return Xr, Pr, XPr, PPr, PHI, Qr

    def noise_scale(self, x: Floats) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        s = np.ones(x.shape)
        if self.products:  # math.exp, as the kernel's: a batch's records are add's bit for bit
            g = x[..., self.i_g]
            G = np.array([math.exp(v) for v in g.ravel().tolist()]).reshape(g.shape)
            for i in self.products:
                s[..., i] = G * G
        return s

    def tangent(self, y: Floats) -> np.ndarray:
        T = np.eye(self.n_state)
        chain(self.prm, y, math.exp(-y[self.i_g]), T)  # the chain rule applied to the identity
        return T

    def inverse_tangent(self, x: Floats) -> np.ndarray:
        A, G, ig = np.eye(self.n_state), math.exp(x[self.i_g]), self.i_g
        for i in self.products:
            A[i, i], A[i, ig] = G, x[i] * G
        return A


def incidence_resolved(x: Floats, P: np.ndarray, threshold: float) -> bool:
    """Whether the estimated lateral velocity (v, w) is distinguishable from zero.

    Cm_alpha acts through alpha and beta alone: where the resultant incidence is not resolved
    from zero by the filter's own covariance, the Jacobian d f / d Cm_alpha (proportional to
    alpha-hat, beta-hat) is noise, and updating Cm_alpha on it makes the estimate wander while its
    sigma shrinks. The test statistic [v w] P_vw^-1 [v w]^T is chi-square with 2 dof when the
    true lateral velocity is zero; ``threshold`` is its quantile (estimator.excitation).
    """
    v, w = x[1], x[2]
    a, b, d = P.item(1, 1), P.item(1, 2), P.item(2, 2)  # Python floats for the scalar arithmetic below
    det = a * d - b * b
    if not det > 0.0:
        return False
    return (d * v * v - 2.0 * b * v * w + a * w * w) / det > threshold
