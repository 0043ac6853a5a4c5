"""The EKF step of core/ekf.py compiled: RK4 with its exact tangent, P- = Phi P Phi^T + Q dt, the
Joseph update, NIS, gate and held gain rows, in one kernel call per sample.

:class:`CompiledEKF` is a :class:`ContinuousDiscreteEKF` (same construction, checks, attributes
and errors) whose ``step`` and ``update`` run :func:`step` instead of the Python arithmetic.
Each filter owns a float64 buffer and an int64 layout beside it (:func:`layout`): the layout
holds its constants and where each part of the buffer starts; the buffer its parameters, R and
Q (the filter's own R and Q are views of them), x and P loaded from the filter's attributes,
the last record (x+, eps, x-, nu, its whitening w, Phi, P-) and the kernels' scratch, so a
call passes the two arrays, z, the interpolation anchors and the sample's scalars, and returns a
status, boxing no arrays out. :func:`step` is :func:`predict`, :func:`innovate` and :func:`update` in turn. The
record's fields are copied out only when read (the smoother reads them, the node does not).
:func:`steps` (``CompiledEKF.steps``) runs :func:`step` over many samples in one call: each call
into numba from Python has a fixed overhead, which a batch pays once.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from numba import njit

from ..ekf import DIVISION, NOT_FINITE, NOT_POSITIVE_DEFINITE, ContinuousDiscreteEKF, FilterError, Jump
from .models import N_PARAMS, P_N, PAPER_RATIO, measure, noise_scale, pack, rhs

OK, JUMPED, NOT_PD, OUTSIDE_MODEL, NON_FINITE = range(5)
Anchors = tuple[float, float, float, float]  # the interpolation's (tp, tc, vp, vc)
FAILED = {NOT_PD: NOT_POSITIVE_DEFINITE, NON_FINITE: NOT_FINITE}  # status: what the FilterError says


@njit("void(float64[:, ::1], float64[:, ::1], float64[:, ::1])", cache=True)
def matmul(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> None:
    """C = A B, skipping the zeros of A (the Jacobians and H are mostly zeros)."""
    C[:, :] = 0.0
    for i in range(A.shape[0]):
        for k in range(A.shape[1]):
            a = A[i, k]
            if a != 0.0:
                for j in range(B.shape[1]):
                    C[i, j] += a * B[k, j]


@njit("void(float64[:, ::1], float64[:, ::1], float64[:, ::1])", cache=True)
def matmul_bt(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> None:
    """C = A B^T, skipping the zeros of B (H); row updates, not dot products, so nothing waits
    on the sum before it."""
    C[:, :] = 0.0
    for r in range(B.shape[0]):
        for j in range(B.shape[1]):
            b = B[r, j]
            if b != 0.0:
                for i in range(A.shape[0]):
                    C[i, r] += A[i, j] * b


@njit("boolean(float64[:, ::1])", cache=True)
def cholesky(S: np.ndarray) -> bool:
    """S = L L^T in place (lower triangle); False unless S is positive definite."""
    m = S.shape[0]
    for j in range(m):
        d = S[j, j]
        for k in range(j):
            d -= S[j, k] * S[j, k]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        S[j, j] = d
        for i in range(j + 1, m):
            s = S[i, j]
            for k in range(j):
                s -= S[i, k] * S[j, k]
            S[i, j] = s / d
    return True


@njit("void(float64[:, ::1], float64[:, ::1])", cache=True)
def cho_solve(L: np.ndarray, B: np.ndarray) -> None:
    """B = (L L^T)^-1 B in place, every column at once (one division per row, products elsewhere)."""
    m, k = B.shape
    for i in range(m):
        for j in range(i):
            a = L[i, j]
            for c in range(k):
                B[i, c] -= a * B[j, c]
        d = 1.0 / L[i, i]
        for c in range(k):
            B[i, c] *= d
    for i in range(m - 1, -1, -1):
        for j in range(i + 1, m):
            a = L[j, i]
            for c in range(k):
                B[i, c] -= a * B[j, c]
        d = 1.0 / L[i, i]
        for c in range(k):
            B[i, c] *= d


@njit("float64(float64, boolean)", cache=True)
def smoothed(v: float, square: bool) -> float:
    return v * v if square else v


@njit("float64(float64, float64, float64, float64, float64, float64, float64, float64, float64, boolean)", cache=True)
def input_at(
    s: float, t0: float, t1: float, t2: float, c0: float, c1: float, c2: float, y0: float, y1: float, square: bool
) -> float:
    """ekf.interpolator's value at fraction s: the parabola (c0, c1, c2) through (t0, t1, t2), or,
    with t0 NaN, the line from y0 to y1; then the inverse of the smoothing map."""
    if math.isnan(t0):
        y = y0 + s * (y1 - y0)
    else:
        t = t1 + s * (t2 - t1)
        y = c0 * (t - t1) * (t - t2) + c1 * (t - t0) * (t - t2) + c2 * (t - t0) * (t - t1)
    if square:
        return math.sqrt(y) if y > 0.0 else 0.0
    return y


@njit("float64[:, ::1](float64[::1], int64, int64, int64)", cache=True)
def scratch(ws: np.ndarray, start: int, rows: int, cols: int) -> np.ndarray:
    """A rows x cols matrix of the workspace from ``start`` (no allocation per step)."""
    return ws[start : start + rows * cols].reshape((rows, cols))


# A filter's layout: an int64 array beside its float64 buffer. Its constants (model code, RK4
# substeps, n, the m of R, the m_max of a record) and where each part starts in the buffer: the
# model's parameters, R (m x m), Q (n densities), and the published record's fields, the draft
# record being the same fields DRAFT further on.
(L_CODE, L_NSUB, L_N, L_M, L_MMAX, L_PRM, L_R, L_Q, L_X, L_EPS, L_XP, L_NU, L_W, L_PHI, L_PPRED, L_P, L_DRAFT, L_WS) = (
    range(18)
)
LAYOUT = 18
LAST_NIS = 0  # buf[LAST_NIS]: the NIS of the last update innovated
PARAMETERS = 1  # where the model's parameters start, after it


@njit("int64(int64, int64)", cache=True)
def record_size(n: int, m_max: int) -> int:
    """x+ | eps | x- | nu (m_max) | w (m_max) | Phi | P- | P+."""
    return 3 * n + 2 * m_max + 3 * n * n


def layout(code: int, prm: np.ndarray, nsub: int, n: int, m: int, m_max: int) -> tuple[np.ndarray, np.ndarray]:
    """(layout, buffer) of a filter for :func:`step`: the parameters written, the rest to be loaded.

    After the last NIS and the parameters: R, Q, the published record (what the last successful
    step left), the draft record a step writes into (published only if the step succeeds, so a
    rejected sample leaves the filter untouched), and the workspace the kernels carve their
    temporaries from.
    """
    size = record_size(n, m_max)
    lay = np.zeros(LAYOUT, dtype=np.int64)
    lay[L_CODE], lay[L_NSUB], lay[L_N], lay[L_M], lay[L_MMAX] = code, nsub, n, m, m_max
    at = PARAMETERS
    for field, length in ((L_PRM, N_PARAMS), (L_R, m * m), (L_Q, n)):
        lay[field] = at
        at += length
    for field, length in (
        (L_X, n),
        (L_EPS, n),
        (L_XP, n),
        (L_NU, m_max),
        (L_W, m_max),
        (L_PHI, n * n),
        (L_PPRED, n * n),
        (L_P, n * n),
    ):
        lay[field] = at
        at += length
    lay[L_DRAFT] = size
    lay[L_WS] = at + size
    buf = np.zeros(lay[L_WS] + 8 * (n + m_max) ** 2)
    buf[lay[L_PRM] : lay[L_PRM] + N_PARAMS] = prm
    return lay, buf


@njit("float64[::1](int64[::1], float64[::1], int64, int64, boolean)", cache=True)
def vector(lay: np.ndarray, buf: np.ndarray, field: int, size: int, draft: bool) -> np.ndarray:
    """The ``size`` values of the buffer's ``field`` (of the draft record if ``draft``)."""
    start = lay[field] + (lay[L_DRAFT] if draft else 0)
    return buf[start : start + size]


@njit("float64[:, ::1](int64[::1], float64[::1], int64, boolean)", cache=True)
def matrix(lay: np.ndarray, buf: np.ndarray, field: int, draft: bool) -> np.ndarray:
    """The buffer's n x n ``field`` (of the draft record if ``draft``)."""
    n = lay[L_N]
    return vector(lay, buf, field, n * n, draft).reshape((n, n))


@njit("UniTuple(int64, 4)(int64, int64)", cache=True)
def shared(n: int, m: int) -> tuple[int, int, int, int]:
    """Where the workspace keeps what :func:`innovate` leaves for :func:`update` (the m rows'
    variances, H, K^T), and where each one's own temporaries start."""
    H = m
    kt = H + m * n
    return 0, H, kt, kt + m * n


@njit(
    "int64(int64, float64[::1], int64, float64[::1], float64, float64, float64, float64, float64, float64,"
    " int64, float64[::1], float64[:, ::1], float64[::1])",
    cache=True,
)
def propagate(
    code: int,
    prm: np.ndarray,
    nsub: int,
    x: np.ndarray,
    tp: float,
    tc: float,
    vp: float,
    vc: float,
    t1: float,
    exo1: float,
    nanch: int,
    x_out: np.ndarray,
    phi: np.ndarray,
    ws: np.ndarray,
) -> int:
    """ContinuousDiscreteEKF.propagate: x at t1 into x_out, its transition matrix into phi."""
    n = int(prm[P_N])
    square = code == PAPER_RATIO
    h = (t1 - tc) / nsub
    if nanch == 2:
        y0, y1, y2 = smoothed(vp, square), smoothed(vc, square), smoothed(exo1, square)
        t0 = tp
        c0 = y0 / ((t0 - tc) * (t0 - t1))
        c1 = y1 / ((tc - t0) * (tc - t1))
        c2 = y2 / ((t1 - t0) * (t1 - tc))
    else:
        t0 = math.nan
        y0, y1 = smoothed(vc, square), smoothed(exo1, square)
        c0 = c1 = c2 = 0.0
    vectors = scratch(ws, 0, 5, n)
    k1, k2, k3, k4, xt = vectors[0], vectors[1], vectors[2], vectors[3], vectors[4]
    nn = n * n
    J1, J2, J3, J4 = (
        scratch(ws, 5 * n, n, n),
        scratch(ws, 5 * n + nn, n, n),
        scratch(ws, 5 * n + 2 * nn, n, n),
        scratch(ws, 5 * n + 3 * nn, n, n),
    )
    D, E, acc, prod = (
        scratch(ws, 5 * n + 4 * nn, n, n),
        scratch(ws, 5 * n + 5 * nn, n, n),
        scratch(ws, 5 * n + 6 * nn, n, n),
        scratch(ws, 5 * n + 7 * nn, n, n),
    )
    j1, j2, j3, j4 = J1.reshape(nn), J2.reshape(nn), J3.reshape(nn), J4.reshape(nn)
    for a in range(n):
        x_out[a] = x[a]
    for i in range(nsub):
        e0 = input_at(i / nsub, t0, tc, t1, c0, c1, c2, y0, y1, square)
        em = input_at((i + 0.5) / nsub, t0, tc, t1, c0, c1, c2, y0, y1, square)
        e1 = input_at((i + 1) / nsub, t0, tc, t1, c0, c1, c2, y0, y1, square)
        ok = rhs(code, prm, x_out, e0, k1, j1)
        for a in range(n):
            xt[a] = x_out[a] + 0.5 * h * k1[a]
        ok &= rhs(code, prm, xt, em, k2, j2)
        for a in range(n):
            xt[a] = x_out[a] + 0.5 * h * k2[a]
        ok &= rhs(code, prm, xt, em, k3, j3)
        for a in range(n):
            xt[a] = x_out[a] + h * k3[a]
        ok &= rhs(code, prm, xt, e1, k4, j4)
        if not ok:
            return OUTSIDE_MODEL
        for a in range(n):
            x_out[a] = x_out[a] + h / 6.0 * (k1[a] + 2.0 * k2[a] + 2.0 * k3[a] + k4[a])
        # The tangent of this RK4 step, chained through the stages as the reference does.
        matmul(J2, J1, D)
        for a in range(n):
            for b in range(n):
                D[a, b] = D[a, b] * (0.5 * h) + J2[a, b]
                acc[a, b] = D[a, b] + J1[a, b] * 0.5
        matmul(J3, D, E)
        for a in range(n):
            for b in range(n):
                E[a, b] = E[a, b] * (0.5 * h) + J3[a, b]
                acc[a, b] += E[a, b]
        matmul(J4, E, D)
        for a in range(n):
            for b in range(n):
                D[a, b] = D[a, b] * h + J4[a, b]
                acc[a, b] = (acc[a, b] + D[a, b] * 0.5) * (h / 3.0)
            acc[a, a] += 1.0
        if i == 0:
            phi[:, :] = acc
        else:
            matmul(acc, phi, prod)
            phi[:, :] = prod
    return OK


@njit("int64(int64[::1], float64[::1], UniTuple(float64, 4), float64, float64, boolean)", cache=True)
def predict(lay: np.ndarray, buf: np.ndarray, anchors: Anchors, t1: float, exo1: float, propagated: bool) -> int:
    """The prediction into the draft record: x- and Phi (:func:`propagate` from the interpolation
    ``anchors`` (tp, tc, vp, vc: tp NaN where tc is the only sample) to t1, exo1),
    P- = Phi P Phi^T + Q dt (each density times the model's noise scale at x-);
    without ``propagated`` (an update at the filter's own time) x- = x, P- = P and Phi = I.
    Returns OK, or OUTSIDE_MODEL where the model rejects a state on the way."""
    n, code = lay[L_N], lay[L_CODE]
    prm = vector(lay, buf, L_PRM, N_PARAMS, False)
    x, P = vector(lay, buf, L_X, n, False), matrix(lay, buf, L_P, False)
    x_pred, phi = vector(lay, buf, L_XP, n, True), matrix(lay, buf, L_PHI, True)
    P_pred = matrix(lay, buf, L_PPRED, True)
    if not propagated:
        for a in range(n):
            x_pred[a] = x[a]
        P_pred[:, :] = P
        phi[:, :] = 0.0
        for a in range(n):
            phi[a, a] = 1.0
        return OK
    tp, tc, vp, vc = anchors
    ws = buf[lay[L_WS] :]
    if (
        propagate(code, prm, lay[L_NSUB], x, tp, tc, vp, vc, t1, exo1, 1 if math.isnan(tp) else 2, x_pred, phi, ws)
        != OK
    ):
        return OUTSIDE_MODEL
    nn = n * n
    work, P_c = scratch(ws, 0, n, n), scratch(ws, nn, n, n)
    P_c[:, :] = P
    matmul(phi, P_c, work)
    # (Phi P) Phi^T, its upper triangle mirrored: P- is symmetric.
    for a in range(n):
        for b in range(a, n):
            s = 0.0
            for j in range(n):
                s += work[a, j] * phi[b, j]
            P_pred[a, b] = s
            P_pred[b, a] = s
    q = vector(lay, buf, L_Q, n, False)
    has_q = False
    for a in range(n):
        has_q |= q[a] != 0.0
    if has_q:
        for a in range(n):
            P_pred[a, a] += q[a] * noise_scale(code, prm, x_pred, a) * (t1 - tc)
    return OK


@njit("int64(int64[::1], float64[::1], float64[::1], float64, int64, float64, boolean)", cache=True)
def innovate(
    lay: np.ndarray,
    buf: np.ndarray,
    z_in: np.ndarray,
    altitude: float,
    n_att: int,
    var_att: float,
    model_measurement: bool,
) -> int:
    """The innovation of the measurement ``z_in`` (its m rows) at the draft record's x-, P-:
    nu = z - h (into the draft record), S = H P- H^T + R (R's diagonal, then the variance
    ``var_att`` of each attitude angle), and by S's Cholesky factor L (S = L L^T)
    K^T = S^-1 H P-, the NIS nu^T S^-1 nu (into buf[LAST_NIS]) and the whitened innovation
    w = L^-1 nu, N(0, I) for a consistent filter (into the draft record); H, R and K^T stay
    in the workspace for :func:`update`. ``model_measurement``: the model's h and H of u v w
    p q r, a_x a_y a_z and ``n_att`` angles, else h = x-[:m], H = [I 0]. Returns OK, NON_FINITE
    (a value not finite in nu or S), NOT_PD (S not positive definite) or OUTSIDE_MODEL."""
    n, m = lay[L_N], z_in.size
    x_pred, P_pred = vector(lay, buf, L_XP, n, True), matrix(lay, buf, L_PPRED, True)
    nu, mr = vector(lay, buf, L_NU, m, True), lay[L_M]
    R = vector(lay, buf, L_R, mr * mr, False).reshape((mr, mr))
    ws = buf[lay[L_WS] :]
    o_rr, o_H, o_kt, at = shared(n, m)
    rr, H, kt = ws[o_rr : o_rr + m], scratch(ws, o_H, m, n), scratch(ws, o_kt, m, n)
    z, h = ws[at : at + m], ws[at + m : at + 2 * m]
    at += 2 * m
    PHt = scratch(ws, at, n, m)
    at += n * m
    S = scratch(ws, at, m, m)
    at += m * m
    if model_measurement:
        if not measure(lay[L_CODE], vector(lay, buf, L_PRM, N_PARAMS, False), x_pred, altitude, z_in, n_att, z, h, H):
            return OUTSIDE_MODEL
        matmul_bt(P_pred, H, PHt)
        matmul(H, PHt, S)
    else:
        # H = [I 0]: its products are P-'s own entries (what the general ones give, exactly).
        for i in range(m):
            z[i] = z_in[i]
            h[i] = x_pred[i]
        for j in range(n):
            for i in range(m):
                PHt[j, i] = P_pred[j, i]
        for i in range(m):
            for j in range(m):
                S[i, j] = P_pred[i, j]
    for i in range(m):
        rr[i] = R[i, i] if i < mr else var_att
        nu[i] = z[i] - h[i]
    total = 0.0  # the reference's check: sum(S) + sum(nu) finite
    for i in range(m):
        S[i, i] += rr[i]
        total += nu[i]
        for j in range(m):
            total += S[i, j]
    if not math.isfinite(total):
        return NON_FINITE
    if not cholesky(S):
        return NOT_PD
    # [K^T | S^-1 nu] = S^-1 [H P- | nu], then nis = nu^T S^-1 nu.
    B = scratch(ws, at, m, n + 1)
    for i in range(m):
        for j in range(n):
            B[i, j] = PHt[j, i]
        B[i, n] = nu[i]
    cho_solve(S, B)
    kt[:, :] = B[:, :n]
    nis = 0.0
    for i in range(m):
        nis += nu[i] * B[i, n]
    buf[LAST_NIS] = nis
    white = vector(lay, buf, L_W, m, True)
    for i in range(m):
        s = nu[i]
        for j in range(i):
            s -= S[i, j] * white[j]
        white[i] = s / S[i, i]
    return OK


@njit("void(int64[::1], float64[::1], int64, int64, boolean)", cache=True)
def update(lay: np.ndarray, buf: np.ndarray, m: int, hold: int, model_measurement: bool) -> None:
    """The update of the draft record from :func:`innovate`'s m rows: the gain rows of the
    states in the bit mask ``hold`` zeroed, eps = K nu, x+ = x- + eps, and the Joseph form
    P+ = (I - K H) P- (I - K H)^T + K R K^T, symmetrised."""
    n, nn = lay[L_N], lay[L_N] * lay[L_N]
    x_pred, P_pred = vector(lay, buf, L_XP, n, True), matrix(lay, buf, L_PPRED, True)
    nu, eps = vector(lay, buf, L_NU, m, True), vector(lay, buf, L_EPS, n, True)
    x_new, P_new = vector(lay, buf, L_X, n, True), matrix(lay, buf, L_P, True)
    ws = buf[lay[L_WS] :]
    o_rr, o_H, o_kt, at = shared(n, m)
    rr, H, kt = ws[o_rr : o_rr + m], scratch(ws, o_H, m, n), scratch(ws, o_kt, m, n)
    for j in range(n):
        if (hold >> j) & 1:
            kt[:, j] = 0.0
    eps[:] = 0.0
    for i in range(m):
        for j in range(n):
            eps[j] += kt[i, j] * nu[i]
    for j in range(n):
        x_new[j] = x_pred[j] + eps[j]
    # Joseph form: M = P- - K H P-, P+ = M - M H^T K^T + K R K^T, then symmetrised.
    HP = scratch(ws, at, m, n)
    at += m * n
    if model_measurement:
        matmul(H, P_pred, HP)
    else:
        for i in range(m):
            for j in range(n):
                HP[i, j] = P_pred[i, j]
    KHP, M, MHt_kt, KR_kt = (
        scratch(ws, at, n, n),
        scratch(ws, at + nn, n, n),
        scratch(ws, at + 2 * nn, n, n),
        scratch(ws, at + 3 * nn, n, n),
    )
    at += 4 * nn
    MHt = scratch(ws, at, n, m)
    KHP[:, :] = 0.0
    for i in range(m):
        for a in range(n):
            c = kt[i, a]
            if c != 0.0:
                for b in range(n):
                    KHP[a, b] += c * HP[i, b]
    for a in range(n):
        for b in range(n):
            M[a, b] = P_pred[a, b] - KHP[a, b]
    if model_measurement:
        matmul_bt(M, H, MHt)
    else:
        for a in range(n):
            for i in range(m):
                MHt[a, i] = M[a, i]
    matmul(MHt, kt, MHt_kt)
    KR_kt[:, :] = 0.0
    for i in range(m):
        for a in range(n):
            c = kt[i, a] * rr[i]
            if c != 0.0:
                for b in range(n):
                    KR_kt[a, b] += c * kt[i, b]
    for a in range(n):
        for b in range(n):
            P_new[a, b] = (M[a, b] - MHt_kt[a, b] + KR_kt[a, b] + (M[b, a] - MHt_kt[b, a] + KR_kt[b, a])) * 0.5


@njit(
    "int64(int64[::1], float64[::1], float64[::1], UniTuple(float64, 4), float64, float64, float64, int64, float64,"
    " boolean, int64, float64, boolean)",
    cache=True,
)
def step(
    lay: np.ndarray,
    buf: np.ndarray,
    z_in: np.ndarray,
    anchors: Anchors,
    t1: float,
    exo1: float,
    altitude: float,
    n_att: int,
    var_att: float,
    model_measurement: bool,
    hold: int,
    gate: float,
    propagated: bool,
) -> int:
    """One sample of the filter (``lay``, ``buf``: :func:`layout`): :func:`predict` (if
    ``propagated``) from the anchors' tc to t1, :func:`innovate` with z_in, and :func:`update`
    with its gain rows of the states in the bit mask ``hold`` zeroed; the draft record is then
    published. Returns the status.

    An NIS above ``gate`` stops with status JUMPED (the NIS left in buf[LAST_NIS]), an S not positive
    definite with NOT_PD, a value not finite in the innovation or S with NON_FINITE, a state
    outside the model's domain (the altitude above the atmosphere's ceiling) with OUTSIDE_MODEL;
    all four publish nothing. A division by zero raises ZeroDivisionError (numba's), which also
    publishes nothing.
    """
    status = predict(lay, buf, anchors, t1, exo1, propagated)
    if status != OK:
        return status
    status = innovate(lay, buf, z_in, altitude, n_att, var_att, model_measurement)
    if status != OK:
        return status
    if buf[LAST_NIS] > gate:
        return JUMPED
    update(lay, buf, z_in.size, hold, model_measurement)
    start, size = lay[L_X], record_size(lay[L_N], lay[L_MMAX])
    buf[start : start + size] = buf[start + size : start + 2 * size]
    return OK


@njit("boolean(float64[::1], float64[:, ::1], float64)", cache=True)
def incidence_resolved(x: np.ndarray, P: np.ndarray, threshold: float) -> bool:
    """flight_models.incidence_resolved."""
    v, w = x[1], x[2]
    a, b, d = P[1, 1], P[1, 2], P[2, 2]
    det = a * d - b * b
    if not det > 0.0:
        return False
    return (d * v * v - 2.0 * b * v * w + a * w * w) / det > threshold


@njit(
    "int64(int64[::1], float64[::1], float64[:, ::1], int64[::1], float64[::1], float64[::1], float64[::1],"
    " float64[:, ::1], float64[::1], float64, boolean, float64, int64, UniTuple(float64, 4), float64[:, ::1],"
    " float64[:, :, ::1], float64[:, ::1], float64[::1], float64[:, ::1], boolean[::1], float64[:, ::1],"
    " float64[:, :, ::1], float64[:, :, ::1])",
    cache=True,
)
def steps(
    lay: np.ndarray,
    buf: np.ndarray,
    Z: np.ndarray,
    n_att: np.ndarray,
    T: np.ndarray,
    exo: np.ndarray,
    altitude: np.ndarray,
    V: np.ndarray,
    gate: np.ndarray,
    var_att: float,
    model_measurement: bool,
    threshold: float,
    held: int,
    anchors: Anchors,
    X: np.ndarray,
    PP: np.ndarray,
    EPS: np.ndarray,
    NIS: np.ndarray,
    WHITE: np.ndarray,
    EXCITED: np.ndarray,
    XP: np.ndarray,
    PPRED: np.ndarray,
    PHI: np.ndarray,
) -> int:
    """:func:`step` over samples i = 0, 1, ... in one call, up to the first that does not succeed.

    Sample i: its measurement Z[i, :m] (m = Z's width less the attitude angles it lacks, of
    ``n_att[i]``, each of variance ``var_att``), time T[i], input exo[i], the altitude, the
    variances V[i] that replace R's diagonal (a value not finite or <= 0 keeps the one in use, as
    ContinuousDiscreteEKF._set_variances) and the jump gate. ``held``, a bit mask: those states'
    gain rows are zeroed unless :func:`incidence_resolved` (the flight form's incidence
    coefficients, tested before each step). The interpolation anchors start at ``anchors`` and
    move on with each sample. Each success leaves x+, P+, eps, the NIS, the whitened innovation
    (its m values, the row's others untouched) and whether the state was updated in row i of the
    outputs, and, if they have rows, x-, P- and Phi (the smoother's records) in XP, PPRED, PHI.
    Returns the number of samples stepped.
    """
    n = lay[L_N]
    x, P, eps = vector(lay, buf, L_X, n, False), matrix(lay, buf, L_P, False), vector(lay, buf, L_EPS, n, False)
    x_pred, phi, P_pred = (
        vector(lay, buf, L_XP, n, False),
        matrix(lay, buf, L_PHI, False),
        matrix(lay, buf, L_PPRED, False),
    )
    records = XP.shape[0] > 0
    mr = lay[L_M]
    R = vector(lay, buf, L_R, mr * mr, False).reshape((mr, mr))
    m_full = Z.shape[1]
    for i in range(T.size):
        for j in range(mr):
            v = V[i, j]
            if math.isfinite(v) and v > 0.0:
                R[j, j] = v
        hold = 0
        EXCITED[i] = True
        if held != 0 and not incidence_resolved(x, P, threshold):
            hold = held
            EXCITED[i] = False
        status = step(
            lay,
            buf,
            Z[i, : m_full - 2 + n_att[i]] if model_measurement else Z[i],
            anchors,
            T[i],
            exo[i],
            altitude[i],
            n_att[i],
            var_att,
            model_measurement,
            hold,
            gate[i],
            True,
        )
        if status != OK:
            return i
        anchors = (anchors[1], T[i], anchors[3], exo[i])
        X[i] = x
        PP[i] = P
        EPS[i] = eps
        NIS[i] = buf[LAST_NIS]
        m = m_full - 2 + n_att[i] if model_measurement else m_full
        WHITE[i, :m] = vector(lay, buf, L_W, m, False)
        if records:
            XP[i] = x_pred
            PPRED[i] = P_pred
            PHI[i] = phi
    return T.size


def _mask(states):
    """The kernels' bit mask of state indices."""
    mask = 0
    for i in states:
        mask |= 1 << i
    return mask


class _Record:
    """An attribute read lazily from the published record, as a copy (the next step overwrites
    it): (first index, shape) of the dimensions (n, the record's m, the nu of the last step)."""

    def __init__(self, where):
        self.where = where

    def __set_name__(self, owner, name):
        self.name = name

    def __get__(self, ekf, owner=None):
        if ekf is None:
            return self
        value = ekf._views.get(self.name)
        if value is None:
            start, shape = self.where(ekf.n, ekf._m_max, ekf._m)
            size = math.prod(shape)
            value = ekf._views[self.name] = ekf._rec[start : start + size].reshape(shape).copy()
        return value

    def __set__(self, ekf, value):
        ekf.__dict__.setdefault("_views", {})[self.name] = value


class CompiledEKF(ContinuousDiscreteEKF):
    """The filter of core/ekf.py with its step in one compiled kernel call.

    ``measurement`` must be None (h = x[:m], H = [I 0]) or a flight-grade model's
    :class:`flight_models.Measurement`, which the kernel evaluates itself; for any other
    ``measurement(x)`` use :class:`ContinuousDiscreteEKF`. ``propagate`` stays the reference's.
    What a caller edits between steps, in place or replaced, counts as it does on the reference:
    R and Q are views of the kernel's buffer (an edit in place is the kernel's; an array put in
    their place is copied into it at the next call, and R and Q are the views again); P and the
    interpolation anchors are read from the filter's attributes at every call, and x too unless
    its values are those the buffer holds (a list compared by value, so an unchanged x is not
    written again). The model and ``substeps`` are packed once, at
    construction.
    """

    eps = _Record(lambda n, mm, m: (n, (n,)))
    x_pred = _Record(lambda n, mm, m: (2 * n, (n,)))
    nu = _Record(lambda n, mm, m: (3 * n, (m,)))
    white = _Record(lambda n, mm, m: (3 * n + mm, (m,)))
    phi = _Record(lambda n, mm, m: (3 * n + 2 * mm, (n, n)))
    P_pred = _Record(lambda n, mm, m: (3 * n + 2 * mm + n * n, (n, n)))

    def __init__(self, model, x0, P0, R, t0, exo0, Q=None, substeps=1):
        super().__init__(model, x0, P0, R, t0, exo0, Q=Q, substeps=substeps)
        n, m = self.n, self.m
        self._m = m
        self._m_max = m + 2  # the orientation's two angles
        self._lay, self._buf = lay, buf = layout(*pack(model), self.substeps, n, m, self._m_max)
        self._rec = buf[lay[L_X] : lay[L_X] + record_size(n, self._m_max)]
        self._x_slot = buf[lay[L_X] : lay[L_X] + n]
        self._x_held = None  # the values of x the buffer holds, as a list of its own
        self._P_slot = buf[lay[L_P] : lay[L_P] + n * n].reshape((n, n))
        self._R_slot = buf[lay[L_R] : lay[L_R] + m * m].reshape((m, m))
        self._Q_slot = buf[lay[L_Q] : lay[L_Q] + n]
        self._R_slot[:, :], self._Q_slot[:] = self.R, self.Q
        self.R, self.Q = self._R_slot, self._Q_slot

    def _flight_inputs(self, measurement):
        """(z, attitude angles in it, their variance, the altitude) of a flight-grade Measurement."""
        sample, model = getattr(measurement, "sample", None), self.model
        if sample is None or getattr(measurement, "model", None) is not model:
            raise TypeError(
                "the compiled filter evaluates only its own flight-grade model's Measurement; "
                "use ContinuousDiscreteEKF for another measurement(x)"
            )
        z = np.array(model.measured(sample), dtype=float)
        return z, len(z) - model.n_meas, measurement.sigma_attitude**2, sample.altitude

    def _run(self, t, z, exo, measurement, hold, gate, propagated):
        """The kernel's step (or update alone); False where the model rejects the state."""
        if measurement is None:
            if len(z) != self.m:
                raise ValueError(f"{len(z)} measurements at t = {t!r}, the model predicts {self.m}")
            z_in, n_att, var_att, altitude = np.array(z, dtype=float), 0, 0.0, 0.0
        else:
            z_in, n_att, var_att, altitude = self._flight_inputs(measurement)
        if not propagated:  # an update keeps the last step's prediction
            for k in ("x_pred", "P_pred", "phi"):
                getattr(self, k)
        anchors = self._load()
        try:
            status = step(
                self._lay,
                self._buf,
                z_in,
                anchors,
                t,
                exo,
                altitude,
                n_att,
                var_att,
                measurement is not None,
                _mask(hold),
                math.inf if gate is None else gate,
                propagated,
            )
        except ZeroDivisionError:
            raise FilterError(DIVISION, t) from None
        if status:
            if status == JUMPED:
                raise Jump(t, self._buf.item(LAST_NIS), gate)
            if status in FAILED:
                raise FilterError(FAILED[status], t)
            return False
        views = self._views
        self._views = {} if propagated else {k: views[k] for k in ("x_pred", "P_pred", "phi")}
        self._stepped(len(z_in), self._buf.item(LAST_NIS))
        return True

    def _load(self):
        """Write the filter's x (where its values are not the buffer's) and P into the kernel's
        buffer, and an R or Q put in place of the buffer's own (the variances a sample brought:
        ContinuousDiscreteEKF._set_variances); returns the interpolation anchors as the kernels
        take them (tp, tc, vp, vc; tp NaN where tc is the only sample)."""
        x = self.x
        if type(x) is not list or x != self._x_held:  # an array put there is written every time
            self._x_slot[:] = x
            self._x_held = list(x)
        np.copyto(self._P_slot, self.P)
        if self.R is not self._R_slot:
            np.copyto(self._R_slot, self.R)
            self.R = self._R_slot
        if self.Q is not self._Q_slot:
            np.copyto(self._Q_slot, self.Q)
            self.Q = self._Q_slot
        times, values = self._times, self._values
        if len(times) == 2:
            return times[0], times[1], values[0], values[1]
        return math.nan, times[-1], 0.0, values[-1]

    def _stepped(self, m, nis):
        """The buffer's published record (the last completed step: its m measurements, NIS nis)
        becomes the filter's x and P."""
        self._m = m
        self.x = self._x_slot.tolist()
        self._x_held = list(self.x)
        self.P, self.nis = self._P_slot.copy(), nis

    def steps(
        self,
        t: np.ndarray,
        z: np.ndarray,
        exo: np.ndarray,
        variances: np.ndarray,
        n_att: np.ndarray | None = None,
        altitude: np.ndarray | None = None,
        gate: np.ndarray | None = None,
        var_att: float = 0.0,
        held: Sequence[int] = (),
        threshold: float = 0.0,
        records: bool = False,
    ) -> tuple:
        """Step samples i = 0, 1, ... in one kernel call (:func:`steps`), up to the first that the
        per-sample :meth:`step` must take instead: an input it refuses, or a step the kernel does
        not complete (a jump, an S not positive definite, a state outside the model), which
        :meth:`step` then raises or the caller handles as it would from :meth:`step`.

        Arrays, a row per sample: times t, measurements z (the paper's form: h = x[:m]; with
        ``n_att`` given, a flight-grade model's u v w p q r a_x a_y a_z and n_att[i] angles, the
        row padded to m + 2), inputs exo, ``variances`` (m columns, NaN where a sample gave none),
        and for the flight form the altitude and the jump ``gate``. ``held``: the states held
        wherever the incidence is not resolved at ``threshold``. Returns the count stepped
        and, per sample stepped, x+, P+, eps, the NIS, the whitened innovation (``white``: its row's
        first m values, NaN after them), whether ``held`` was updated and, with
        ``records``, the smoother's (x-, P-, Phi, Q), else None.
        """
        k = len(t)
        prev = np.empty(k)
        prev[:1] = self.t
        prev[1:] = t[:-1]
        good = np.isfinite(z).all(axis=1) & np.isfinite(exo) & np.isfinite(t) & (t > prev)
        flight = n_att is not None
        if n_att is None:  # the paper's form: no angles, and the kernel reads no altitude or gate
            n_att, altitude, gate = np.zeros(k, dtype=np.int64), np.zeros(k), np.full(k, math.inf)
        elif altitude is None or gate is None:
            raise ValueError("the flight form (n_att given) needs the altitude and the jump gate too")
        if not good.all():
            k = int(np.argmin(good))
            t, z, exo, variances = t[:k], z[:k], exo[:k], variances[:k]
            n_att, altitude, gate = n_att[:k], altitude[:k], gate[:k]
        n = self.n
        X, PP, EPS = np.empty((k, n)), np.empty((k, n, n)), np.empty((k, n))
        NIS, excited = np.full(k, math.nan), np.empty(k, dtype=np.bool_)
        WHITE = np.full((k, z.shape[1]), math.nan)
        r = k if records else 0
        XP, PPRED, PHI = np.empty((r, n)), np.empty((r, n, n)), np.empty((r, n, n))
        if k == 0:
            return 0, X, PP, EPS, NIS, WHITE, excited, (XP, PPRED, PHI, np.empty((0, n, n))) if records else None
        times, values = self._times, self._values
        anchors = self._load()
        try:
            done = steps(
                self._lay,
                self._buf,
                z,
                n_att,
                t,
                exo,
                altitude,
                variances,
                gate,
                var_att,
                flight,
                threshold,
                _mask(held),
                anchors,
                X,
                PP,
                EPS,
                NIS,
                WHITE,
                excited,
                XP,
                PPRED,
                PHI,
            )
        except ZeroDivisionError:
            # Raised inside sample i's step, which published nothing: the ones before it stepped
            # (each left its finite NIS), and step() raises the FilterError for sample i.
            done = int(np.argmax(np.isnan(NIS)))
        if done:
            last = done - 1
            self._views = {}
            self._stepped(self.m + int(n_att[last]), float(NIS[last]))
            self._q_dt, self._q_restart = float(t[last] - prev[last]), None
            self.t = float(t[last])
            self._times = [float(t[last - 1]) if done > 1 else times[-1], self.t]
            self._values = [float(exo[last - 1]) if done > 1 else values[-1], float(exo[last])]
            self.k += done
        if records:
            noise = np.zeros((done, n, n))
            noise[:, range(n), range(n)] = self.noise(XP[:done], (t[:done] - prev[:done])[:, None])
        return (
            done,
            X[:done],
            PP[:done],
            EPS[:done],
            NIS[:done],
            WHITE[:done],
            excited[:done],
            (XP[:done], PPRED[:done], PHI[:done], noise) if records else None,
        )

    def update(
        self,
        z: Sequence[float] | None,
        measurement: Callable | None = None,
        hold: Sequence[int] = (),
        variances: Sequence[float] | None = None,
        rows: Sequence[int] | None = None,
    ) -> None:
        if rows is not None:  # a start's partial update, once a flight: the reference's
            return super().update(z, measurement, hold, variances, rows)
        self._accept(self.t, z, None, variances)
        if not self._run(self.t, z, self._values[-1], measurement, hold, None, False):
            super().update(z, measurement, hold)  # the reference raises what the model rejects

    def step(
        self,
        t: float,
        z: Sequence[float] | None,
        exo: float,
        variances: Sequence[float] | None = None,
        measurement: Callable | None = None,
        hold: Sequence[int] = (),
        gate: float | None = None,
    ) -> None:
        self._accept_sample(t, z, exo, variances)
        if not self._run(t, z, exo, measurement, hold, gate, True):
            # The reference raises what the model rejects (an altitude above the atmosphere's ceiling).
            return super().step(t, z, exo, measurement=measurement, hold=hold, gate=gate)
        self._q_dt, self._q_restart = t - self.t, None
        self._advance(t, exo)
