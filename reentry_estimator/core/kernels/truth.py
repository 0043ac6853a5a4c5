"""The truth flight of core/truth.py compiled: the 12-state rigid-body rhs and the RK4 grid march.

It restates ``TruthDynamics`` and ``fly`` operation for operation; a flight the compiled march
cannot finish (a state that is no longer finite, an altitude outside the atmosphere) is flown
again by the reference, which raises its own error. Each kernel takes the Mach parameters
(``mprm``) and the random walks at the grid points (``walk``, ``TruthDynamics.walk``) each as
an array or as None, and is compiled for all four: with None (every slope, every density 0)
numba drops that code at compile time, so such a flight runs the march that Eq. 2 alone would.
Time enters through the walks alone, as in the reference: (i, s) is t = (i + s) h.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from .models import ATMOSPHERE_CODES, density, us1976_sonic_speed

if TYPE_CHECKING:
    from ..truth import TruthDynamics

# The parameter vector of one case (T_C: WALK_COEFFICIENTS at M0, the first five those of the
# Mach slopes) and the Mach parameters.
(T_ATM, T_S_M, T_SD_IX, T_SD_I, T_K, T_HALF_D, T_G, T_C) = range(8)
M_MACH0, M_SLOPE = 0, 1  # M0, then the slopes in MACH_COEFFICIENTS order


def variants(signature: str) -> list[str]:
    """An explicit signature with the Mach parameters ``{mprm}`` and the walks ``{walk}`` each as
    None and as an array."""
    kinds = ("none", "float64[::1]"), ("none", "float64[:, ::1]")
    return [signature.format(mprm=m, walk=w) for m in kinds[0] for w in kinds[1]]


def pack(dynamics: TruthDynamics) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(parameter vector, Mach parameters or None, walks or None) of a :class:`truth.TruthDynamics`."""
    d = dynamics
    prm = np.array([ATMOSPHERE_CODES[d.atmosphere.name], d.s_m, d.sd_ix, d.sd_i, d.k, d.half_d, d.g, *d.coefficients0])
    walk = None if d.walk is None else np.ascontiguousarray(d.walk)
    return prm, None if d.mach0 is None else np.array([d.mach0, *d.slopes]), walk


@njit("float64(float64[::1])", cache=True)
def mach(x):
    """TruthDynamics.mach (NaN: the altitude is not finite)."""
    u, v, w = x[0], x[1], x[2]
    return math.sqrt(u * u + v * v + w * w) / us1976_sonic_speed(-x[11])


@njit(variants("UniTuple(float64, 7)(float64[::1], {mprm}, {walk}, int64, float64, float64[::1])"), cache=True)
def coefficients(prm, mprm, walk, i, s, x):
    """TruthDynamics.coefficients."""
    cx, cn_alpha, cm_alpha, cm_q, cl = prm[T_C], prm[T_C + 1], prm[T_C + 2], prm[T_C + 3], prm[T_C + 4]
    cm_0, cm_alpha3 = prm[T_C + 5], prm[T_C + 6]
    if mprm is not None:
        dm = mach(x) - mprm[M_MACH0]
        cx = cx + mprm[M_SLOPE] * dm
        cn_alpha = cn_alpha + mprm[M_SLOPE + 1] * dm
        cm_alpha = cm_alpha + mprm[M_SLOPE + 2] * dm
        cm_q = cm_q + mprm[M_SLOPE + 3] * dm
        cl = cl + mprm[M_SLOPE + 4] * dm
    if walk is not None:
        r = 1.0 - s
        cx = cx + (r * walk[i, 0] + s * walk[i + 1, 0])
        cn_alpha = cn_alpha + (r * walk[i, 1] + s * walk[i + 1, 1])
        cm_alpha = cm_alpha + (r * walk[i, 2] + s * walk[i + 1, 2])
        cm_q = cm_q + (r * walk[i, 3] + s * walk[i + 1, 3])
        cl = cl + (r * walk[i, 4] + s * walk[i + 1, 4])
        cm_0 = cm_0 + (r * walk[i, 5] + s * walk[i + 1, 5])
        cm_alpha3 = cm_alpha3 + (r * walk[i, 6] + s * walk[i + 1, 6])
    return cx, cn_alpha, cm_alpha, cm_q, cl, cm_0, cm_alpha3


@njit(
    variants("UniTuple(float64, 10)(float64[::1], {mprm}, {walk}, int64, float64, float64[::1], float64[::1])"),
    cache=True,
)
def air(prm, mprm, walk, i, s, x, a):
    """TruthDynamics.air: the aerodynamic specific force into a; returns qbar (NaN: no atmosphere),
    alpha, beta and the coefficients."""
    u, v, w = x[0], x[1], x[2]
    speed2 = u * u + v * v + w * w
    qbar = 0.5 * density(int(prm[T_ATM]), -x[11]) * speed2
    alpha = math.atan(w / u)
    beta = math.atan(v / u)
    cx, cn_alpha, cm_alpha, cm_q, cl, cm_0, cm_alpha3 = coefficients(prm, mprm, walk, i, s, x)
    f = qbar * prm[T_S_M]
    a[0] = cx * f
    a[1] = -cn_alpha * beta * f
    a[2] = -cn_alpha * alpha * f
    return qbar, alpha, beta, cx, cn_alpha, cm_alpha, cm_q, cl, cm_0, cm_alpha3


@njit(
    variants("void(float64[::1], {mprm}, {walk}, int64, float64, float64[::1], float64[::1], float64[::1])"),
    cache=True,
)
def dynamics(prm, mprm, walk, i, s, x, dx, a):
    """TruthDynamics.__call__ into dx (a: scratch for the specific force)."""
    u, v, w, p, q, r, phi, theta, psi = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8]
    qbar, alpha, beta, _, _, cm_alpha, cm_q, cl, cm_0, cm_alpha3 = air(prm, mprm, walk, i, s, x, a)
    ax, ay, az = a[0], a[1], a[2]
    cm_alpha += cm_alpha3 * (alpha * alpha + beta * beta)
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
    dx[4] = qbar * sd_i * (cm_0 + cm_alpha * alpha + cm_q * q * half_d * inv_v) + k * p * r
    dx[5] = qbar * sd_i * (-cm_alpha * beta + cm_q * r * half_d * inv_v) - k * p * q
    dx[6] = p + (q * sphi + r * cphi) * math.tan(theta)
    dx[7] = q * cphi - r * sphi
    dx[8] = (q * sphi + r * cphi) / cth
    dx[9] = u * cth * cpsi + v * (sphi * sth * cpsi - cphi * spsi) + w * (cphi * sth * cpsi + sphi * spsi)
    dx[10] = u * cth * spsi + v * (sphi * sth * spsi + cphi * cpsi) + w * (cphi * sth * spsi - sphi * cpsi)
    dx[11] = -u * sth + v * sphi * cth + w * cphi * cth


@njit(
    variants(
        "void(float64[::1], {mprm}, {walk}, int64, float64, float64[::1], float64, float64[::1], float64[:, ::1])"
    ),
    cache=True,
)
def rk4_step(prm, mprm, walk, i, s, x, h, out, work):
    """truth.rk4_step into out (work: 6 x 12 scratch)."""
    k1, k2, k3, k4, xt, a = work[0], work[1], work[2], work[3], work[4], work[5]
    dynamics(prm, mprm, walk, i, 0.0, x, k1, a)
    for j in range(12):
        xt[j] = x[j] + 0.5 * h * k1[j]
    dynamics(prm, mprm, walk, i, 0.5 * s, xt, k2, a)
    for j in range(12):
        xt[j] = x[j] + 0.5 * h * k2[j]
    dynamics(prm, mprm, walk, i, 0.5 * s, xt, k3, a)
    for j in range(12):
        xt[j] = x[j] + h * k3[j]
    dynamics(prm, mprm, walk, i, s, xt, k4, a)
    for j in range(12):
        out[j] = x[j] + h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@njit(
    variants(
        "boolean(float64[::1], {mprm}, {walk}, float64[::1], float64[::1], float64, float64[:, ::1], float64[:, ::1])"
    ),
    cache=True,
)
def fly(prm, mprm, walk, x0, times, h, truth, sforce):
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
            rk4_step(prm, mprm, walk, grid_i, 1.0, x, h, nxt, work)
            x[:] = nxt
            grid_i += 1
        partial = tk - grid_i * h
        s = 0.0
        if partial <= 1e-9 * h:
            xs[:] = x
        else:
            s = partial / h
            rk4_step(prm, mprm, walk, grid_i, s, x, partial, xs, work)
        for j in range(12):
            if not math.isfinite(xs[j]):
                return False
        truth[k] = xs
        if math.isnan(air(prm, mprm, walk, grid_i, s, xs, sforce[k])[0]):
            return False
    return True
