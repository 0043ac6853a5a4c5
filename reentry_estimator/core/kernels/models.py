"""The identification models' rhs, Jacobian and measurement, and the atmospheres, compiled.

Each function restates, operation for operation, its plain-Python reference (core/models.py,
core/flight_models.py, core/atmosphere.py), so the two agree to the last bits but for the order
of a few sums; test/test_core_compiled.py holds them to 1e-12. A model is a code (which
equations) and a flat parameter vector (:func:`pack`, layout ``P_*``): one kernel serves the
four models and both atmospheres, so the EKF step has a single compiled signature.
"""

import math

import numpy as np
from fluids import atmosphere as fluids_atmosphere
from numba import njit

from ..atmosphere import KELSEY_EXPONENT, KELSEY_LAPSE, KELSEY_RHO0
from ..flight_models import FlightKelseyModel, FlightRatioModel
from ..models import KelseyModel, RatioModel

PAPER_KELSEY, PAPER_RATIO, FLIGHT_KELSEY, FLIGHT_RATIO = range(4)
CODES = {KelseyModel: PAPER_KELSEY, RatioModel: PAPER_RATIO,
         FlightKelseyModel: FLIGHT_KELSEY, FlightRatioModel: FLIGHT_RATIO}
ATMOSPHERE_CODES = {"kelsey": 0, "us1976": 1}

# The parameter vector: one layout for every model (an entry a model does not use stays 0).
(P_N, P_I_PARAM, P_ATTITUDE, P_I_ATT, P_G, P_K, P_HALF_D, P_ATM, P_S_M, P_SD_IX, P_SD_I, P_CX,
 P_CN_ALPHA, P_CM_Q, P_E, P_J, P_CX_BAR, P_CMQ_BAR, P_EPS2, P_I_G) = range(20)
N_PARAMS = 20
_ATTRIBUTES = {P_G: "g", P_K: "k", P_HALF_D: "half_d", P_S_M: "s_m", P_SD_IX: "sd_ix", P_SD_I: "sd_i",
               P_CX: "cx", P_CN_ALPHA: "cn_alpha", P_CM_Q: "cm_q", P_E: "e", P_J: "j", P_CX_BAR: "cx_bar",
               P_CMQ_BAR: "cmq_bar", P_EPS2: "eps2", P_I_G: "i_g"}

# The 1976 atmosphere's layers, read from fluids itself (only its few lines of arithmetic are
# restated below: fluids' own numba port execs rewritten source, which numba cannot cache).
_H_STD = np.array(fluids_atmosphere.H_std, dtype=float)
_T_GRAD = np.array(fluids_atmosphere.T_grad, dtype=float)
_T_STD = np.array(fluids_atmosphere.T_std, dtype=float)
_P_STD = np.array(fluids_atmosphere.P_std, dtype=float)
_R0 = float(fluids_atmosphere.r0)
_G0 = float(fluids_atmosphere.g0)
_M0 = float(fluids_atmosphere.M0)
_R_GAS = 8314.32                   # J/(kmol K), as ATMOSPHERE_1976.__init__ has it
_M0_OVER_R = 0.00348367635597379   # as ATMOSPHERE_1976.density has it
_GAMMA_R_OVER_M0 = 401.87430086589046   # as ATMOSPHERE_1976.sonic_velocity has it


def pack(model):
    """(code, parameter vector) of an identification model of core/models.py or flight_models.py."""
    try:
        code = CODES[type(model)]
    except KeyError:
        raise TypeError(f"no compiled kernel for {type(model).__name__}") from None
    prm = np.zeros(N_PARAMS)
    prm[P_N] = model.n_state
    prm[P_I_PARAM] = model.n_state - 2
    for i, name in _ATTRIBUTES.items():
        prm[i] = float(getattr(model, name, 0.0) or 0.0)
    if code in (FLIGHT_KELSEY, FLIGHT_RATIO):
        prm[P_ATTITUDE] = float(model.attitude)
        prm[P_I_ATT] = model.i_att if model.attitude else 0
    if code in (PAPER_KELSEY, FLIGHT_KELSEY):
        prm[P_ATM] = ATMOSPHERE_CODES[model.atmosphere.name]
    return code, prm


@njit("float64(float64)", cache=True)
def kelsey_density(altitude):
    """Eq. 7 (atmosphere.KelseyAtmosphere); NaN above its ceiling, where the reference raises."""
    base = 1.0 - KELSEY_LAPSE * altitude
    if not base > 0.0:
        return math.nan
    return KELSEY_RHO0 * base ** KELSEY_EXPONENT


@njit("Tuple((int64, float64))(float64)", cache=True)
def us1976_layer(z):
    """ATMOSPHERE_1976's layer at geometric altitude z: its index and the geopotential height above its base."""
    h = _R0 * z / (_R0 + z)
    i = 7
    if h <= 0.0:
        i = 0
    else:
        for ind in range(8):
            if _H_STD[ind] >= h:
                i = ind - 1
                break
    return i, h - _H_STD[i]


@njit("float64(float64)", cache=True)
def us1976_density(z):
    """fluids.atmosphere.ATMOSPHERE_1976(z).rho (dT = 0), in its own order of operations."""
    if not math.isfinite(z):
        return math.nan
    i, above = us1976_layer(z)
    t_layer, t_increase, p_layer = _T_STD[i], _T_GRAD[i], _P_STD[i]
    t = t_layer + t_increase * above
    if t_increase == 0.0:
        p = p_layer * math.exp(-_G0 * _M0 * above / (_R_GAS * t_layer))
    else:
        p = p_layer * (t_layer / t) ** (_G0 * _M0 / (_R_GAS * t_increase))
    return p * _M0_OVER_R / t


@njit("float64(float64)", cache=True)
def us1976_sonic_speed(z):
    """fluids.atmosphere.ATMOSPHERE_1976(z).v_sonic (dT = 0): sqrt(gamma R T / M0) of the layer's temperature."""
    if not math.isfinite(z):
        return math.nan
    i, above = us1976_layer(z)
    return math.sqrt(_GAMMA_R_OVER_M0 * (_T_STD[i] + _T_GRAD[i] * above))


@njit("float64(int64, float64)", cache=True)
def density(kind, altitude):
    return kelsey_density(altitude) if kind == 0 else us1976_density(altitude)


@njit("float64(float64[::1], float64[::1], float64, float64[::1], float64[::1])", cache=True)
def paper_kelsey_rhs(prm, x, altitude, f, jac):
    """models.KelseyModel.rhs; returns rho (NaN: the altitude is outside the atmosphere)."""
    u, v, w, p, q, r, cl, cma = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
    rho = density(int(prm[P_ATM]), altitude)
    v2 = u * u + v * v + w * w
    speed = math.sqrt(v2)
    inv_v = 1.0 / speed
    inv_v3 = inv_v / v2
    qbar = 0.5 * rho * v2
    uw = u * u + w * w
    uv = u * u + v * v
    alpha = math.atan(w / u)
    beta = math.atan(v / u)
    a_u, a_w = -w / uw, u / uw
    b_u, b_v = -v / uv, u / uv
    qr_u, qr_v, qr_w = rho * u, rho * v, rho * w
    sd_ix = prm[P_SD_IX]
    cxa = prm[P_CX] * prm[P_S_M]
    cna = prm[P_CN_ALPHA] * prm[P_S_M]
    b = prm[P_SD_I]
    k = prm[P_K]
    dq_ = prm[P_CM_Q] * prm[P_HALF_D]
    m4 = cma * alpha + dq_ * q * inv_v
    m5 = -cma * beta + dq_ * r * inv_v
    f[0] = cxa * qbar - w * q + v * r
    f[1] = -cna * beta * qbar - u * r + p * w
    f[2] = -cna * alpha * qbar - v * p + q * u
    f[3] = cl * qbar * sd_ix
    f[4] = b * qbar * m4 + k * p * r
    f[5] = b * qbar * m5 - k * p * q
    f[6] = 0.0
    f[7] = 0.0
    c = cl * sd_ix
    jac[:] = 0.0
    jac[0], jac[1], jac[2], jac[4], jac[5] = cxa * qr_u, cxa * qr_v + r, cxa * qr_w - q, -w, v
    jac[8] = -cna * (b_u * qbar + beta * qr_u) - r
    jac[9] = -cna * (b_v * qbar + beta * qr_v)
    jac[10], jac[11], jac[13] = -cna * beta * qr_w + p, w, -u
    jac[16] = -cna * (a_u * qbar + alpha * qr_u) + q
    jac[17] = -cna * alpha * qr_v - p
    jac[18] = -cna * (a_w * qbar + alpha * qr_w)
    jac[19], jac[20] = -v, u
    jac[24], jac[25], jac[26], jac[30] = c * qr_u, c * qr_v, c * qr_w, qbar * sd_ix
    jac[32] = b * (qr_u * m4 + qbar * (cma * a_u - dq_ * q * u * inv_v3))
    jac[33] = b * (qr_v * m4 - qbar * dq_ * q * v * inv_v3)
    jac[34] = b * (qr_w * m4 + qbar * (cma * a_w - dq_ * q * w * inv_v3))
    jac[35], jac[36], jac[37], jac[39] = k * r, b * qbar * dq_ * inv_v, k * p, b * qbar * alpha
    jac[40] = b * (qr_u * m5 + qbar * (-cma * b_u - dq_ * r * u * inv_v3))
    jac[41] = b * (qr_v * m5 + qbar * (-cma * b_v - dq_ * r * v * inv_v3))
    jac[42] = b * (qr_w * m5 - qbar * dq_ * r * w * inv_v3)
    jac[43], jac[44], jac[45], jac[47] = -k * q, -k * p, b * qbar * dq_ * inv_v, -b * qbar * beta
    return rho


@njit("void(float64[::1], float64[::1], float64, float64[::1], float64[::1])", cache=True)
def paper_ratio_rhs(prm, x, lateral_acceleration, f, jac):
    """models.RatioModel.rhs."""
    u, v, w, p, q, r, clb, cmab = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
    A = lateral_acceleration
    eps2 = prm[P_EPS2]
    inv_u = 1.0 / u
    lat = math.sqrt(v * v + w * w)
    eta = lat * inv_u
    den = 1.0 / (eta * eta + eps2)
    G = A * eta * den
    dG = A * (eps2 - eta * eta) * den * den
    if lat > 0.0:
        e_v, e_w = v * inv_u / lat, w * inv_u / lat
    else:
        e_v = e_w = 0.0
    G_u, G_v, G_w = -dG * eta * inv_u, dG * e_v, dG * e_w
    alpha, beta = w * inv_u, v * inv_u
    a_u, b_u = -alpha * inv_u, -beta * inv_u
    v2 = u * u + v * v + w * w
    inv_v = 1.0 / math.sqrt(v2)
    inv_v3 = inv_v / v2
    cxb = prm[P_CX_BAR]
    e, j, k = prm[P_E], prm[P_J], prm[P_K]
    dq_ = prm[P_CMQ_BAR] * prm[P_HALF_D]
    m4 = cmab * alpha + dq_ * q * inv_v
    m5 = -cmab * beta + dq_ * r * inv_v
    f[0] = cxb * G - w * q + v * r
    f[1] = -beta * G - u * r + p * w
    f[2] = -alpha * G - v * p + q * u
    f[3] = clb * e * G
    f[4] = j * G * m4 + k * p * r
    f[5] = j * G * m5 - k * p * q
    f[6] = 0.0
    f[7] = 0.0
    c = clb * e
    jac[:] = 0.0
    jac[0], jac[1], jac[2], jac[4], jac[5] = cxb * G_u, cxb * G_v + r, cxb * G_w - q, -w, v
    jac[8], jac[9], jac[10] = -(b_u * G + beta * G_u) - r, -(inv_u * G + beta * G_v), -beta * G_w + p
    jac[11], jac[13] = w, -u
    jac[16], jac[17], jac[18] = -(a_u * G + alpha * G_u) + q, -alpha * G_v - p, -(inv_u * G + alpha * G_w)
    jac[19], jac[20] = -v, u
    jac[24], jac[25], jac[26], jac[30] = c * G_u, c * G_v, c * G_w, e * G
    jac[32] = j * (G_u * m4 + G * (cmab * a_u - dq_ * q * u * inv_v3))
    jac[33] = j * (G_v * m4 - G * dq_ * q * v * inv_v3)
    jac[34] = j * (G_w * m4 + G * (cmab * inv_u - dq_ * q * w * inv_v3))
    jac[35], jac[36], jac[37], jac[39] = k * r, j * G * dq_ * inv_v, k * p, j * G * alpha
    jac[40] = j * (G_u * m5 + G * (-cmab * b_u - dq_ * r * u * inv_v3))
    jac[41] = j * (G_v * m5 + G * (-cmab * inv_u - dq_ * r * v * inv_v3))
    jac[42] = j * (G_w * m5 - G * dq_ * r * w * inv_v3)
    jac[43], jac[44], jac[45], jac[47] = -k * q, -k * p, j * G * dq_ * inv_v, -j * G * beta


@njit("void(float64[::1], float64[::1], float64[::1], float64[::1])", cache=True)
def gravity(prm, x, f, J):
    """flight_models._FlightModel._gravity: gravity into f[0:3], the Euler kinematics, their rows."""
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


@njit("float64(float64[::1], float64[::1], float64, float64[::1], float64[::1])", cache=True)
def flight_kelsey_rhs(prm, x, altitude, f, J):
    """flight_models.FlightKelseyModel.rhs; returns rho (NaN: outside the atmosphere)."""
    n, c = int(prm[P_N]), int(prm[P_I_PARAM])
    u, v, w, p, q, r = x[0], x[1], x[2], x[3], x[4], x[5]
    cl, cma = x[c], x[c + 1]
    J[:] = 0.0
    rho = density(int(prm[P_ATM]), altitude)
    v2 = u * u + v * v + w * w
    inv_v = 1.0 / math.sqrt(v2)
    inv_v3 = inv_v / v2
    qbar = 0.5 * rho * v2
    uw, uv = u * u + w * w, u * u + v * v
    alpha, beta = math.atan(w / u), math.atan(v / u)
    a_u, a_w = -w / uw, u / uw
    b_u, b_v = -v / uv, u / uv
    qr = (rho * u, rho * v, rho * w)
    sd_ix = prm[P_SD_IX]
    cxa, cna = prm[P_CX] * prm[P_S_M], prm[P_CN_ALPHA] * prm[P_S_M]
    b, k, dq_ = prm[P_SD_I], prm[P_K], prm[P_CM_Q] * prm[P_HALF_D]
    m4 = cma * alpha + dq_ * q * inv_v
    m5 = -cma * beta + dq_ * r * inv_v
    f[:] = 0.0
    f[0] = cxa * qbar - w * q + v * r
    f[1] = -cna * beta * qbar - u * r + p * w
    f[2] = -cna * alpha * qbar - v * p + q * u
    f[3] = cl * qbar * sd_ix
    f[4] = b * qbar * m4 + k * p * r
    f[5] = b * qbar * m5 - k * p * q
    d_alpha = (a_u, 0.0, a_w)
    d_beta = (b_u, b_v, 0.0)
    vel = (u, v, w)
    for j in range(3):
        J[j] = cxa * qr[j]
        J[n + j] = -cna * (d_beta[j] * qbar + beta * qr[j])
        J[2 * n + j] = -cna * (d_alpha[j] * qbar + alpha * qr[j])
        J[3 * n + j] = cl * sd_ix * qr[j]
        J[4 * n + j] = b * (qr[j] * m4 + qbar * (cma * d_alpha[j] - dq_ * q * vel[j] * inv_v3))
        J[5 * n + j] = b * (qr[j] * m5 + qbar * (-cma * d_beta[j] - dq_ * r * vel[j] * inv_v3))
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
    J[3 * n + c] = qbar * sd_ix
    J[4 * n + 3], J[4 * n + 4], J[4 * n + 5] = k * r, b * qbar * dq_ * inv_v, k * p
    J[4 * n + c + 1] = b * qbar * alpha
    J[5 * n + 3], J[5 * n + 4], J[5 * n + 5] = -k * q, -k * p, b * qbar * dq_ * inv_v
    J[5 * n + c + 1] = -b * qbar * beta
    gravity(prm, x, f, J)
    return rho


@njit("void(float64[::1], float64[::1], float64[::1], float64[::1])", cache=True)
def flight_ratio_rhs(prm, x, f, J):
    """flight_models.FlightRatioModel.rhs (no exogenous input)."""
    n, c, ig = int(prm[P_N]), int(prm[P_I_PARAM]), int(prm[P_I_G])
    u, v, w, p, q, r = x[0], x[1], x[2], x[3], x[4], x[5]
    clb, cmab = x[c], x[c + 1]
    J[:] = 0.0
    G = math.exp(x[ig])
    v2 = u * u + v * v + w * w
    inv_v = 1.0 / math.sqrt(v2)
    inv_v3 = inv_v / v2
    uw, uv = u * u + w * w, u * u + v * v
    alpha, beta = math.atan(w / u), math.atan(v / u)
    d_alpha = (-w / uw, 0.0, u / uw)
    d_beta = (-v / uv, u / uv, 0.0)
    cxb, e, jj, k = prm[P_CX_BAR], prm[P_E], prm[P_J], prm[P_K]
    dq_ = prm[P_CMQ_BAR] * prm[P_HALF_D]
    m4 = cmab * alpha + dq_ * q * inv_v
    m5 = -cmab * beta + dq_ * r * inv_v
    f[:] = 0.0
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
    gravity(prm, x, f, J)


@njit("boolean(int64, float64[::1], float64[::1], float64, float64[::1], float64[::1])", cache=True)
def rhs(code, prm, x, exo, f, J):
    """The model ``code``'s derivative into f and its whole Jacobian into J (flat, row-major);
    False where the reference raises (the altitude outside the assumed atmosphere)."""
    if code == PAPER_RATIO:
        paper_ratio_rhs(prm, x, exo, f, J)
    elif code == FLIGHT_RATIO:
        flight_ratio_rhs(prm, x, f, J)
    elif code == PAPER_KELSEY:
        return not math.isnan(paper_kelsey_rhs(prm, x, exo, f, J))
    else:
        return not math.isnan(flight_kelsey_rhs(prm, x, exo, f, J))
    return True


@njit("float64(float64)", cache=True)
def wrap(angle):
    """flight_models.wrap: an angle difference in [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@njit("boolean(int64, float64[::1], float64[::1], float64, float64[::1], int64, float64[::1], float64[::1],"
      " float64[:, ::1])", cache=True)
def measure(code, prm, x, altitude, z_in, n_att, z, h, H):
    """The flight-grade ``measure(x, sample)``: u v w p q r, a_x a_y a_z, then (phi, theta) when
    ``n_att`` = 2. ``z_in`` holds the sample's values (the angles as measured); z gets them with
    the angles' innovations taken the short way round, h the prediction, H its Jacobian (zeroed
    here). False where the reference raises (the altitude outside the assumed atmosphere)."""
    u, v, w = x[0], x[1], x[2]
    H[:, :] = 0.0
    for i in range(6):
        z[i] = z_in[i]
        h[i] = x[i]
        H[i, i] = 1.0
    for i in range(6, 9):
        z[i] = z_in[i]
    uw, uv = u * u + w * w, u * u + v * v
    alpha, beta = math.atan(w / u), math.atan(v / u)
    if code == FLIGHT_KELSEY:
        rho = density(int(prm[P_ATM]), altitude)
        if math.isnan(rho):
            return False
        qbar = 0.5 * rho * (u * u + v * v + w * w)
        d_alpha = (-w / uw, 0.0, u / uw)
        d_beta = (-v / uv, u / uv, 0.0)
        cxa, cna = prm[P_CX] * prm[P_S_M], prm[P_CN_ALPHA] * prm[P_S_M]
        h[6], h[7], h[8] = cxa * qbar, -cna * beta * qbar, -cna * alpha * qbar
        for j in range(3):
            qr = rho * x[j]
            H[6, j] = cxa * qr
            H[7, j] = -cna * (d_beta[j] * qbar + beta * qr)
            H[8, j] = -cna * (d_alpha[j] * qbar + alpha * qr)
    else:
        ig = int(prm[P_I_G])
        G = math.exp(x[ig])
        cx_bar = prm[P_CX_BAR]
        h[6], h[7], h[8] = cx_bar * G, -beta * G, -alpha * G
        H[6, ig] = cx_bar * G
        H[7, 0], H[7, 1], H[7, ig] = v / uv * G, -u / uv * G, -beta * G
        H[8, 0], H[8, 2], H[8, ig] = w / uw * G, -u / uw * G, -alpha * G
    if n_att:
        a = int(prm[P_I_ATT])
        for i in range(2):
            z[9 + i] = x[a + i] + wrap(z_in[9 + i] - x[a + i])
            h[9 + i] = x[a + i]
            H[9 + i, a + i] = 1.0
    return True
