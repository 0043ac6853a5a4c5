"""Fixed-interval Rauch-Tung-Striebel smoother over a stored EKF history.

Post-flight the whole record is available, so each sample's estimate can be conditioned on
every measurement of the flight, before and after it, instead of only on the past (as the
filter's is). The backward pass uses the filter's own stored predictions, transition
matrices Phi and process noises Q, so it is the smoother of exactly the linearisation the filter
used: for a linear Gaussian system it is the exact posterior of the trajectory, for the EKF its
first-order one. A restart of the filter's states is a step like any other in those records (its
Phi zero on the restarted states, its Q their new covariance: see ContinuousDiscreteEKF.restart),
so nothing is subtracted across it that the relation P- = Phi P Phi^T + Q does not hold for.
Plain numpy/scipy, no ROS import; the backward pass also exists compiled (core/kernels).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import LinAlgError, cho_factor, cho_solve

from .kernels import wanted as compiled_wanted

if TYPE_CHECKING:
    from .flight_models import FlightKelseyModel, FlightRatioModel


def _as_float(name, value, ndim):
    arr = np.array(value, dtype=float)  # a copy: the inputs are never modified or aliased
    if arr.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-D, got shape {arr.shape}")
    return arr


def _check_finite(name, arr, first_row):
    bad = ~np.isfinite(arr[first_row:].reshape(arr.shape[0] - first_row, -1)).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0]) + first_row
        raise ValueError(f"{name}[{k}] holds NaN or inf")


def rts_smooth(
    x_filt: ArrayLike,
    P_filt: ArrayLike,
    x_pred: ArrayLike,
    P_pred: ArrayLike,
    phi: ArrayLike,
    Q: ArrayLike,
    compiled: bool | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """x_filt (N, n), P_filt (N, n, n): the filter's estimates after each update k = 0..N-1.
    x_pred (N, n), P_pred (N, n, n): the prediction for sample k before its update (row 0 unused).
    phi (N, n, n): phi[k] is the transition from sample k-1 to sample k (row 0 unused).
    Q (N, n, n): the process noise of that prediction, P_pred[k] = phi[k] P_filt[k-1] phi[k]^T + Q[k]
    (row 0 unused). Returns (x_smooth (N, n), P_smooth (N, n, n)).

    Row 0 of x_pred, P_pred, phi and Q is neither read nor validated (it may hold NaN), since
    nothing precedes sample 0. The gain C = P_f[k] phi[k+1]^T P_p[k+1]^-1 is computed by a
    Cholesky solve, not an explicit inverse, which is both more accurate and a check that the
    prediction covariance is positive definite. The covariance is the Joseph form of the RTS
    step, P_s[k] = (I - C phi) P_f[k] (I - C phi)^T + C (Q + P_s[k+1]) C^T: a sum of congruences
    of positive semi-definite matrices, so no variance goes negative, where the textbook
    P_f + C (P_s[k+1] - P_p[k+1]) C^T subtracts two near-equal matrices, whose round-off can
    exceed a small smoothed variance and leave it negative. Raises ValueError on wrong shapes, non-finite
    values or a P_pred[k+1] that is not positive definite. ``compiled``: the pass of
    core/kernels/smoother.py (the default, see ``kernels.wanted``) or the one here.
    """
    x_f = _as_float("x_filt", x_filt, 2)
    N, n = x_f.shape
    if N < 1 or n < 1:
        raise ValueError(f"x_filt must be (N, n) with N >= 1 and n >= 1, got shape {x_f.shape}")
    P_f = _as_float("P_filt", P_filt, 3)
    x_p = _as_float("x_pred", x_pred, 2)
    P_p = _as_float("P_pred", P_pred, 3)
    F = _as_float("phi", phi, 3)
    W = _as_float("Q", Q, 3)
    for name, arr, shape in (
        ("P_filt", P_f, (N, n, n)),
        ("x_pred", x_p, (N, n)),
        ("P_pred", P_p, (N, n, n)),
        ("phi", F, (N, n, n)),
        ("Q", W, (N, n, n)),
    ):
        if arr.shape != shape:
            raise ValueError(f"{name} must have shape {shape} to match x_filt {x_f.shape}, got {arr.shape}")
    _check_finite("x_filt", x_f, 0)
    _check_finite("P_filt", P_f, 0)
    if N > 1:
        _check_finite("x_pred", x_p, 1)
        _check_finite("P_pred", P_p, 1)
        _check_finite("phi", F, 1)
        _check_finite("Q", W, 1)

    x_s = x_f.copy()
    P_s = P_f.copy()
    if compiled_wanted(compiled):
        from .kernels.smoother import rts  # numba loads only for this path

        c = np.ascontiguousarray  # the kernel's C order (np.array keeps an input's Fortran order)
        bad = rts(c(x_f), c(P_f), c(x_p), c(P_p), c(F), c(W), x_s, P_s)
        if bad >= 0:
            raise ValueError(f"P_pred[{bad}] is not positive definite (needed to smooth sample k = {bad - 1})")
        return x_s, P_s
    eye = np.eye(n)
    for k in range(N - 2, -1, -1):
        try:
            factor = cho_factor(P_p[k + 1], lower=True, check_finite=False)
        except LinAlgError:
            raise ValueError(f"P_pred[{k + 1}] is not positive definite (needed to smooth sample k = {k})") from None
        # C^T = P_p^-1 (P_f phi^T)^T, as P_p is symmetric.
        C = cho_solve(factor, F[k + 1] @ P_f[k].T, check_finite=False).T
        x_s[k] = x_f[k] + C @ (x_s[k + 1] - x_p[k + 1])
        A = eye - C @ F[k + 1]
        P = A @ P_f[k] @ A.T + C @ (W[k + 1] + P_s[k + 1]) @ C.T
        P_s[k] = 0.5 * (P + P.T)
    return x_s, P_s


def smooth_records(
    records: Sequence[tuple],
    compiled: bool | None = None,
    model: FlightKelseyModel | FlightRatioModel | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """RTS over a filter's stored (x, P, x-, P-, Phi, Q) per sample (the EKF keeps them each step);
    with a flight-grade ``model``, in its ratio coordinates (``model.reported_records``: the
    ratio model's Cl, which the filter carries as a product with G), the result in them too.
    There the mean at t0 has no linearisation error of the product (output error's start takes
    it), but the covariance is not bounded by the filter's at every sample: the posterior is
    re-expressed at its own state, the prediction at its own, and at the first samples, where X_l
    moves tenfold per update, the two differ (roll's variance at t0 0.05% above the filter's in a run
    of test_core_montecarlo_failures' wrong Cx). ``estimate --smooth`` and identify's t0
    (offline.smooth) take these coordinates, for the mean at t0 (in the filter's, Cl/CN_alpha
    there was 7 sigma from its value one step later); montecarlo's smoothed NEES still takes the
    filter's, which that bound holds for."""
    stacks = (
        (np.array([r[i] for r in records], dtype=float) for i in range(6))
        if model is None
        else model.reported_records(records)
    )
    x, P, x_pred, P_pred, phi, Q = stacks
    return rts_smooth(x, P, x_pred, P_pred, phi, Q, compiled=compiled)


def smoothed_sigmas(P_smooth: ArrayLike) -> np.ndarray:
    """Standard deviations sqrt(diag P_smooth[k]), shape (N, n), for plotting error bands.

    Raises ValueError on a wrong shape or a negative variance (rather than returning NaN)."""
    P = _as_float("P_smooth", P_smooth, 3)
    if P.shape[1] != P.shape[2]:
        raise ValueError(f"P_smooth must be (N, n, n), got shape {P.shape}")
    var = np.diagonal(P, axis1=1, axis2=2)
    if not np.isfinite(var).all() or (var < 0).any():
        k, i = np.argwhere(~(var >= 0) | ~np.isfinite(var))[0]
        raise ValueError(f"P_smooth[{k}] has variance {var[k, i]} of state {i}: not finite and non-negative")
    return np.sqrt(var)
