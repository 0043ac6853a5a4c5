"""The RTS backward pass of core/smoother.py compiled (its checks stay there, in Python)."""

import numpy as np
from numba import njit

from .ekf import cho_solve, cholesky


@njit(
    "int64(float64[:, ::1], float64[:, :, ::1], float64[:, ::1], float64[:, :, ::1], float64[:, :, ::1],"
    " float64[:, :, ::1], float64[:, ::1], float64[:, :, ::1])",
    cache=True,
)
def rts(x_f, P_f, x_p, P_p, F, W, x_s, P_s):
    """smoother.rts_smooth's loop into x_s, P_s (holding the filter's values on entry), its
    Joseph form: (I - C Phi) P_f (I - C Phi)^T + C (Q + P_s) C^T.

    Returns -1, or the k + 1 whose P_p is not positive definite (the reference's error)."""
    N, n = x_f.shape
    L, B, A, AP, D, CD, P = (
        np.empty((n, n)),
        np.empty((n, n)),
        np.empty((n, n)),
        np.empty((n, n)),
        np.empty((n, n)),
        np.empty((n, n)),
        np.empty((n, n)),
    )
    d = np.empty(n)
    for k in range(N - 2, -1, -1):
        L[:, :] = P_p[k + 1]
        if not cholesky(L):
            return k + 1
        # C^T = P_p^-1 (P_f phi^T)^T = P_p^-1 phi P_f^T; B holds C^T.
        for i in range(n):
            for j in range(n):
                s = 0.0
                for a in range(n):
                    s += F[k + 1, i, a] * P_f[k, j, a]
                B[i, j] = s
        cho_solve(L, B)
        for i in range(n):
            d[i] = x_s[k + 1, i] - x_p[k + 1, i]
            for j in range(n):
                D[i, j] = W[k + 1, i, j] + P_s[k + 1, i, j]
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += B[j, i] * d[j]
            x_s[k, i] = x_f[k, i] + s
        for i in range(n):  # A = I - C phi
            for j in range(n):
                s = 0.0
                for a in range(n):
                    s += B[a, i] * F[k + 1, a, j]
                A[i, j] = (1.0 if i == j else 0.0) - s
        for i in range(n):  # A P_f and C (Q + P_s)
            for j in range(n):
                s = 0.0
                c = 0.0
                for a in range(n):
                    s += A[i, a] * P_f[k, a, j]
                    c += B[a, i] * D[a, j]
                AP[i, j] = s
                CD[i, j] = c
        for i in range(n):  # A P_f A^T + C (Q + P_s) C^T
            for j in range(n):
                s = 0.0
                for a in range(n):
                    s += AP[i, a] * A[j, a] + CD[i, a] * B[a, j]
                P[i, j] = s
        for i in range(n):
            for j in range(n):
                P_s[k, i, j] = 0.5 * (P[i, j] + P[j, i])
    return -1
