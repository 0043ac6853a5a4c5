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
 P_CN_ALPHA, P_CM_Q, P_E, P_J, P_CX_BAR, P_CMQ_BAR, P_EPS2, P_I_G, P_TO_RATIO, P_F_QBAR) = range(22)
P_C_INDEX = 22          # the flight models' six coefficients: state index (-1: known) ...
P_C_FIXED = 28          # ... and ratio where known (flight_models.COEFFICIENTS order)
P_B_INDEX = 34          # the three accelerometer biases' state indices (-1: none)
P_VELOCITY = 37         # 1: u v w measured; 0: the IMU alone
P_PRODUCT = 38          # per coefficient, 1: its state is the product with G (flight_models.PRODUCTS)
N_PARAMS = 44
_ATTRIBUTES = {P_G: "g", P_K: "k", P_HALF_D: "half_d", P_S_M: "s_m", P_SD_IX: "sd_ix", P_SD_I: "sd_i",
               P_CX: "cx", P_CN_ALPHA: "cn_alpha", P_CM_Q: "cm_q", P_E: "e", P_J: "j", P_CX_BAR: "cx_bar",
               P_CMQ_BAR: "cmq_bar", P_EPS2: "eps2", P_I_G: "i_g", P_TO_RATIO: "to_ratio", P_F_QBAR: "f_qbar"}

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
        prm[P_C_INDEX:P_C_INDEX + 6] = model.c_index
        prm[P_C_FIXED:P_C_FIXED + 6] = model.c_fixed
        prm[P_B_INDEX:P_B_INDEX + 3] = model.b_index
        prm[P_VELOCITY] = float(model.velocity)
        prm[P_PRODUCT:P_PRODUCT + 6] = [float(i in model.products) for i in model.c_index]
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


@njit("UniTuple(float64, 4)(int64, float64[::1], float64[::1], float64)", cache=True)
def force(code, prm, x, altitude):
    """flight_models.*.force: (F, its gradient): by u v w for the K-model, by ln G (then 0, 0)
    for the ratio model; F NaN where the altitude is outside the K-model's atmosphere. Tuples,
    not arrays: the step calls this 17 times and an array would be a heap allocation each."""
    if code == FLIGHT_KELSEY:
        rho = density(int(prm[P_ATM]), altitude)
        fr = rho * prm[P_F_QBAR]
        u, v, w = x[0], x[1], x[2]
        return 0.5 * fr * (u * u + v * v + w * w), fr * u, fr * v, fr * w
    G = math.exp(x[int(prm[P_I_G])])
    return G, G, 0.0, 0.0


@njit("float64(float64[::1], float64[::1], int64, float64)", cache=True)
def ratio(prm, x, c, g_inv):
    """flight_models._FlightModel.ratios' coefficient c at the filter's x (a product's state
    times ``g_inv``, 1/G, as FlightRatioModel.as_ratios has it)."""
    i = int(prm[P_C_INDEX + c])
    if i < 0:
        return prm[P_C_FIXED + c]
    if prm[P_PRODUCT + c] != 0.0:
        return x[i] * g_inv * prm[P_TO_RATIO]
    return x[i] * prm[P_TO_RATIO]


@njit("float64(int64, float64[::1], float64[::1], int64)", cache=True)
def noise_scale(code, prm, x, a):
    """flight_models.*.noise_scale(x)[a]: G^2 for a product state of the ratio model, else 1."""
    if code != FLIGHT_RATIO:
        return 1.0
    for c in range(6):
        if prm[P_PRODUCT + c] != 0.0 and int(prm[P_C_INDEX + c]) == a:
            G = math.exp(x[int(prm[P_I_G])])
            return G * G
    return 1.0


@njit("void(float64[::1], float64[::1], float64, float64[:, ::1])", cache=True)
def chain(prm, x, g_inv, A):
    """flight_models.FlightRatioModel._chain: A's columns, derivatives by the ratio coordinates,
    made derivatives by the filter's x (nothing where no state is a product)."""
    ig = int(prm[P_I_G])
    for c in range(6):
        if prm[P_PRODUCT + c] == 0.0 or prm[P_C_INDEX + c] < 0:
            continue
        i = int(prm[P_C_INDEX + c])
        xi = x[i] * g_inv
        for row in range(A.shape[0]):
            A[row, ig] -= xi * A[row, i]
            A[row, i] *= g_inv


@njit("boolean(int64, float64[::1], float64[::1], float64, float64[::1], float64[::1])", cache=True)
def flight_rhs(code, prm, x, altitude, f, J):
    """flight_models._FlightModel.rhs; False where F is not defined (no atmosphere there)."""
    n, s = int(prm[P_N]), prm[P_TO_RATIO]
    u, v, w, p, q, r = x[0], x[1], x[2], x[3], x[4], x[5]
    J[:] = 0.0
    F, dF0, dF1, dF2 = force(code, prm, x, altitude)
    if math.isnan(F):
        return False
    g_inv = math.exp(-x[int(prm[P_I_G])]) if code == FLIGHT_RATIO else 1.0
    cxb, clb, cmab = ratio(prm, x, 0, g_inv), ratio(prm, x, 1, g_inv), ratio(prm, x, 2, g_inv)
    cmqb, cm0b, cma3b = ratio(prm, x, 3, g_inv), ratio(prm, x, 4, g_inv), ratio(prm, x, 5, g_inv)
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
    cm = cmab + cma3b * eta2
    m4 = cm * alpha + dq_ * q * inv_v + cm0b
    m5 = -cm * beta + dq_ * r * inv_v
    f[:] = 0.0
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
    if code == FLIGHT_KELSEY:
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
    i_cx, i_cl, i_cma = int(prm[P_C_INDEX]), int(prm[P_C_INDEX + 1]), int(prm[P_C_INDEX + 2])
    i_cmq, i_cm0, i_cma3 = int(prm[P_C_INDEX + 3]), int(prm[P_C_INDEX + 4]), int(prm[P_C_INDEX + 5])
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
        chain(prm, x, g_inv, J.reshape((n, n)))
        ig = int(prm[P_I_G])
        f[ig] = x[ig + 1]
        J[ig * n + ig + 1] = 1.0
        for c in range(6):
            i = int(prm[P_C_INDEX + c])
            if prm[P_PRODUCT + c] != 0.0 and i >= 0:
                f[i] = x[i] * x[ig + 1]
                J[i * n:(i + 1) * n] = 0.0
                J[i * n + i], J[i * n + ig + 1] = x[ig + 1], x[i]
    return True


@njit("boolean(int64, float64[::1], float64[::1], float64, float64[::1], float64[::1])", cache=True)
def rhs(code, prm, x, exo, f, J):
    """The model ``code``'s derivative into f and its whole Jacobian into J (flat, row-major);
    False where the reference raises (the altitude outside the assumed atmosphere)."""
    if code == PAPER_RATIO:
        paper_ratio_rhs(prm, x, exo, f, J)
    elif code == PAPER_KELSEY:
        return not math.isnan(paper_kelsey_rhs(prm, x, exo, f, J))
    else:
        return flight_rhs(code, prm, x, exo, f, J)
    return True


@njit("float64(float64)", cache=True)
def wrap(angle):
    """flight_models.wrap: an angle difference in [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@njit("boolean(int64, float64[::1], float64[::1], float64, float64[::1], int64, float64[::1], float64[::1],"
      " float64[:, ::1])", cache=True)
def measure(code, prm, x, altitude, z_in, n_att, z, h, H):
    """The flight-grade ``measure(x, sample)``: [u v w] p q r, a_x a_y a_z, then (phi, theta)
    when ``n_att`` = 2. ``z_in`` holds the sample's values (the angles as measured); z gets them
    with the angles' innovations taken the short way round, h the prediction, H its Jacobian
    (zeroed here). False where the reference raises (the altitude outside the assumed atmosphere)."""
    u, v, w = x[0], x[1], x[2]
    nv = 3 if prm[P_VELOCITY] != 0.0 else 0
    H[:, :] = 0.0
    for i in range(nv + 3):
        z[i] = z_in[i]
        h[i] = x[3 - nv + i]
        H[i, 3 - nv + i] = 1.0
    ra = nv + 3
    for i in range(ra, ra + 3):
        z[i] = z_in[i]
    F, dF0, dF1, dF2 = force(code, prm, x, altitude)
    if math.isnan(F):
        return False
    g_inv = math.exp(-x[int(prm[P_I_G])]) if code == FLIGHT_RATIO else 1.0
    cxb = ratio(prm, x, 0, g_inv)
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
    i_cx = int(prm[P_C_INDEX])
    if i_cx >= 0:
        H[ra, i_cx] = prm[P_TO_RATIO] * F
    for row in range(3):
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
