"""Continuous-discrete extended Kalman filter with the gain-innovation product (Eqs. 8-9).

Between samples the model ODE is integrated with classical RK4 (``substeps`` steps per
interval), the exogenous input (A or the altitude) interpolated between samples by
:func:`interpolator`. The covariance is carried by the exact tangent of that RK4 map, Phi = dx_k/dx_{k-1}
(so the linearisation is the one of the discrete propagation actually used), then
P- = Phi P Phi^T + Q dt. The update uses the Joseph form, which keeps P symmetric positive
definite under round-off and stays the exact covariance for any gain: so a state may be held
(its gain row set to zero, a Schmidt "consider" update) without the covariance lying about it.
The paper's models measure h = [u v w p q r] (H = [I 0]); a model with other measurements
passes ``measurement(x) -> (h, H)``. Each step keeps Phi, the prediction (x-, P-) and its
process noise Q (P- = Phi P Phi^T + Q) for the post-flight smoother.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg.lapack import dposv, dpotrs, dtrtrs

N_MEAS = 6  # u v w p q r: the measurements every model takes

# What FilterError says failed, the same words from both paths.
DIVISION = "division by zero"
NOT_FINITE = "a value not finite (an overflow or a NaN) in the innovation or its covariance"
NOT_POSITIVE_DEFINITE = "innovation covariance not positive definite"


class Model(Protocol):
    """What the filter reads of an identification model (core/models.py, core/flight_models.py):
    its state count, the input's smoothing pair (see :func:`interpolator`) and ``rhs``, which
    returns dx/dt and fills the flat Jacobian ``jac``; ``n_meas`` and ``noise_scale`` where it has
    them (default :data:`N_MEAS`, no scale)."""

    @property
    def n_state(self) -> int: ...

    @property
    def exo_smooth(self) -> tuple[Callable[[float], float], Callable[[float], float]]: ...

    def rhs(self, x: Sequence[float], exo: float, jac: np.ndarray) -> list: ...


class FilterError(ValueError):
    """The filter's arithmetic failed on its inputs: a division by zero, a value not finite in the
    innovation or its covariance (where a state or covariance that is not finite shows: the
    innovation is the measurement less the propagated state's prediction, its covariance
    H P- H^T + R), an innovation covariance not positive definite. The reference and the
    compiled filter raise it alike, with the same message, the filter untouched. A ValueError,
    as every refusal of data is, so that a caller catching those catches it too."""

    def __init__(self, what: str, t: float) -> None:
        super().__init__(f"{what} at t = {t!r}")
        self.what, self.t = what, t


@contextmanager
def arithmetic(t: float) -> Iterator[None]:
    """Python's own arithmetic errors (a float division by zero, math.exp overflowing) as the
    FilterError that the compiled kernel's status gives for the same inputs (numba raises the
    division too; an overflow there is an inf, which the innovation's finiteness check finds)."""
    try:
        yield
    except ZeroDivisionError:
        raise FilterError(DIVISION, t) from None
    except OverflowError:
        raise FilterError(NOT_FINITE, t) from None


class Jump(ValueError):
    """An innovation no consistent filter produces (NIS above the gate): the state jumped."""

    def __init__(self, t: float, nis: float, gate: float) -> None:
        super().__init__(f"innovation at t = {t!r} s: NIS {nis:.1f} above the jump gate {gate:.1f}")
        self.t, self.nis = t, nis


def interpolator(
    times: Sequence[float], values: Sequence[float], smooth: tuple[Callable[[float], float], Callable[[float], float]]
) -> Callable[[float], float]:
    """The exogenous input between the last two sample times, as a function of the fraction s.

    ``smooth = (forward, inverse)`` maps the input to a quantity that is smooth in time, which is
    interpolated by the parabola through the last three samples (a line when only two exist),
    all at or before the newest sample, so the filter stays causal. For A the model maps to A^2 =
    a_y^2 + a_z^2: A itself has a sharp, nearly V-shaped minimum wherever eta passes near zero,
    and a line through it was the largest model error in Table 1 (0.4% on Cm_alpha, noise-free).
    """
    forward, inverse = smooth
    y = [forward(v) for v in values]
    t1, t2 = times[-2], times[-1]
    span = t2 - t1
    if len(times) == 2:
        return lambda s: inverse(y[0] + s * (y[1] - y[0]))
    t0 = times[0]
    c0 = y[0] / ((t0 - t1) * (t0 - t2))
    c1 = y[1] / ((t1 - t0) * (t1 - t2))
    c2 = y[2] / ((t2 - t0) * (t2 - t1))

    def at(s):
        t = t1 + s * span
        return inverse(c0 * (t - t1) * (t - t2) + c1 * (t - t0) * (t - t2) + c2 * (t - t0) * (t - t1))

    return at


class ContinuousDiscreteEKF:
    """One filter run; ``step`` consumes one sample and leaves x, P, eps, nu and nis on the object."""

    def __init__(
        self,
        model: Model,
        x0: Sequence[float] | np.ndarray,
        P0: ArrayLike,
        R: ArrayLike,
        t0: float,
        exo0: float,
        Q: ArrayLike | None = None,
        substeps: int = 1,
    ) -> None:
        self.model = model
        n = self.n = model.n_state
        self.x = [float(v) for v in x0]
        self.P = np.array(P0, dtype=float)
        self.R = np.array(R, dtype=float)
        if self.R.ndim != 2 or np.count_nonzero(self.R - np.diag(np.diag(self.R))):
            raise ValueError("R must be diagonal (independent measurement noises)")
        self.m = getattr(model, "n_meas", N_MEAS)
        if len(self.x) != n or self.P.shape != (n, n) or len(self.R) != self.m:
            raise ValueError(f"x0 needs {n} values, P0 {n}x{n} and R {self.m}x{self.m}")
        for name, mat in (("P0", self.P), ("R", self.R)):
            if not np.all(np.isfinite(mat)) or not np.allclose(mat, mat.T):
                raise ValueError(f"{name} must be finite and symmetric")
            try:
                np.linalg.cholesky(mat)
            except np.linalg.LinAlgError:
                raise ValueError(f"{name} is not positive definite") from None
        if not all(math.isfinite(v) for v in self.x):
            raise ValueError(f"x0 = {self.x!r} must be finite")
        self.Q = np.zeros(n) if Q is None else np.asarray(Q, dtype=float)
        if self.Q.shape != (n,) or not np.all(np.isfinite(self.Q)) or np.any(self.Q < 0.0):
            raise ValueError(f"Q must be {n} finite spectral densities >= 0")
        self.substeps = int(substeps)
        self.t = float(t0)
        # The two newest samples' times and inputs: the interpolation anchors.
        self._times, self._values = [self.t], [float(exo0)]
        self.eps = np.zeros(n)
        self.nu = np.zeros(self.m)
        self.white = np.zeros(self.m)  # nu whitened by S's Cholesky factor: N(0, I) if consistent
        self.nis = 0.0
        self.k = 0
        self._eye = np.eye(n)
        self._H0 = self._eye[: self.m]  # H = [I 0] of the paper's measurements
        # What the last step predicted (the smoother's input): Phi, x-, P- and its process noise.
        self.phi = self._eye
        self.x_pred = list(self.x)
        self.P_pred = self.P
        # What Q_pred is made of (with x_pred): the interval, or a restart's whole noise.
        self._q_dt = 0.0
        self._q_restart: np.ndarray | None = None
        # Jacobian buffers of the four RK4 stages; rhs fills their non-zero rows.
        self._jac = tuple(np.zeros((n, n)) for _ in range(4))

    def propagate(self, x: Sequence[float], t1: float, exo1: float) -> tuple[list[float], np.ndarray]:
        """State and transition matrix at t1, from the filter's (t, exo) to (t1, exo1)."""
        rhs = self.model.rhs
        n = self.substeps
        h = (t1 - self.t) / n
        exo_at = interpolator(self._times + [t1], self._values + [exo1], self.model.exo_smooth)
        # Flat views made here, not kept: a copy of the filter (deepcopy, pickle) copies views as
        # arrays of their own, which rhs would then fill while the step reads the old buffers.
        J1, J2, J3, J4 = self._jac
        j1, j2, j3, j4 = (J.reshape(-1) for J in self._jac)
        phi: np.ndarray | None = None
        for i in range(n):
            em = exo_at((i + 0.5) / n)
            k1 = rhs(x, exo_at(i / n), j1)
            k2 = rhs([a + 0.5 * h * b for a, b in zip(x, k1)], em, j2)
            k3 = rhs([a + 0.5 * h * b for a, b in zip(x, k2)], em, j3)
            k4 = rhs([a + h * b for a, b in zip(x, k3)], exo_at((i + 1) / n), j4)
            x = [a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
            # Tangent of this RK4 step: D_i = d k_i / d x, chained through the stages
            # (ndarray.dot: a lighter dispatch than the @ operator's, for these small matrices).
            D = J2.dot(J1)
            D *= 0.5 * h
            D += J2
            acc = D + J1 * 0.5  # accumulates (D1 + 2 D2 + 2 D3 + D4) / 2
            D = J3.dot(D)
            D *= 0.5 * h
            D += J3
            acc += D
            D = J4.dot(D)
            D *= h
            D += J4
            acc += D * 0.5
            acc *= h / 3.0
            acc += self._eye
            phi = acc if phi is None else acc.dot(phi)
        assert isinstance(x, list) and phi is not None  # substeps >= 1 (h divides by it): the loop ran
        return x, phi

    def update(
        self,
        z: Sequence[float] | None,
        measurement: Callable | None = None,
        hold: Sequence[int] = (),
        variances: Sequence[float] | None = None,
        rows: Sequence[int] | None = None,
    ) -> None:
        """A measurement update at the filter's own time, with no propagation (the first sample).

        ``rows``: the measurement rows to use (default all): a row whose value started a state
        is not used again to update it."""
        self._accept(self.t, z, None, variances)
        self.x, self.P = self._update(self.x, self.P, z, measurement, hold, self.t, rows=rows)

    def _accept(self, t, z, exo, variances):
        """Refuse a non-finite input (ValueError, the filter untouched), then take the variances;
        ``exo`` None for an update, which has no propagation and so no input."""
        if not math.isfinite((exo or 0.0) + sum(z if z is not None else ())):  # NaN and inf survive the sum
            raise ValueError(
                f"non-finite input at t = {t!r}: z = {list(z)!r}" + ("" if exo is None else f", exo = {exo!r}")
            )
        if variances is not None:
            self._set_variances(variances)

    def _accept_sample(self, t, z, exo, variances):
        """As :meth:`_accept`, for a sample that must also come after the last one."""
        if not (t > self.t and math.isfinite(t)):
            raise ValueError(f"sample time {t!r} is not a finite time after the last one {self.t!r}")
        self._accept(t, z, exo, variances)

    def _advance(self, t, exo):
        """The filter is now at sample time t, whose input was exo."""
        self.t = float(t)
        self._times = [self._times[-1], self.t]
        self._values = [self._values[-1], float(exo)]
        self.k += 1

    def restart(
        self,
        t: float,
        x: Sequence[float],
        P: np.ndarray,
        exo: float,
        kept: Iterable[int] = (),
        tangents: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """Carry on from x at time t, the interpolation of the input starting afresh there.

        The states not in ``kept`` restart with covariance P (its rows and columns of ``kept``
        are not read); those in ``kept`` (constant in the model: the parameters) carry on as a
        step carries them, their covariance the filter's plus the interval's process noise, and
        uncorrelated with the restarted ones. The smoother's record says just that, so that
        P- = Phi P Phi^T + Q holds across the restart as across any step: Phi is the identity on
        ``kept`` and zero elsewhere (nothing before the restart predicts a restarted state), Q
        the restarted states' new covariance and the kept ones' process noise.

        ``tangents`` = (A, B): the kept states carry on in other coordinates z than the filter's
        (the ratio model's Cl/CN_alpha, whose product with G does not), A = dz/dx at the filter's
        state and B = dx/dz at the new one (x itself in the filter's coordinates, P in z's, where
        Q is the kept states' density: see :meth:`noise`). The record is then Phi = B Phi_z A and
        Q = B Q_z B^T, and P- = Phi P Phi^T + Q still holds.
        """
        kept = list(kept)
        dt = float(t) - self.t
        A, B = tangents if tangents is not None else (None, None)
        noise = np.array(P, dtype=float)
        noise[kept, :] = 0.0
        noise[:, kept] = 0.0
        noise[kept, kept] = self.Q[kept] * dt
        phi = np.zeros((self.n, self.n))
        phi[kept, kept] = 1.0
        P = noise.copy()
        P_old = self.P if A is None else A.dot(self.P).dot(A.T)
        P[np.ix_(kept, kept)] += P_old[np.ix_(kept, kept)]
        if B is not None:
            phi, noise, P = B.dot(phi).dot(A), B.dot(noise).dot(B.T), B.dot(P).dot(B.T)
        self.x, self.P = [float(v) for v in x], P
        self.t = float(t)
        self._times, self._values = [self.t], [float(exo)]
        self.phi, self.x_pred, self.P_pred, self._q_restart = phi, list(self.x), P, noise
        self.k += 1

    @property
    def Q_pred(self) -> np.ndarray:
        """The process noise of the last prediction, P- = Phi P Phi^T + Q (the smoother's Q): Q dt
        over its interval, or a restart's. Made when read (only the smoother's records read it),
        not at every step."""
        return np.diag(self.noise(self.x_pred, self._q_dt)) if self._q_restart is None else self._q_restart

    def noise(self, x: Sequence[float] | np.ndarray, dt: float | np.ndarray) -> np.ndarray:
        """The process noise's diagonal over an interval dt ending at the state x (or a stack of
        them, dt a column): Q dt, each density times the model's ``noise_scale(x)`` where it has
        one. The ratio model's Cl is carried as X_l = (Cl/CN_alpha) G and its density in Q is the
        ratio's (the coefficients drift, not their products with G), so X_l's is G^2 times it."""
        scale = getattr(self.model, "noise_scale", None)
        return self.Q * dt if scale is None else self.Q * scale(x) * dt

    def _update(self, x, P, z, measurement, hold, t, gate=None, rows=None):
        """(x+, P+) from the prediction (x, P); leaves eps, nu, white and nis on the filter. R's diagonal
        is read here, at every update, so an edit of R between steps counts."""
        r = self.R.diagonal()
        if measurement is None:
            h, H = x[: self.m], self._H0
        else:
            with arithmetic(t):
                z, h, H, extra = measurement(x)
            if len(extra):
                r = np.concatenate([r, extra])
        if len(z) != len(h):
            raise ValueError(f"{len(z)} measurements at t = {t!r}, the model predicts {len(h)}")
        if rows is not None:
            rows = list(rows)
            z, h, H, r = np.asarray(z, dtype=float)[rows], np.asarray(h)[rows], H[rows], r[rows]
        nu = np.array(z, dtype=float) - h
        PHt = P.dot(H.T)
        S = H.dot(PHt)
        S.flat[:: len(r) + 1] += r
        if not math.isfinite(S.sum() + nu.sum()):  # dposv factors a NaN without a word
            raise FilterError(NOT_FINITE, t)
        # K^T = S^-1 H P-, by Cholesky (S is symmetric positive definite); LAPACK directly,
        # skipping numpy.linalg's checks of what is known here.
        chol, kt, info = dposv(S, PHt.T)
        if info != 0:
            raise FilterError(NOT_POSITIVE_DEFINITE, t)
        nis = float(nu.dot(dpotrs(chol, nu)[0]))  # nu^T S^-1 nu: chi-square, m dof if consistent
        if gate is not None and nis > gate:
            raise Jump(t, nis, gate)
        if len(hold):
            kt[:, list(hold)] = 0.0
        K = kt.T
        eps = K.dot(nu)
        # Joseph form (I - KH) P (I - KH)^T + K R K^T, valid for any K (a held row included).
        M = P - K.dot(H.dot(P))
        P_new = M - M.dot(H.T).dot(kt) + (K * r).dot(kt)
        P_new += P_new.T  # symmetrise against round-off
        P_new *= 0.5
        self.eps = eps
        self.nu = nu
        self.white = dtrtrs(chol, nu, trans=1)[0]  # S = U^T U: w = U^-T nu, the kernel's L^-1 nu
        self.nis = nis
        return [a + b for a, b in zip(x, eps.tolist())], P_new

    def _set_variances(self, variances):
        old = self.R.diagonal().tolist()
        r = [v if (math.isfinite(v) and v > 0.0) else o for v, o in zip(variances, old)] + old[len(variances) :]
        if r != old:
            self.R = np.diag(r)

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
        """Propagate to sample time t and update with measurement z (u v w p q r first).

        ``variances`` replaces the first diagonal entries of R from this sample on (a value <= 0
        or not finite keeps the one in use: a zero covariance in a ROS message means "unknown").
        ``measurement(x) -> (z, h, H, r)`` gives the measurement (``z`` is then None), its
        prediction at the propagated x, its Jacobian and the variances of any rows beyond the
        model's own m (default h = x[:m], H = [I 0]); ``hold`` lists states whose estimate this
        update must not move. ``gate``: an NIS above it raises :class:`Jump`.

        Raises ValueError (Jump included), leaving the filter untouched, for a non-increasing
        time, a non-finite input or an innovation beyond the gate, and FilterError where the
        arithmetic fails.
        """
        self._accept_sample(t, z, exo, variances)
        with arithmetic(t):
            x, phi = self.propagate(self.x, t, exo)
        P = phi.dot(self.P).dot(phi.T)
        if np.count_nonzero(self.Q):  # Q read here, at every step: an edit counts
            P.flat[:: self.n + 1] += self.noise(x, t - self.t)
        x_new, P_new = self._update(x, P, z, measurement, hold, t, gate)
        self.phi, self.x_pred, self.P_pred = phi, x, P
        self._q_dt, self._q_restart = t - self.t, None
        self.P, self.x = P_new, x_new
        self._advance(t, exo)
