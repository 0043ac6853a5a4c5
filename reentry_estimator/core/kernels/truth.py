"""The truth flight of core/truth.py compiled: the 12-state rigid-body rhs and the RK4 grid march.

It restates ``TruthDynamics`` and ``fly`` operation for operation; a flight the compiled march
cannot finish (a state that is no longer finite, an altitude outside the atmosphere) is flown
again by the reference, which raises its own error.
"""

import math

import numpy as np
from numba import njit

from .models import ATMOSPHERE_CODES, density

# The parameter vector of one case.
(T_ATM, T_S_M, T_SD_IX, T_SD_I, T_K, T_HALF_D, T_G, T_CX, T_CN_ALPHA, T_CL, T_CM_ALPHA, T_CM_Q) = range(12)


def pack(dynamics):
    """The parameter vector of a :class:`truth.TruthDynamics`."""
    a = dynamics.case.aero
    return np.array([ATMOSPHERE_CODES[dynamics.atmosphere.name], dynamics.s_m, dynamics.sd_ix, dynamics.sd_i,
                     dynamics.k, dynamics.half_d, dynamics.g, a.cx, a.cn_alpha, a.cl, a.cm_alpha, a.cm_q])


@njit("float64(float64[::1], float64[::1], float64[::1])", cache=True)
def air(prm, x, a):
    """TruthDynamics.air: the aerodynamic specific force into a; returns qbar (NaN: no atmosphere)."""
    u, v, w = x[0], x[1], x[2]
    speed2 = u * u + v * v + w * w
    qbar = 0.5 * density(int(prm[T_ATM]), -x[11]) * speed2
    alpha = math.atan(w / u)
    beta = math.atan(v / u)
    f = qbar * prm[T_S_M]
    a[0] = prm[T_CX] * f
    a[1] = -prm[T_CN_ALPHA] * beta * f
    a[2] = -prm[T_CN_ALPHA] * alpha * f
    return qbar


@njit("void(float64[::1], float64[::1], float64[::1], float64[::1])", cache=True)
def dynamics(prm, x, dx, a):
    """TruthDynamics.__call__ into dx (a: scratch for the specific force)."""
    u, v, w, p, q, r, phi, theta, psi = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8]
    qbar = air(prm, x, a)
    ax, ay, az = a[0], a[1], a[2]
    alpha = math.atan(w / u)
    beta = math.atan(v / u)
    inv_v = 1.0 / math.sqrt(u * u + v * v + w * w)
    sphi, cphi = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(theta), math.cos(theta)
    spsi, cpsi = math.sin(psi), math.cos(psi)
    g = prm[T_G]
    sd_i, half_d, k, cm_q, cm_alpha = prm[T_SD_I], prm[T_HALF_D], prm[T_K], prm[T_CM_Q], prm[T_CM_ALPHA]
    dx[0] = ax - g * sth - w * q + v * r
    dx[1] = ay + g * sphi * cth - u * r + p * w
    dx[2] = az + g * cphi * cth - v * p + q * u
    dx[3] = prm[T_CL] * qbar * prm[T_SD_IX]
    dx[4] = qbar * sd_i * (cm_alpha * alpha + cm_q * q * half_d * inv_v) + k * p * r
    dx[5] = qbar * sd_i * (-cm_alpha * beta + cm_q * r * half_d * inv_v) - k * p * q
    dx[6] = p + (q * sphi + r * cphi) * math.tan(theta)
    dx[7] = q * cphi - r * sphi
    dx[8] = (q * sphi + r * cphi) / cth
    dx[9] = (u * cth * cpsi + v * (sphi * sth * cpsi - cphi * spsi)
             + w * (cphi * sth * cpsi + sphi * spsi))
    dx[10] = (u * cth * spsi + v * (sphi * sth * spsi + cphi * cpsi)
              + w * (cphi * sth * spsi - sphi * cpsi))
    dx[11] = -u * sth + v * sphi * cth + w * cphi * cth


@njit("void(float64[::1], float64[::1], float64, float64[::1], float64[:, ::1])", cache=True)
def rk4_step(prm, x, h, out, work):
    """truth.rk4_step into out (work: 6 x 12 scratch)."""
    k1, k2, k3, k4, xt, a = work[0], work[1], work[2], work[3], work[4], work[5]
    dynamics(prm, x, k1, a)
    for i in range(12):
        xt[i] = x[i] + 0.5 * h * k1[i]
    dynamics(prm, xt, k2, a)
    for i in range(12):
        xt[i] = x[i] + 0.5 * h * k2[i]
    dynamics(prm, xt, k3, a)
    for i in range(12):
        xt[i] = x[i] + h * k3[i]
    dynamics(prm, xt, k4, a)
    for i in range(12):
        out[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit("boolean(float64[::1], float64[::1], float64[::1], float64, float64[:, ::1], float64[:, ::1])", cache=True)
def fly(prm, x0, times, h, truth, sforce):
    """truth.fly's march: the state at every sample time into truth, its specific force into
    sforce. False at the first sample that is not finite (the reference then raises)."""
    x = x0.copy()
    nxt = np.empty(12)
    xs = np.empty(12)
    work = np.empty((6, 12))
    grid_i = 0
    for k in range(times.size):
        tk = times[k]
        while (grid_i + 1) * h <= tk + 1e-9 * h:
            rk4_step(prm, x, h, nxt, work)
            x[:] = nxt
            grid_i += 1
        grid_t = grid_i * h
        if tk - grid_t <= 1e-9 * h:
            xs[:] = x
        else:
            rk4_step(prm, x, tk - grid_t, xs, work)
        for i in range(12):
            if not math.isfinite(xs[i]):
                return False
        truth[k] = xs
        if math.isnan(air(prm, xs, sforce[k])):
            return False
    return True
