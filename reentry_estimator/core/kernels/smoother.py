"""The RTS backward pass of core/smoother.py compiled (its checks stay there, in Python)."""

import numpy as np
from numba import njit

from .ekf import cho_solve, cholesky


@njit("int64(float64[:, ::1], float64[:, :, ::1], float64[:, ::1], float64[:, :, ::1], float64[:, :, ::1],"
      " float64[:, ::1], float64[:, :, ::1])", cache=True)
def rts(x_f, P_f, x_p, P_p, F, x_s, P_s):
    """smoother.rts_smooth's loop into x_s, P_s (holding the filter's values on entry).

    Returns -1, or the k + 1 whose P_p is not positive definite (the reference's error)."""
    N, n = x_f.shape
    L, B, D, CD, P = np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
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
                D[i, j] = P_s[k + 1, i, j] - P_p[k + 1, i, j]
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += B[j, i] * d[j]
            x_s[k, i] = x_f[k, i] + s
        for i in range(n):                      # C (P_s - P_p)
            for j in range(n):
                s = 0.0
                for a in range(n):
                    s += B[a, i] * D[a, j]
                CD[i, j] = s
        for i in range(n):                      # P_f + C (P_s - P_p) C^T
            for j in range(n):
                s = 0.0
                for a in range(n):
                    s += CD[i, a] * B[a, j]
                P[i, j] = P_f[k, i, j] + s
        for i in range(n):
            for j in range(n):
                P_s[k, i, j] = 0.5 * (P[i, j] + P[j, i])
    return -1
