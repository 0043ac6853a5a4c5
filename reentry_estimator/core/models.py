"""Identification models: state derivatives and their analytic Jacobians.

Both models carry the augmented state x = [u v w p q r c1 c2] with constant parameters
(c1, c2): Kelsey's K-model estimates (Cl, Cm_alpha), the paper's ratio model (Cl/CN_alpha,
Cm_alpha/CN_alpha). Both neglect gravity, as the paper's do, and both use the restoring side
force (-beta in the v equation), matching the truth (see :mod:`truth`).

``rhs(x, exo, jac)`` returns the derivative as a list of 8 floats and writes the six
non-zero rows of the Jacobian df/dx, row-major, into the flat buffer ``jac`` (the parameter
rows are zero); :func:`jacobian` gives the full 8x8 matrix. ``exo`` is the exogenous input at
that instant: the altitude (m) for the K-model, the measured resultant lateral acceleration A
(m/s^2) for the ratio model. Scalar arithmetic on floats, written into a buffer the filter
owns, is used on purpose: for an 8-state model it is several times faster than small arrays.
"""

import math

import numpy as np

from .atmosphere import make_atmosphere

N_STATE = 8
N_ROWS = 6 * N_STATE       # the filled part of the Jacobian: the parameters are constant


def jacobian(model, x, exo):
    """Derivative and full 8x8 Jacobian of ``model`` at ``x``."""
    J = np.zeros((N_STATE, N_STATE))
    f = model.rhs(x, exo, J.reshape(-1))
    return f, J


class KelseyModel:
    """Eqs. 2-7: aerodynamics through qbar = rho(h) V^2 / 2 with rho from an assumed atmosphere."""

    name = "kelsey"
    form = "paper"
    n_state = N_STATE
    n_meas = 6
    state_names = ("u", "v", "w", "p", "q", "r", "cl", "cm_alpha")
    exo_name = "altitude"
    exo_smooth = (float, float)        # the altitude is smooth as it is

    def __init__(self, vehicle, cx, cn_alpha, cm_q, atmosphere="kelsey"):
        self.atmosphere = make_atmosphere(atmosphere)
        self.s_m = vehicle.reference_area / vehicle.mass
        self.sd_ix = vehicle.reference_area * vehicle.diameter / vehicle.ixx
        self.sd_i = vehicle.reference_area * vehicle.diameter / vehicle.iyy
        self.k = 1.0 - vehicle.ixx / vehicle.iyy
        self.half_d = 0.5 * vehicle.diameter
        self.cx, self.cn_alpha, self.cm_q = cx, cn_alpha, cm_q
        # Estimated parameters are the coefficients themselves.
        self.parameter_scale = 1.0

    def rhs(self, x, altitude, jac):
        u, v, w, p, q, r, cl, cma = x
        rho = self.atmosphere.density(altitude)
        v2 = u * u + v * v + w * w
        speed = math.sqrt(v2)
        inv_v = 1.0 / speed
        inv_v3 = inv_v / v2
        qbar = 0.5 * rho * v2
        uw = u * u + w * w
        uv = u * u + v * v
        alpha = math.atan(w / u)
        beta = math.atan(v / u)
        a_u, a_w = -w / uw, u / uw            # d alpha / du, dw
        b_u, b_v = -v / uv, u / uv            # d beta / du, dv
        qr_u, qr_v, qr_w = rho * u, rho * v, rho * w   # d qbar / du, dv, dw
        cxa = self.cx * self.s_m
        cna = self.cn_alpha * self.s_m
        b = self.sd_i
        k = self.k
        dq_ = self.cm_q * self.half_d
        m4 = cma * alpha + dq_ * q * inv_v
        m5 = -cma * beta + dq_ * r * inv_v
        f = [cxa * qbar - w * q + v * r,
             -cna * beta * qbar - u * r + p * w,
             -cna * alpha * qbar - v * p + q * u,
             cl * qbar * self.sd_ix,
             b * qbar * m4 + k * p * r,
             b * qbar * m5 - k * p * q,
             0.0, 0.0]
        c = cl * self.sd_ix
        # Rows: d f_i / d(u v w p q r c1 c2).
        jac[:N_ROWS] = (
            # d f0
            cxa * qr_u, cxa * qr_v + r, cxa * qr_w - q, 0.0, -w, v, 0.0, 0.0,
            # d f1
            -cna * (b_u * qbar + beta * qr_u) - r, -cna * (b_v * qbar + beta * qr_v),
            -cna * beta * qr_w + p, w, 0.0, -u, 0.0, 0.0,
            # d f2
            -cna * (a_u * qbar + alpha * qr_u) + q, -cna * alpha * qr_v - p,
            -cna * (a_w * qbar + alpha * qr_w), -v, u, 0.0, 0.0, 0.0,
            # d f3
            c * qr_u, c * qr_v, c * qr_w, 0.0, 0.0, 0.0, qbar * self.sd_ix, 0.0,
            # d f4
            b * (qr_u * m4 + qbar * (cma * a_u - dq_ * q * u * inv_v3)),
            b * (qr_v * m4 - qbar * dq_ * q * v * inv_v3),
            b * (qr_w * m4 + qbar * (cma * a_w - dq_ * q * w * inv_v3)), k * r,
            b * qbar * dq_ * inv_v, k * p, 0.0, b * qbar * alpha,
            # d f5
            b * (qr_u * m5 + qbar * (-cma * b_u - dq_ * r * u * inv_v3)),
            b * (qr_v * m5 + qbar * (-cma * b_v - dq_ * r * v * inv_v3)),
            b * (qr_w * m5 - qbar * dq_ * r * w * inv_v3), -k * q, -k * p, b * qbar * dq_ * inv_v,
            0.0, -b * qbar * beta,
        )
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
    form = "paper"
    n_state = N_STATE
    n_meas = 6
    state_names = ("u", "v", "w", "p", "q", "r", "cl_ratio", "cm_alpha_ratio")
    exo_name = "lateral_acceleration"
    # A^2 = a_y^2 + a_z^2 is smooth where A is not (see ekf.interpolator).
    exo_smooth = (lambda a: a * a, lambda y: math.sqrt(y) if y > 0.0 else 0.0)

    def __init__(self, vehicle, cx, cn_alpha, cm_q, eta_floor):
        self.e = vehicle.mass * vehicle.diameter / vehicle.ixx
        self.j = vehicle.mass * vehicle.diameter / vehicle.iyy
        self.k = 1.0 - vehicle.ixx / vehicle.iyy
        self.half_d = 0.5 * vehicle.diameter
        self.cx_bar = cx / cn_alpha
        self.cmq_bar = cm_q / cn_alpha
        self.eps2 = eta_floor * eta_floor
        # Estimated ratio times this is the coefficient (Eq. 14).
        self.parameter_scale = cn_alpha

    def rhs(self, x, lateral_acceleration, jac):
        u, v, w, p, q, r, clb, cmab = x
        A = lateral_acceleration
        inv_u = 1.0 / u
        lat = math.sqrt(v * v + w * w)
        eta = lat * inv_u
        den = 1.0 / (eta * eta + self.eps2)
        G = A * eta * den
        dG = A * (self.eps2 - eta * eta) * den * den      # dG / d eta
        if lat > 0.0:
            e_v, e_w = v * inv_u / lat, w * inv_u / lat
        else:
            e_v = e_w = 0.0
        G_u, G_v, G_w = -dG * eta * inv_u, dG * e_v, dG * e_w
        alpha, beta = w * inv_u, v * inv_u
        a_u, b_u = -alpha * inv_u, -beta * inv_u          # d alpha/du, d beta/du
        v2 = u * u + v * v + w * w
        inv_v = 1.0 / math.sqrt(v2)
        inv_v3 = inv_v / v2
        cxb = self.cx_bar
        j, k = self.j, self.k
        dq_ = self.cmq_bar * self.half_d
        m4 = cmab * alpha + dq_ * q * inv_v
        m5 = -cmab * beta + dq_ * r * inv_v
        f = [cxb * G - w * q + v * r,
             -beta * G - u * r + p * w,
             -alpha * G - v * p + q * u,
             clb * self.e * G,
             j * G * m4 + k * p * r,
             j * G * m5 - k * p * q,
             0.0, 0.0]
        c = clb * self.e
        # Rows: d f_i / d(u v w p q r c1 c2).
        jac[:N_ROWS] = (
            # d f0
            cxb * G_u, cxb * G_v + r, cxb * G_w - q, 0.0, -w, v, 0.0, 0.0,
            # d f1
            -(b_u * G + beta * G_u) - r, -(inv_u * G + beta * G_v), -beta * G_w + p, w, 0.0, -u,
            0.0, 0.0,
            # d f2
            -(a_u * G + alpha * G_u) + q, -alpha * G_v - p, -(inv_u * G + alpha * G_w), -v, u, 0.0,
            0.0, 0.0,
            # d f3
            c * G_u, c * G_v, c * G_w, 0.0, 0.0, 0.0, self.e * G, 0.0,
            # d f4
            j * (G_u * m4 + G * (cmab * a_u - dq_ * q * u * inv_v3)),
            j * (G_v * m4 - G * dq_ * q * v * inv_v3),
            j * (G_w * m4 + G * (cmab * inv_u - dq_ * q * w * inv_v3)), k * r, j * G * dq_ * inv_v,
            k * p, 0.0, j * G * alpha,
            # d f5
            j * (G_u * m5 + G * (-cmab * b_u - dq_ * r * u * inv_v3)),
            j * (G_v * m5 + G * (-cmab * inv_u - dq_ * r * v * inv_v3)),
            j * (G_w * m5 - G * dq_ * r * w * inv_v3), -k * q, -k * p, j * G * dq_ * inv_v, 0.0,
            -j * G * beta,
        )
        return f


def make_model(cfg):
    """The identification model an :class:`EstimatorConfig` asks for."""
    known = dict(vehicle=cfg.vehicle, cx=cfg.cx, cn_alpha=cfg.cn_alpha, cm_q=cfg.cm_q)
    if cfg.model == "kelsey":
        return KelseyModel(atmosphere=cfg.atmosphere, **known)
    if cfg.model == "ratio":
        return RatioModel(eta_floor=cfg.eta_floor, **known)
    raise ValueError(f"unknown model {cfg.model!r}; known: ratio, kelsey")
