"""The truth flight of core/truth.py compiled: the 12-state rigid-body rhs and the RK4 grid march.

It restates ``TruthDynamics`` and ``fly`` operation for operation; a flight the compiled march
cannot finish (a state that is no longer finite, an altitude outside the atmosphere) is flown
again by the reference, which raises its own error. Each kernel takes the Mach parameters
(``mprm``) as an array or as None, and is compiled for both: with None (every slope 0) numba
drops the Mach code at compile time, so such a flight runs the march that Eq. 2 alone would.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from .models import ATMOSPHERE_CODES, density, us1976_sonic_speed

if TYPE_CHECKING:
    from ..truth import TruthDynamics

# The parameter vector of one case (T_C: MACH_COEFFICIENTS at M0) and the Mach parameters.
(T_ATM, T_S_M, T_SD_IX, T_SD_I, T_K, T_HALF_D, T_G, T_CM_0, T_CM_ALPHA3, T_C) = range(10)
M_MACH0, M_SLOPE = 0, 1  # M0, then the slopes in MACH_COEFFICIENTS order


def both(signature: str) -> list[str]:
    """An explicit signature with the Mach parameters ``{mprm}`` as None and as an array."""
    return [signature.format(mprm=kind) for kind in ("none", "float64[::1]")]


def pack(dynamics: TruthDynamics) -> tuple[np.ndarray, np.ndarray | None]:
    """(parameter vector, Mach parameters or None) of a :class:`truth.TruthDynamics`."""
    d = dynamics
    prm = np.array(
        [
            ATMOSPHERE_CODES[d.atmosphere.name],
            d.s_m,
            d.sd_ix,
            d.sd_i,
            d.k,
            d.half_d,
            d.g,
            d.cm_0,
            d.cm_alpha3,
            *d.coefficients0,
        ]
    )
    return prm, None if d.mach0 is None else np.array([d.mach0, *d.slopes])


@njit("float64(float64[::1])", cache=True)
def mach(x):
    """TruthDynamics.mach (NaN: the altitude is not finite)."""
    u, v, w = x[0], x[1], x[2]
    return math.sqrt(u * u + v * v + w * w) / us1976_sonic_speed(-x[11])


@njit(both("UniTuple(float64, 5)(float64[::1], {mprm}, float64[::1])"), cache=True)
def coefficients(prm, mprm, x):
    """TruthDynamics.coefficients."""
    if mprm is None:
        return prm[T_C], prm[T_C + 1], prm[T_C + 2], prm[T_C + 3], prm[T_C + 4]
    dm = mach(x) - mprm[M_MACH0]
    return (
        prm[T_C] + mprm[M_SLOPE] * dm,
        prm[T_C + 1] + mprm[M_SLOPE + 1] * dm,
        prm[T_C + 2] + mprm[M_SLOPE + 2] * dm,
        prm[T_C + 3] + mprm[M_SLOPE + 3] * dm,
        prm[T_C + 4] + mprm[M_SLOPE + 4] * dm,
    )


@njit(both("UniTuple(float64, 8)(float64[::1], {mprm}, float64[::1], float64[::1])"), cache=True)
def air(prm, mprm, x, a):
    """TruthDynamics.air: the aerodynamic specific force into a; returns qbar (NaN: no atmosphere),
    alpha, beta and the coefficients."""
    u, v, w = x[0], x[1], x[2]
    speed2 = u * u + v * v + w * w
    qbar = 0.5 * density(int(prm[T_ATM]), -x[11]) * speed2
    alpha = math.atan(w / u)
    beta = math.atan(v / u)
    cx, cn_alpha, cm_alpha, cm_q, cl = coefficients(prm, mprm, x)
    f = qbar * prm[T_S_M]
    a[0] = cx * f
    a[1] = -cn_alpha * beta * f
    a[2] = -cn_alpha * alpha * f
    return qbar, alpha, beta, cx, cn_alpha, cm_alpha, cm_q, cl


@njit(both("void(float64[::1], {mprm}, float64[::1], float64[::1], float64[::1])"), cache=True)
def dynamics(prm, mprm, x, dx, a):
    """TruthDynamics.__call__ into dx (a: scratch for the specific force)."""
    u, v, w, p, q, r, phi, theta, psi = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8]
    qbar, alpha, beta, _, _, cm_alpha, cm_q, cl = air(prm, mprm, x, a)
    ax, ay, az = a[0], a[1], a[2]
    cm_alpha += prm[T_CM_ALPHA3] * (alpha * alpha + beta * beta)
    inv_v = 1.0 / math.sqrt(u * u + v * v + w * w)
    sphi, cphi = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(theta), math.cos(theta)
    spsi, cpsi = math.sin(psi), math.cos(psi)
    g = prm[T_G]
    sd_i, half_d, k = prm[T_SD_I], prm[T_HALF_D], prm[T_K]
    dx[0] = ax - g * sth - w * q + v * r
    dx[1] = ay + g * sphi * cth - u * r + p * w
    dx[2] = az + g * cphi * cth - v * p + q * u
    dx[3] = cl * qbar * prm[T_SD_IX]
    dx[4] = qbar * sd_i * (prm[T_CM_0] + cm_alpha * alpha + cm_q * q * half_d * inv_v) + k * p * r
    dx[5] = qbar * sd_i * (-cm_alpha * beta + cm_q * r * half_d * inv_v) - k * p * q
    dx[6] = p + (q * sphi + r * cphi) * math.tan(theta)
    dx[7] = q * cphi - r * sphi
    dx[8] = (q * sphi + r * cphi) / cth
    dx[9] = u * cth * cpsi + v * (sphi * sth * cpsi - cphi * spsi) + w * (cphi * sth * cpsi + sphi * spsi)
    dx[10] = u * cth * spsi + v * (sphi * sth * spsi + cphi * cpsi) + w * (cphi * sth * spsi - sphi * cpsi)
    dx[11] = -u * sth + v * sphi * cth + w * cphi * cth


@njit(both("void(float64[::1], {mprm}, float64[::1], float64, float64[::1], float64[:, ::1])"), cache=True)
def rk4_step(prm, mprm, x, h, out, work):
    """truth.rk4_step into out (work: 6 x 12 scratch)."""
    k1, k2, k3, k4, xt, a = work[0], work[1], work[2], work[3], work[4], work[5]
    dynamics(prm, mprm, x, k1, a)
    for i in range(12):
        xt[i] = x[i] + 0.5 * h * k1[i]
    dynamics(prm, mprm, xt, k2, a)
    for i in range(12):
        xt[i] = x[i] + 0.5 * h * k2[i]
    dynamics(prm, mprm, xt, k3, a)
    for i in range(12):
        xt[i] = x[i] + h * k3[i]
    dynamics(prm, mprm, xt, k4, a)
    for i in range(12):
        out[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(
    both("boolean(float64[::1], {mprm}, float64[::1], float64[::1], float64, float64[:, ::1], float64[:, ::1])"),
    cache=True,
)
def fly(prm, mprm, x0, times, h, truth, sforce):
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
            rk4_step(prm, mprm, x, h, nxt, work)
            x[:] = nxt
            grid_i += 1
        grid_t = grid_i * h
        if tk - grid_t <= 1e-9 * h:
            xs[:] = x
        else:
            rk4_step(prm, mprm, x, tk - grid_t, xs, work)
        for i in range(12):
            if not math.isfinite(xs[i]):
                return False
        truth[k] = xs
        if math.isnan(air(prm, mprm, xs, sforce[k])[0]):
            return False
    return True
