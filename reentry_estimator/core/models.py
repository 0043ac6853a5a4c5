"""The paper's identification models: state derivatives and their analytic Jacobians.

Both models carry the augmented state x = [u v w p q r c1 c2] with constant parameters
(c1, c2): Kelsey's K-model estimates (Cl, Cm_alpha), the paper's ratio model (Cl/CN_alpha,
Cm_alpha/CN_alpha). Both neglect gravity, as the paper's do, and both use the restoring side
force (-beta in the v equation), matching the truth (see :mod:`truth`).

The equations are written once, as :func:`kelsey_rhs` and :func:`ratio_rhs` (numba's subset,
:func:`kernels.kernel`): the classes are their configuration, a flat parameter vector
(``prm``, layout ``P_*``, which the compiled filter takes as it is: kernels/models.py) and the
call. ``rhs(x, exo, jac)`` returns the derivative as a list of 8 floats and writes the six
non-zero rows of the Jacobian df/dx, row-major, into the flat buffer ``jac`` (the parameter
rows are zero, left as they are); :func:`jacobian` gives the full 8x8 matrix. ``exo`` is the
exogenous input at that instant: the altitude (m) for the K-model, the measured resultant
lateral acceleration A (m/s^2) for the ratio model. x and the parameters are read as Python
floats (lists) on the reference path: scalar arithmetic on floats, written into a buffer the
filter owns.
"""

from __future__ import annotations

import math
from collections.abc import MutableSequence, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .atmosphere import density, make_atmosphere
from .kernels import kernel

if TYPE_CHECKING:
    from .case import EstimatorConfig, Vehicle

N_STATE = 8
N_ROWS = 6 * N_STATE  # the filled part of the Jacobian: the parameters are constant
PAPER_KELSEY, PAPER_RATIO = 0, 1  # the models' codes (kernels/models.py dispatches on them)

# The parameter vector of the paper's models. P_N, the state count, is every model's first
# entry (flight_models.py's vector starts with it too).
(P_N, P_ATM, P_K, P_HALF_D, P_S_M, P_SD_IX, P_SD_I, P_CX, P_CN_ALPHA, P_CM_Q, P_E, P_J, P_CX_BAR, P_CMQ_BAR, P_EPS2) = (
    range(15)
)
N_PARAMS = 15
Floats = Sequence[float] | np.ndarray  # read by index: an array compiled, a list or an array in Python
MutableFloats = MutableSequence[float]  # written by index


def parameter_vector(size: int, entries: dict) -> list[float]:
    """A parameter vector of ``size`` floats: ``entries`` (index: value), 0 elsewhere."""
    prm = [0.0] * size
    for i, value in entries.items():
        prm[i] = float(value)
    return prm


def jacobian(model: KelseyModel | RatioModel, x: Floats, exo: float) -> tuple[list, np.ndarray]:
    """Derivative and full 8x8 Jacobian of ``model`` at ``x``."""
    J = np.zeros((N_STATE, N_STATE))
    f = model.rhs(x, exo, J.reshape(-1))
    return f, J


@kernel("boolean(float64[::1], float64[::1], float64, float64[::1], float64[::1])")
def kelsey_rhs(prm: Floats, x: Floats, altitude: float, f: MutableFloats, jac: np.ndarray) -> bool:
    """Eqs. 2-7 into f and the first six rows of jac; False where the altitude is outside the
    atmosphere (rho NaN)."""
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
    a_u, a_w = -w / uw, u / uw  # d alpha / du, dw
    b_u, b_v = -v / uv, u / uv  # d beta / du, dv
    qr_u, qr_v, qr_w = rho * u, rho * v, rho * w  # d qbar / du, dv, dw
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
    # Rows: d f_i / d(u v w p q r c1 c2), row i at 8 i.
    jac[:N_ROWS] = 0.0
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
    return not math.isnan(rho)


@kernel("void(float64[::1], float64[::1], float64, float64[::1], float64[::1])")
def ratio_rhs(prm: Floats, x: Floats, lateral_acceleration: float, f: MutableFloats, jac: np.ndarray) -> None:
    """Eqs. 14-19 into f and the first six rows of jac (see :class:`RatioModel` for G)."""
    u, v, w, p, q, r, clb, cmab = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
    A = lateral_acceleration
    eps2 = prm[P_EPS2]
    inv_u = 1.0 / u
    lat = math.sqrt(v * v + w * w)
    eta = lat * inv_u
    den = 1.0 / (eta * eta + eps2)
    G = A * eta * den
    dG = A * (eps2 - eta * eta) * den * den  # dG / d eta
    if lat > 0.0:
        e_v, e_w = v * inv_u / lat, w * inv_u / lat
    else:
        e_v = e_w = 0.0
    G_u, G_v, G_w = -dG * eta * inv_u, dG * e_v, dG * e_w
    alpha, beta = w * inv_u, v * inv_u
    a_u, b_u = -alpha * inv_u, -beta * inv_u  # d alpha/du, d beta/du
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
    # Rows: d f_i / d(u v w p q r c1 c2), row i at 8 i.
    jac[:N_ROWS] = 0.0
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


class KelseyModel:
    """Eqs. 2-7: aerodynamics through qbar = rho(h) V^2 / 2 with rho from an assumed atmosphere."""

    name = "kelsey"
    code = PAPER_KELSEY
    form = "paper"
    n_state = N_STATE
    n_meas = 6
    state_names = ("u", "v", "w", "p", "q", "r", "cl", "cm_alpha")
    exo_name = "altitude"
    exo_smooth = (float, float)  # the altitude is smooth as it is

    def __init__(self, vehicle: Vehicle, cx: float, cn_alpha: float, cm_q: float, atmosphere: str = "kelsey") -> None:
        self.atmosphere = make_atmosphere(atmosphere)
        self.s_m = vehicle.reference_area / vehicle.mass
        self.sd_ix = vehicle.reference_area * vehicle.diameter / vehicle.ixx
        self.sd_i = vehicle.reference_area * vehicle.diameter / vehicle.iyy
        self.k = 1.0 - vehicle.ixx / vehicle.iyy
        self.half_d = 0.5 * vehicle.diameter
        self.cx, self.cn_alpha, self.cm_q = cx, cn_alpha, cm_q
        # Estimated parameters are the coefficients themselves.
        self.parameter_scale = 1.0
        self.prm = parameter_vector(
            N_PARAMS,
            {
                P_N: N_STATE,
                P_ATM: self.atmosphere.code,
                P_K: self.k,
                P_HALF_D: self.half_d,
                P_S_M: self.s_m,
                P_SD_IX: self.sd_ix,
                P_SD_I: self.sd_i,
                P_CX: cx,
                P_CN_ALPHA: cn_alpha,
                P_CM_Q: cm_q,
            },
        )

    def rhs(self, x: Floats, altitude: float, jac: np.ndarray) -> list:
        f = [0.0] * N_STATE
        if not kelsey_rhs(self.prm, x, altitude, f, jac):
            self.atmosphere.density(altitude)  # raises: the altitude is outside the atmosphere
        return f


class RatioModel:
    """Eqs. 14-19: aerodynamics through G = A/eta = qbar S CN_alpha / m, no altitude, no density.

    The A/eta singularity. With the small-angle eta = sqrt(v^2 + w^2)/u (Eq. 19), A/eta is
    0/0 whenever the resultant angle of attack passes through zero, which the Table 1 coning
    motion does several times in 2 s (below 0.1 deg). The true ratio stays smooth (it is
    qbar S CN_alpha / m), but A/eta-hat from a noisy state estimate does not. We use the
    Tikhonov-regularised ratio G = A eta / (eta^2 + eta_f^2): it equals A/eta to a relative
    (eta_f/eta)^2 when eta >> eta_f, goes smoothly to 0 as eta -> 0 (where A -> 0 as well, so the
    forces it multiplies vanish anyway) and its derivative is bounded by A/eta_f^2, so neither
    f nor the Jacobian can be inf or NaN. eta_f (``estimator.eta_floor``) should sit at the
    angle the velocity measurements resolve, sigma_v / u (about 0.015 deg for Table 1).
    At v = w = 0 exactly, the undefined direction d eta / d(v, w) is taken as zero.
    """

    name = "ratio"
    code = PAPER_RATIO
    form = "paper"
    n_state = N_STATE
    n_meas = 6
    state_names = ("u", "v", "w", "p", "q", "r", "cl_ratio", "cm_alpha_ratio")
    exo_name = "lateral_acceleration"
    # A^2 = a_y^2 + a_z^2 is smooth where A is not (see ekf.interpolator).
    exo_smooth = (lambda a: a * a, lambda y: math.sqrt(y) if y > 0.0 else 0.0)

    def __init__(self, vehicle: Vehicle, cx: float, cn_alpha: float, cm_q: float, eta_floor: float) -> None:
        self.e = vehicle.mass * vehicle.diameter / vehicle.ixx
        self.j = vehicle.mass * vehicle.diameter / vehicle.iyy
        self.k = 1.0 - vehicle.ixx / vehicle.iyy
        self.half_d = 0.5 * vehicle.diameter
        self.cx_bar = cx / cn_alpha
        self.cmq_bar = cm_q / cn_alpha
        self.eps2 = eta_floor * eta_floor
        # Estimated ratio times this is the coefficient (Eq. 14).
        self.parameter_scale = cn_alpha
        self.prm = parameter_vector(
            N_PARAMS,
            {
                P_N: N_STATE,
                P_K: self.k,
                P_HALF_D: self.half_d,
                P_E: self.e,
                P_J: self.j,
                P_CX_BAR: self.cx_bar,
                P_CMQ_BAR: self.cmq_bar,
                P_EPS2: self.eps2,
            },
        )

    def rhs(self, x: Floats, lateral_acceleration: float, jac: np.ndarray) -> list:
        f = [0.0] * N_STATE
        ratio_rhs(self.prm, x, lateral_acceleration, f, jac)
        return f


def make_paper_model(cfg: EstimatorConfig) -> KelseyModel | RatioModel:
    """The paper's form of the identification model an :class:`EstimatorConfig` asks for."""
    known: dict[str, Any] = dict(vehicle=cfg.vehicle, cx=cfg.cx, cn_alpha=cfg.cn_alpha, cm_q=cfg.cm_q)
    if cfg.model == "kelsey":
        return KelseyModel(atmosphere=cfg.atmosphere, **known)
    if cfg.model == "ratio":
        return RatioModel(eta_floor=cfg.eta_floor, **known)
    raise ValueError(f"unknown model {cfg.model!r}; known: ratio, kelsey")
