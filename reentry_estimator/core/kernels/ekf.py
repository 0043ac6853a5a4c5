"""The EKF step of core/ekf.py compiled: RK4 with its exact tangent, P- = Phi P Phi^T + Q dt, the
Joseph update, NIS, gate and held gain rows, all in one kernel call per sample.

:class:`CompiledEKF` is a :class:`ContinuousDiscreteEKF` (same construction, checks, attributes
and errors) whose ``step`` and ``update`` run :func:`step` instead of the Python arithmetic.
Each filter owns one buffer (:func:`layout`) holding its constants, its x and P, the last
record (x+, eps, x-, nu, Phi, P-) and the kernel's scratch, so a call passes that buffer, z and
scalars and returns a status: boxing arrays in and out cost as much as the compiled work. The
record's fields are copied out only when read (the smoother reads them, the node does not).
:func:`steps` (``CompiledEKF.steps``) runs :func:`step` over many samples in one call, since
calling a kernel from Python costs as much as the paper form's whole step.
"""

import math

import numpy as np
from numba import njit

from ..ekf import DIVISION, NOT_FINITE, NOT_POSITIVE_DEFINITE, ContinuousDiscreteEKF, FilterError, Jump
from .models import N_PARAMS, PAPER_RATIO, P_N, measure, noise_scale, pack, rhs

OK, JUMPED, NOT_PD, OUTSIDE_MODEL, NON_FINITE = range(5)
FAILED = {NOT_PD: NOT_POSITIVE_DEFINITE, NON_FINITE: NOT_FINITE}     # status: what the FilterError says


@njit("void(float64[:, ::1], float64[:, ::1], float64[:, ::1])", cache=True)
def matmul(A, B, C):
    """C = A B, skipping the zeros of A (the Jacobians and H are mostly zeros)."""
    C[:, :] = 0.0
    for i in range(A.shape[0]):
        for k in range(A.shape[1]):
            a = A[i, k]
            if a != 0.0:
                for j in range(B.shape[1]):
                    C[i, j] += a * B[k, j]


@njit("void(float64[:, ::1], float64[:, ::1], float64[:, ::1])", cache=True)
def matmul_bt(A, B, C):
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
def cholesky(S):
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
def cho_solve(L, B):
    """B = (L L^T)^-1 B in place, every column at once (by reciprocals: a division costs ten products)."""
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
def smoothed(v, square):
    return v * v if square else v


@njit("float64(float64, float64, float64, float64, float64, float64, float64, float64, float64, boolean)",
      cache=True)
def input_at(s, t0, t1, t2, c0, c1, c2, y0, y1, square):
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
def scratch(ws, start, rows, cols):
    """A rows x cols matrix of the workspace from ``start`` (no allocation per step)."""
    return ws[start:start + rows * cols].reshape((rows, cols))


# The header of a filter's buffer: constants and offsets (as floats), then the last NIS.
B_CODE, B_NSUB, B_N, B_MMAX, B_PRM, B_R, B_NR, B_Q, B_REC, B_NEW, B_WS, B_NIS = range(12)
HEADER = 12


@njit("int64(int64, int64)", cache=True)
def record_size(n, m_max):
    """x+ | eps | x- | nu (m_max) | Phi | P- | P+."""
    return 3 * n + m_max + 3 * n * n


def layout(code, prm, nsub, n, m, m_max):
    """A filter's buffer for :func:`step`: its header filled, r and q still to be written.

    After the header: prm, r (m), q (n), the published record (what the last successful step
    left), the record a step writes into (published only if it succeeds, so a rejected sample
    leaves the filter untouched), and the workspace :func:`step` carves its temporaries from.
    """
    size = record_size(n, m_max)
    offsets = [HEADER]
    for length in (N_PARAMS, m, n, size, size):
        offsets.append(offsets[-1] + length)
    buf = np.zeros(offsets[-1] + 8 * (n + m_max) ** 2)
    (buf[B_CODE], buf[B_NSUB], buf[B_N], buf[B_MMAX], buf[B_NR]) = code, nsub, n, m_max, m
    buf[B_PRM], buf[B_R], buf[B_Q], buf[B_REC], buf[B_NEW], buf[B_WS] = offsets
    buf[offsets[0]:offsets[1]] = prm
    return buf


@njit("int64(int64, float64[::1], int64, float64[::1], float64, float64, float64, float64, float64, float64,"
      " int64, float64[::1], float64[:, ::1], float64[::1])", cache=True)
def propagate(code, prm, nsub, x, tp, tc, vp, vc, t1, exo1, nanch, x_out, phi, ws):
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
    J1, J2, J3, J4 = (scratch(ws, 5 * n, n, n), scratch(ws, 5 * n + nn, n, n), scratch(ws, 5 * n + 2 * nn, n, n),
                      scratch(ws, 5 * n + 3 * nn, n, n))
    D, E, acc, prod = (scratch(ws, 5 * n + 4 * nn, n, n), scratch(ws, 5 * n + 5 * nn, n, n),
                       scratch(ws, 5 * n + 6 * nn, n, n), scratch(ws, 5 * n + 7 * nn, n, n))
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


@njit("Tuple((int64, float64))(int64, float64[::1], int64, float64[::1], float64[:, ::1], float64[::1],"
      " float64[::1], float64, float64, float64, float64, int64, float64, float64, float64[::1], float64, int64,"
      " float64, boolean, int64, float64, boolean, float64[::1], float64[::1], float64[::1], float64[::1],"
      " float64[::1], float64[:, ::1], float64[:, ::1], float64[:, ::1])", cache=True)
def _step(code, prm, nsub, x, P, r, q, tp, tc, vp, vc, nanch, t1, exo1, z_in, altitude, n_att, var_att,
          model_measurement, hold, gate, propagated, ws, x_new, eps, x_pred, nu, phi, P_pred, P_new):
    """:func:`step`'s arithmetic on the arrays it unpacked; returns (status, nis)."""
    n = int(prm[P_N])
    m = z_in.size
    nn = n * n
    if propagated:
        if propagate(code, prm, nsub, x, tp, tc, vp, vc, t1, exo1, nanch, x_pred, phi, ws) != OK:
            return OUTSIDE_MODEL, 0.0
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
        has_q = False
        for a in range(n):
            has_q |= q[a] != 0.0
        if has_q:
            for a in range(n):
                P_pred[a, a] += q[a] * noise_scale(code, prm, x_pred, a) * (t1 - tc)
    else:
        for a in range(n):
            x_pred[a] = x[a]
        P_pred[:, :] = P
        phi[:, :] = 0.0
        for a in range(n):
            phi[a, a] = 1.0
    # The measurement, its prediction and Jacobian, and the variances of its rows.
    vectors = scratch(ws, 0, 3, m)
    z, h, rr = vectors[0], vectors[1], vectors[2]
    at = 3 * m
    H = scratch(ws, at, m, n)
    at += m * n
    PHt = scratch(ws, at, n, m)
    at += n * m
    S = scratch(ws, at, m, m)
    at += m * m
    if model_measurement:
        if not measure(code, prm, x_pred, altitude, z_in, n_att, z, h, H):
            return OUTSIDE_MODEL, 0.0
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
        rr[i] = r[i] if i < r.size else var_att
        nu[i] = z[i] - h[i]
    total = 0.0                                 # the reference's check: sum(S) + sum(nu) finite
    for i in range(m):
        S[i, i] += rr[i]
        total += nu[i]
        for j in range(m):
            total += S[i, j]
    if not math.isfinite(total):
        return NON_FINITE, 0.0
    if not cholesky(S):
        return NOT_PD, 0.0
    # [K^T | S^-1 nu] = S^-1 [H P- | nu], then nis = nu^T S^-1 nu.
    B = scratch(ws, at, m, n + 1)
    at += m * (n + 1)
    for i in range(m):
        for j in range(n):
            B[i, j] = PHt[j, i]
        B[i, n] = nu[i]
    cho_solve(S, B)
    kt = scratch(ws, at, m, n)
    at += m * n
    kt[:, :] = B[:, :n]
    nis = 0.0
    for i in range(m):
        nis += nu[i] * B[i, n]
    if nis > gate:
        return JUMPED, nis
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
    KHP, M, MHt_kt, KR_kt = (scratch(ws, at, n, n), scratch(ws, at + nn, n, n), scratch(ws, at + 2 * nn, n, n),
                             scratch(ws, at + 3 * nn, n, n))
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
    return OK, nis

@njit("int64(float64[::1], float64[::1], float64, float64, float64, float64, int64, float64, float64, float64,"
      " int64, float64, boolean, int64, float64, boolean)", cache=True)
def step(buf, z_in, tp, tc, vp, vc, nanch, t1, exo1, altitude, n_att, var_att, model_measurement, hold, gate,
         propagated):
    """One sample of the filter whose buffer (:func:`layout`) is ``buf``: propagate (if
    ``propagated``) from tc to t1, then the Joseph update with z; the record is published and
    the NIS left in ``buf[B_NIS]``. Returns the status.

    ``model_measurement``: the flight-grade models' measurement of ``z_in`` (u v w p q r,
    a_x a_y a_z, ``n_att`` angles), else h = x[:m], H = [I 0]. ``hold`` is a bit mask of the
    states whose gain row is zeroed; an NIS above ``gate`` stops with status JUMPED, an S not
    positive definite with NOT_PD, a value not finite in the innovation or S with NON_FINITE,
    a state outside the model's domain (the altitude above the atmosphere's ceiling) with
    OUTSIDE_MODEL; all four publish nothing. A division by zero raises
    ZeroDivisionError (numba's), which also publishes nothing.
    """
    n, m_max, nn = int(buf[B_N]), int(buf[B_MMAX]), int(buf[B_N]) * int(buf[B_N])
    size = record_size(n, m_max)
    prm = buf[int(buf[B_PRM]):int(buf[B_PRM]) + N_PARAMS]
    r = buf[int(buf[B_R]):int(buf[B_R]) + int(buf[B_NR])]
    q = buf[int(buf[B_Q]):int(buf[B_Q]) + n]
    old = buf[int(buf[B_REC]):int(buf[B_REC]) + size]
    new = buf[int(buf[B_NEW]):int(buf[B_NEW]) + size]
    at = 3 * n + m_max
    status, nis = _step(int(buf[B_CODE]), prm, int(buf[B_NSUB]), old[:n], old[at + 2 * nn:].reshape((n, n)), r, q,
                        tp, tc, vp, vc, nanch, t1, exo1, z_in, altitude, n_att, var_att, model_measurement, hold,
                        gate, propagated, buf[int(buf[B_WS]):], new[:n], new[n:2 * n], new[2 * n:3 * n],
                        new[3 * n:3 * n + z_in.size], new[at:at + nn].reshape((n, n)),
                        new[at + nn:at + 2 * nn].reshape((n, n)), new[at + 2 * nn:].reshape((n, n)))
    buf[B_NIS] = nis
    if status == OK:
        old[:] = new
    return status


@njit("boolean(float64[::1], float64[:, ::1], float64)", cache=True)
def incidence_resolved(x, P, threshold):
    """flight_models.incidence_resolved."""
    v, w = x[1], x[2]
    a, b, d = P[1, 1], P[1, 2], P[2, 2]
    det = a * d - b * b
    if not det > 0.0:
        return False
    return (d * v * v - 2.0 * b * v * w + a * w * w) / det > threshold


@njit("int64(float64[::1], float64[:, ::1], int64[::1], float64[::1], float64[::1], float64[::1], float64[:, ::1],"
      " float64[::1], float64, boolean, float64, int64, float64, float64, float64, float64, int64,"
      " float64[:, ::1], float64[:, :, ::1], float64[:, ::1], float64[::1], boolean[::1], float64[:, ::1],"
      " float64[:, :, ::1], float64[:, :, ::1])", cache=True)
def steps(buf, Z, n_att, T, exo, altitude, V, gate, var_att, model_measurement, threshold, held, tp, tc, vp, vc,
          nanch, X, PP, EPS, NIS, EXCITED, XP, PPRED, PHI):
    """:func:`step` over samples i = 0, 1, ... in one call, up to the first that does not succeed.

    Sample i: its measurement Z[i, :m] (m = Z's width less the attitude angles it lacks, of
    ``n_att[i]``), time T[i], input exo[i], the altitude, the variances V[i] that replace r's
    (a value not finite or <= 0 keeps the one in use, as ContinuousDiscreteEKF._set_variances)
    and the jump gate. ``held``, a bit mask: those states' gain rows are zeroed unless
    :func:`incidence_resolved` (the flight form's incidence coefficients, tested before each step). The
    interpolation anchors start at (tp, vp; tc, vc; nanch) and move on with each sample. Each
    success leaves x+, P+, eps, the NIS and whether the state was updated in row i of the
    outputs, and, if they have rows, x-, P- and Phi (the smoother's records) in XP, PPRED, PHI.
    Returns the number of samples stepped.
    """
    n, m_max, nn = int(buf[B_N]), int(buf[B_MMAX]), int(buf[B_N]) * int(buf[B_N])
    rec = int(buf[B_REC])
    x = buf[rec:rec + n]
    P = buf[rec + 3 * n + m_max + 2 * nn:rec + 3 * n + m_max + 3 * nn].reshape((n, n))
    eps = buf[rec + n:rec + 2 * n]
    at = rec + 3 * n + m_max
    x_pred = buf[rec + 2 * n:rec + 3 * n]
    phi = buf[at:at + nn].reshape((n, n))
    P_pred = buf[at + nn:at + 2 * nn].reshape((n, n))
    records = XP.shape[0] > 0
    r = buf[int(buf[B_R]):int(buf[B_R]) + int(buf[B_NR])]
    m_full = Z.shape[1]
    for i in range(T.size):
        for j in range(r.size):
            v = V[i, j]
            if math.isfinite(v) and v > 0.0:
                r[j] = v
        hold = 0
        EXCITED[i] = True
        if held != 0 and not incidence_resolved(x, P, threshold):
            hold = held
            EXCITED[i] = False
        status = step(buf, Z[i, :m_full - 2 + n_att[i]] if model_measurement else Z[i], tp, tc, vp, vc, nanch, T[i],
                      exo[i], altitude[i], n_att[i], var_att, model_measurement, hold, gate[i], True)
        if status != OK:
            return i
        X[i] = x
        PP[i] = P
        EPS[i] = eps
        NIS[i] = buf[B_NIS]
        if records:
            XP[i] = x_pred
            PPRED[i] = P_pred
            PHI[i] = phi
        tp, vp, tc, vc, nanch = tc, vc, T[i], exo[i], 2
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
            value = ekf._views[self.name] = ekf._rec[start:start + size].reshape(shape).copy()
        return value

    def __set__(self, ekf, value):
        ekf.__dict__.setdefault("_views", {})[self.name] = value


class CompiledEKF(ContinuousDiscreteEKF):
    """The filter of core/ekf.py with its step in one compiled kernel call.

    ``measurement`` must be None (h = x[:m], H = [I 0]) or a flight-grade model's
    :class:`flight_models.Measurement`, which the kernel evaluates itself; for any other
    ``measurement(x)`` use :class:`ContinuousDiscreteEKF`. ``propagate`` stays the reference's.
    """

    eps = _Record(lambda n, mm, m: (n, (n,)))
    x_pred = _Record(lambda n, mm, m: (2 * n, (n,)))
    nu = _Record(lambda n, mm, m: (3 * n, (m,)))
    phi = _Record(lambda n, mm, m: (3 * n + mm, (n, n)))
    P_pred = _Record(lambda n, mm, m: (3 * n + mm + n * n, (n, n)))

    def __init__(self, model, x0, P0, R, t0, exo0, Q=None, substeps=1):
        super().__init__(model, x0, P0, R, t0, exo0, Q=Q, substeps=substeps)
        n, m = self.n, self.m
        self._m = m
        self._m_max = m + 2       # the orientation's two angles
        self._buf = buf = layout(*pack(model), self.substeps, n, m, self._m_max)
        q = int(buf[B_Q])
        buf[q:q + n] = self.Q
        rec = int(buf[B_REC])
        self._rec = buf[rec:rec + record_size(n, self._m_max)]
        self._x_slot = self._rec[:n]
        self._P_slot = self._rec[3 * n + self._m_max + 2 * n * n:].reshape((n, n))
        self._r_slot = buf[int(buf[B_R]):int(buf[B_R]) + m]
        self._x_rec = self._r_in = None    # the x list read from the buffer, the r written to it

    def _flight_inputs(self, measurement):
        """(z, attitude angles in it, their variance, the altitude) of a flight-grade Measurement."""
        sample, model = getattr(measurement, "sample", None), self.model
        if sample is None or getattr(measurement, "model", None) is not model:
            raise TypeError("the compiled filter evaluates only its own flight-grade model's Measurement; "
                            "use ContinuousDiscreteEKF for another measurement(x)")
        z = np.array(model.measured(sample), dtype=float)
        return z, len(z) - model.n_meas, measurement.sigma_attitude ** 2, sample.altitude

    def _run(self, t, z, exo, measurement, hold, gate, propagated):
        """The kernel's step (or update alone); False where the model rejects the state."""
        if measurement is None:
            if len(z) != self.m:
                raise ValueError(f"{len(z)} measurements at t = {t!r}, the model predicts {self.m}")
            z_in, n_att, var_att, altitude = np.array(z, dtype=float), 0, 0.0, 0.0
        else:
            z_in, n_att, var_att, altitude = self._flight_inputs(measurement)
        if not propagated:                     # an update keeps the last step's prediction
            for k in ("x_pred", "P_pred", "phi"):
                getattr(self, k)
        try:
            status = step(self._buf, z_in, *self._load(), t, exo, altitude, n_att, var_att, measurement is not None,
                          _mask(hold), math.inf if gate is None else gate, propagated)
        except ZeroDivisionError:
            raise FilterError(DIVISION, t) from None
        if status:
            if status == JUMPED:
                raise Jump(t, self._buf.item(B_NIS), gate)
            if status in FAILED:
                raise FilterError(FAILED[status], t)
            return False
        views = self._views
        self._views = {} if propagated else {k: views[k] for k in ("x_pred", "P_pred", "phi")}
        self._stepped(len(z_in), self._buf.item(B_NIS))
        return True

    def _load(self):
        """Write into the kernel's buffer what Python replaced (x on a restart, P, r); returns the
        interpolation anchors as the kernels take them: (tp, tc, vp, vc, their count)."""
        if self._x_rec is not self.x:          # x replaced (restart, the reference's step)
            self._x_slot[:] = self.x
        np.copyto(self._P_slot, self.P)
        if self._r_in is not self._r_diag:
            self._r_slot[:] = self._r_in = self._r_diag
        times, values = self._times, self._values
        if len(times) == 2:
            return times[0], times[1], values[0], values[1], 2
        return 0.0, times[-1], 0.0, values[-1], 1

    def _stepped(self, m, nis):
        """The buffer's published record (the last completed step: its m measurements, NIS nis)
        becomes the filter's x and P."""
        self._m = m
        self.x = self._x_rec = self._x_slot.tolist()
        self.P, self.nis = self._P_slot.copy(), nis

    def steps(self, t, z, exo, variances, n_att=None, altitude=None, gate=None, var_att=0.0, held=(), threshold=0.0,
              records=False):
        """Step samples i = 0, 1, ... in one kernel call (:func:`steps`), up to the first that the
        per-sample :meth:`step` must take instead: an input it refuses, or a step the kernel does
        not complete (a jump, an S not positive definite, a state outside the model), which
        :meth:`step` then raises or the caller handles as it would from :meth:`step`.

        Arrays, a row per sample: times t, measurements z (the paper's form: h = x[:m]; with
        ``n_att`` given, a flight-grade model's u v w p q r a_x a_y a_z and n_att[i] angles, the
        row padded to m + 2), inputs exo, ``variances`` (m columns, NaN where a sample gave none),
        and for the flight form the altitude and the jump ``gate``. ``held``: the states held
        wherever the incidence is not resolved at ``threshold``. Returns the count stepped
        and, per sample stepped, x+, P+, eps, the NIS, whether ``held`` was updated and, with
        ``records``, the smoother's (x-, P-, Phi, Q), else None.
        """
        k = len(t)
        prev = np.empty(k)
        prev[:1] = self.t
        prev[1:] = t[:-1]
        good = np.isfinite(z).all(axis=1) & np.isfinite(exo) & np.isfinite(t) & (t > prev)
        flight = n_att is not None
        if not good.all():
            k = int(np.argmin(good))
            t, z, exo, variances = t[:k], z[:k], exo[:k], variances[:k]
            if flight:
                n_att, altitude, gate = n_att[:k], altitude[:k], gate[:k]
        n = self.n
        X, PP, EPS = np.empty((k, n)), np.empty((k, n, n)), np.empty((k, n))
        NIS, excited = np.full(k, math.nan), np.empty(k, dtype=np.bool_)
        r = k if records else 0
        XP, PPRED, PHI = np.empty((r, n)), np.empty((r, n, n)), np.empty((r, n, n))
        if k == 0:
            return 0, X, PP, EPS, NIS, excited, (XP, PPRED, PHI, np.empty((0, n, n))) if records else None
        times, values = self._times, self._values
        try:
            done = steps(self._buf, z, n_att if flight else np.zeros(k, dtype=np.int64), t, exo,
                         altitude if flight else np.zeros(k), variances, gate if flight else np.full(k, math.inf),
                         var_att, flight, threshold, _mask(held), *self._load(), X, PP, EPS, NIS, excited, XP, PPRED,
                         PHI)
        except ZeroDivisionError:
            # Raised inside sample i's step, which published nothing: the ones before it stepped
            # (each left its finite NIS), and step() raises the FilterError for sample i.
            done = int(np.argmax(np.isnan(NIS)))
        # A step the kernel did not complete had taken its variances, as the reference's step
        # takes them before it raises.
        if not np.array_equal(self._r_slot, self._r_diag):
            self._r_diag = self._r_in = self._r_slot.copy()
            self.R = np.diag(self._r_diag)
        if done:
            last = done - 1
            self._views = {}
            self._stepped(self.m + int(n_att[last]) if flight else self.m, float(NIS[last]))
            self._q_dt, self._q_restart = float(t[last] - prev[last]), None
            self.t = float(t[last])
            self._times = [float(t[last - 1]) if done > 1 else times[-1], self.t]
            self._values = [float(exo[last - 1]) if done > 1 else values[-1], float(exo[last])]
            self.k += done
        if records:
            noise = np.zeros((done, n, n))
            noise[:, range(n), range(n)] = self.noise(XP[:done], (t[:done] - prev[:done])[:, None])
        return (done, X[:done], PP[:done], EPS[:done], NIS[:done], excited[:done],
                (XP[:done], PPRED[:done], PHI[:done], noise) if records else None)

    def update(self, z, measurement=None, hold=(), variances=None, rows=None):
        if rows is not None:          # a start's partial update, once a flight: the reference's
            return super().update(z, measurement, hold, variances, rows)
        self._accept(self.t, z, None, variances)
        if not self._run(self.t, z, self._values[-1], measurement, hold, None, False):
            super().update(z, measurement, hold)      # the reference raises what the model rejects

    def step(self, t, z, exo, variances=None, measurement=None, hold=(), gate=None):
        self._accept_sample(t, z, exo, variances)
        if not self._run(t, z, exo, measurement, hold, gate, True):
            # The reference raises what the model rejects (an altitude above the atmosphere's ceiling).
            return super().step(t, z, exo, measurement=measurement, hold=hold, gate=gate)
        self._q_dt, self._q_restart = t - self.t, None
        self._advance(t, exo)
