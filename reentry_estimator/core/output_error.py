"""Post-flight identification by output error: the maximum-likelihood fit of the whole record.

After a flight the whole record is there, and the flight-test standard is not a filter's last
estimate but an output-error fit (Morelli & Klein, *Aircraft System Identification*, ch. 6):
the model, integrated from an estimated initial state with no process noise, predicts every
measured output, and the unknowns are those minimising the ML cost of the residuals v_k = z_k -
y_k(theta),

    J(theta, R) = 1/2 sum_k v_k^T R^-1 v_k + N/2 ln |R|,

R the (diagonal) measurement noise covariance. For any theta the R minimising J is the mean of
the residual squares per output, and J there is N/2 sum_j ln R_jj + N m / 2: R is re-estimated
from the residuals after every step of theta (the relaxation algorithm, ch. 6.4).

* The model is the filter's: core/flight_models.py's equations, the same parameter vector
  (``estimator.parameters``), and as unknowns besides the parameters the initial state (u v w p
  q r, ln G and its rate for the ratio model: with no process noise a state fixed at a wrong
  start would bias every parameter, and nothing would correct it) and, for the ratio model, the
  coefficients of ln G's rate, a quadratic spline of time (:func:`rate_basis`, RATE_SEGMENT). The initial roll and pitch
  are unknowns too where the IMU measures its orientation; where it does not they are held at
  the filter's start (``estimator.initial_estimate``, its prior sigma 1 deg): gravity alone,
  turning with a roll of 10 rad/s, gives the 2 s record of Table 1 a roll bound of 0.7 rad,
  and Gauss-Newton then crawls along that valley of sin(phi), correlated 0.98 with r. They are
  held at the smoother's estimate at t0 (:func:`start`: the filter's prior and the data), and
  their uncertainty is then not in the bounds.
* Integration: the filter's own prediction, classical RK4 with ``estimator.substeps`` steps per
  sample interval and the altitude interpolated as the filter does (the compiled
  ``kernels.ekf.propagate`` or the reference ``ContinuousDiscreteEKF.propagate``), so that the
  fit and the filter differ in nothing but the process noise and the use of the data.
* Sensitivities: that integrator's exact tangent Phi_k = dx_k/dx_{k-1} over the whole state,
  parameters included (their derivative is 0, the columns of df/dtheta are in the model's
  Jacobian), chained: dx_k/dx_0 = Phi_k ... Phi_1, the discrete form of dS/dt = F S + df/dtheta,
  and so the exact derivative of the simulated outputs: S_k = H_k dx_k/dx_0 with H the
  measurement Jacobian of the model (``measure``).
* A priori information (``estimator.output_error_prior``, on): the filter's initial estimate of
  the parameters and their P0 as pseudo-measurements (:class:`Prior`), so that the fit and the
  filter use the same information and the bounds are the posterior's. Off, the fit is the
  likelihood's alone, and the parameters the prior still informs (on Table 1, bias_ax: P0's
  0.1 m/s^2 against a bound of 0.027, and Cx, correlated -0.77 with it through a_x = G
  Cx/CN_alpha + bias_ax) spread by a few percent more than the filter's.
* Gauss-Newton (modified Newton-Raphson): M = sum S_k^T R^-1 S_k (plus the prior's
  information), step M^-1 times the score sum S_k^T R^-1 v_k (plus the prior's), halved while
  it does not lower J. Converged when the step left to take is below
  STEP_TOLERANCE of every unknown's Cramer-Rao bound (the minimum is nearer than anything the
  data can tell) and the last step lowered J by less than COST_TOLERANCE (a log-likelihood
  change, which a step of 0.014 bounds gives at the minimum: J rises by delta^2 / 2 there).
* Error bars: the Cramer-Rao bounds sqrt(diag M^-1) and the correlation matrix; and the
  covariance corrected for coloured residuals (Morelli & Klein 1997, J. Guidance 20(1)):
  M^-1 (sum_i sum_j S_i^T R^-1 Rvv(i-j) R^-1 S_j) M^-1, the residual autocorrelation Rvv(tau)
  = 1/N sum_k v_{k+tau} v_k^T estimated from the residuals over every lag. With white residuals
  it is M^-1 on average; model error colours the residuals and widens it.
* A fit is no good fit when the model cannot follow the flight, however well it converged: the
  residuals then exceed the measurement noise. With the model right and the noise as the
  filter assumes it (``estimator.measurement_sigma``, or the messages' covariances), N R_jj /
  sigma_j^2 is about chi-square(N) per output; an output above chi2.ppf(1 - 0.001/m, N) / N
  (a family false alarm of 0.1% over the m outputs) is named in ``unexplained``.

Plain numpy (+ the compiled propagation of core/kernels when that path runs), no ROS.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.stats import chi2

from . import montecarlo
from .case import Case, EstimatorConfig
from .ekf import ContinuousDiscreteEKF
from .errors import FAILURES
from .estimator import Estimator, Layout, Sample, flight_samples
from .flight_models import BIASES
from .kernels import wanted as compiled_wanted
from .smoother import smooth_records
from .truth import simulate

STEP_TOLERANCE = 0.01  # the Gauss-Newton step, in Cramer-Rao bounds, below which the fit has converged
COST_TOLERANCE = 1e-4  # ... with the last step's change of the ML cost (log-likelihood) below this
MAX_ITERATIONS = 50
FALSE_ALARM = 1e-3  # of naming an output whose residuals are within the assumed noise (all outputs)
WHITE_BAND = 1.96  # the residual autocorrelation's 95% band for white noise, in 1/sqrt(N)
# The ratio model's G = qbar S CN_alpha / m is exp(ln G) with ln G's rate a state: constant with no
# process noise, where the filter lets it wander (estimator.process_noise.ln_g_rate). A re-entry's
# ln G is curved (density and speed: d^2 ln G/dt^2 from -0.071 to -0.048 /s^2 over Table 1's flight,
# a 2% error in G from a straight line over 2 s), but smoothly: the fit takes the rate a quadratic
# spline of time (ln G a cubic one, C2) with a knot every RATE_SEGMENT s, its coefficients unknowns.
# A cubic's best error over a segment L is |d^4 ln G/dt^4| L^4 / 3072 (Chebyshev); Table 1's ln G
# (a cubic leaves 4e-5 over its 2 s, so |d^4 ln G/dt^4| ~ 8e-3 /s^4) is followed within 1e-4 (0.01%
# of G, a fifth of the 0.05% asked of Cm_alpha) for L up to 2.5 s. Every unknown more than ln G's
# shape needs costs the parameters correlated with G information (Cm_q, Cx, bias_ax).
RATE_SEGMENT = 2.0
HALVINGS = 20  # of a step that raised the cost, before the fit says it found no descent


class IdentificationError(ValueError):
    """A record the output-error fit cannot use, or a model it cannot simulate; the message says
    what and where."""


@dataclass
class Fit:
    """An output-error fit of one record: the unknowns (the model's whole initial state, in its
    state layout), their bounds, and the fit's statistics."""

    names: tuple  # model.state_names
    theta: np.ndarray  # the initial state estimated (state units, ratio coordinates), held ones as they were
    free: tuple  # the indices of the unknowns among names (the rest held)
    covariance: np.ndarray  # M^-1 over all states (0 where held)
    covariance_corrected: np.ndarray  # corrected for coloured residuals
    cost: float  # the ML cost at the estimate
    iterations: int
    converged: bool
    reason: str  # why it did not converge ('' if it did)
    knots: tuple  # s: the knots of the ratio model's d ln G/dt spline (:func:`rate_basis`)
    rate_coefficients: np.ndarray  # of that spline's basis beyond the rate at t0 (1/s)
    prior: bool  # the parameters' a priori information is in the cost and the bounds (:func:`fit`)
    history: list  # per iteration: (iteration, cost, cost drop, step in bounds, step fraction)
    outputs: tuple  # names of the measured outputs
    t: np.ndarray  # s since the first sample
    measured: np.ndarray  # (N, m) z
    predicted: np.ndarray  # (N, m) the model's outputs
    R: np.ndarray  # ML measurement noise variances per output
    noise: np.ndarray  # the variances the filter assumes per output
    layout: Layout = field(repr=False)  # the filter's Layout: where the parameters are

    @property
    def residuals(self) -> np.ndarray:
        return self.measured - self.predicted

    @property
    def crb(self) -> np.ndarray:
        """Cramer-Rao bounds, sqrt(diag M^-1), per state (0 where held)."""
        return np.sqrt(np.diag(self.covariance))

    @property
    def crb_corrected(self) -> np.ndarray:
        """The bounds corrected for coloured residuals."""
        return np.sqrt(np.diag(self.covariance_corrected))

    @property
    def rms(self) -> np.ndarray:
        """Residual RMS per output (the square root of the ML R)."""
        return np.sqrt(self.R)

    @property
    def excess(self) -> np.ndarray:
        """Per output, the ML noise variance over the one assumed."""
        return self.R / self.noise

    @property
    def unexplained(self) -> tuple[str, ...]:
        """The outputs whose residuals exceed the assumed noise beyond :func:`residual_limit`."""
        limit = residual_limit(len(self.t), len(self.outputs))
        return tuple(o for o, x in zip(self.outputs, self.excess) if x > limit)

    @property
    def r2(self) -> np.ndarray:
        """Per output, the fraction of the measured output's variance the model explains."""
        z = self.measured
        total = np.sum((z - z.mean(axis=0)) ** 2, axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            return 1.0 - np.sum(self.residuals**2, axis=0) / total

    @property
    def correlation(self) -> np.ndarray:
        """The correlation matrix of the estimated parameters (the filter's Layout)."""
        return self.layout.correlation(self.covariance)

    # The estimated parameters (the filter's Layout) in value units, as Estimate gives them.
    @property
    def parameter_names(self) -> tuple[str, ...]:
        return self.layout.names

    def _read(self, values):
        return tuple(float(values[i]) * abs(s) for i, s in zip(self.layout.index, self.layout.scales))

    @property
    def values(self) -> tuple[float, ...]:
        return tuple(float(self.theta[i]) * s for i, s in zip(self.layout.index, self.layout.scales))

    @property
    def sigmas(self) -> tuple[float, ...]:
        return self._read(self.crb)

    @property
    def sigmas_corrected(self) -> tuple[float, ...]:
        return self._read(self.crb_corrected)

    def ratios(self, values: Sequence[float]) -> tuple[float, ...]:
        """Each coefficient of ``values`` (value units) over the filter's CN_alpha, NaN for a bias."""
        cna = self.layout.cn_alpha
        return tuple(math.nan if n in BIASES else v / cna for n, v in zip(self.layout.names, values))


OUTPUTS = ("u", "v", "w", "p", "q", "r", "a_x", "a_y", "a_z", "phi", "theta")


def residual_limit(N: int, m: int) -> float:
    """The ML variance over the assumed one that an output of N samples exceeds with probability
    FALSE_ALARM / m when the model is right and the noise as assumed: chi2(N) / N."""
    return float(chi2.ppf(1.0 - FALSE_ALARM / m, N)) / N


def assumed_noise(cfg: EstimatorConfig, sim: Simulator) -> np.ndarray:
    """Per output, the measurement variance the filter takes: the samples' own (the mean of
    those given, ``Sample.variances``) where they carry them, else ``estimator.measurement_sigma``."""
    sigma = dict(
        u=cfg.sigma_velocity,
        v=cfg.sigma_velocity,
        w=cfg.sigma_velocity,
        p=cfg.sigma_rate,
        q=cfg.sigma_rate,
        r=cfg.sigma_rate,
        a_x=cfg.sigma_specific_force,
        a_y=cfg.sigma_specific_force,
        a_z=cfg.sigma_specific_force,
        phi=cfg.sigma_attitude,
        theta=cfg.sigma_attitude,
    )
    out = []
    for o in sim.outputs:
        j = OUTPUTS.index(o)
        given = [
            s.variances[j]
            for s in sim.samples
            if s.variances is not None
            and len(s.variances) > j
            and math.isfinite(s.variances[j])
            and s.variances[j] > 0.0
        ]
        out.append(float(np.mean(given)) if given else sigma[o] ** 2)
    return np.array(out)


class Simulator:
    """The model's outputs over a record and their sensitivities to its initial state."""

    def __init__(
        self, model: Any, samples: Sequence[Sample], substeps: int, sigma_attitude: float, compiled: bool | None = None
    ) -> None:
        if len(samples) < 2:
            raise IdentificationError(f"{len(samples)} sample(s): output error needs a record of two at least")
        self.model, self.samples = model, list(samples)
        self.substeps, self.sigma_attitude = int(substeps), sigma_attitude
        stamps = np.array([s.stamp for s in samples], dtype=np.int64)
        bad = np.flatnonzero(np.diff(stamps) <= 0)
        if bad.size:
            k = int(bad[0]) + 1
            raise IdentificationError(
                f"sample {k} (stamp {stamps[k]} ns) is not after the one before it "
                f"({stamps[k - 1]} ns): one run of a flight, in time order"
            )
        self.t = (stamps - stamps[0]) * 1e-9
        altitude = model.exo_name == "altitude"
        self.exo = np.array([s.altitude if altitude else 0.0 for s in samples], dtype=float)
        m: int | None = None
        for k, s in enumerate(samples):
            z = model.measured(s)
            if not all(map(math.isfinite, z)) or not math.isfinite(self.exo[k]):
                raise IdentificationError(f"sample {k} (stamp {s.stamp} ns): an input not finite: {z!r}")
            if m is None:
                m = len(z)
            elif len(z) != m:
                raise IdentificationError(
                    f"sample {k} (stamp {s.stamp} ns) measures {len(z)} outputs, the "
                    f"first {m}: the IMU's orientation in some samples only"
                )
        assert m is not None  # two samples at least
        first = 0 if model.velocity else 3
        self.outputs = OUTPUTS[first : first + m]
        self.m = m
        self.compiled = compiled_wanted(compiled)
        if self.compiled:
            from .kernels.ekf import OK, propagate
            from .kernels.models import pack

            self._kernel, self._ok = propagate, OK
            self._code, self._prm = pack(model)

    def _stepper(self, x0):
        """step(x, k) -> (x_k, Phi_k = dx_k/dx_{k-1}): the filter's prediction from sample k-1
        (at x) to sample k, for k = 1, 2, ... in turn."""
        n, t, exo = self.model.n_state, self.t, self.exo
        if self.compiled:
            ws, phi = np.zeros(5 * n + 8 * n * n), np.empty((n, n))

            def step(x, k):
                out = np.empty(n)
                status = self._kernel(
                    self._code,
                    self._prm,
                    self.substeps,
                    x,
                    t[k - 2] if k > 1 else 0.0,
                    t[k - 1],
                    exo[k - 2] if k > 1 else 0.0,
                    exo[k - 1],
                    t[k],
                    exo[k],
                    2 if k > 1 else 1,
                    out,
                    phi,
                    ws,
                )
                if status != self._ok:
                    raise IdentificationError(f"the simulated state left the model at t = {t[k]:.6g} s")
                return out, phi

            return step
        ekf = ContinuousDiscreteEKF(
            self.model, x0, np.eye(n), np.eye(self.model.n_meas), 0.0, exo[0], substeps=self.substeps
        )

        def step(x, k):
            try:
                x, phi = ekf.propagate(x.tolist(), t[k], exo[k])
            except ArithmeticError:  # errors.FAILURES' arithmetic half, as the fit's ValueError
                raise IdentificationError(f"the simulated state left the model at t = {t[k]:.6g} s") from None
            ekf._advance(t[k], exo[k])
            return np.array(x), phi

        return step

    def run(
        self, x0: Sequence[float] | np.ndarray, rate: tuple[int, np.ndarray, np.ndarray] | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z (N, m), y (N, m), S (N, m, n + J)): the measured outputs (angles taken the short way
        round from the prediction), the model's from x0 and their sensitivities to x0 and to the
        J coefficients of ``rate``, (state i, B (N, J), coefficients (J,)): state i stepped by
        B_k . coefficients at each sample k (the ratio model's d ln G/dt spline, :func:`rate_basis`)."""
        model, n, N = self.model, self.model.n_state, len(self.t)
        i, B, c = rate if rate is not None else (0, np.zeros((N, 0)), np.zeros(0))
        steps = B.dot(c)
        Z, Y, S = np.empty((N, self.m)), np.empty((N, self.m)), np.empty((N, self.m, n + B.shape[1]))
        D = np.zeros((n, n + B.shape[1]))  # dx_k / d(x0, coefficients)
        D[:, :n] = np.eye(n)
        x = np.array(x0, dtype=float)
        step = self._stepper(x)
        for k, sample in enumerate(self.samples):
            if k:
                x, phi = step(x, k)
                D = phi.dot(D)
                x[i] += steps[k]
                D[i, n:] += B[k]
            if not np.all(np.isfinite(x)):
                raise IdentificationError(f"the simulated state is not finite at t = {self.t[k]:.6g} s")
            try:
                z, h, H, _ = model.measure(x.tolist(), sample, self.sigma_attitude)
            except ArithmeticError:
                raise IdentificationError(f"the model's outputs are not defined at t = {self.t[k]:.6g} s") from None
            Z[k], Y[k], S[k] = z, h, H.dot(D)
        return Z, Y, S


def ml_cost(v: np.ndarray) -> tuple[float, np.ndarray]:
    """(J, R) of residuals v (N, m) at R's ML estimate, the mean residual square per output."""
    N, m = v.shape
    R = np.mean(v * v, axis=0)
    if not np.all(R > 0.0):
        j = int(np.argmin(R))
        raise IdentificationError(
            f"output {j} fitted exactly (residuals all 0): a noise-free output has no likelihood; leave it out"
        )
    return 0.5 * N * float(np.sum(np.log(R))) + 0.5 * N * m, R


def information(S: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """M = sum_k S_k^T R^-1 S_k and R^-1 S_k."""
    W = S / R[None, :, None]
    return np.einsum("kmi,kmj->ij", S, W), W


def invert(M: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """M^-1, or an IdentificationError naming what the record does not determine."""
    d = np.sqrt(np.diag(M))
    if not np.all(d > 0.0):
        raise IdentificationError(f"the record holds no information on {names[int(np.argmin(d))]}")
    scaled = M / np.outer(d, d)
    w, V = np.linalg.eigh(scaled)
    if not w[0] > 1e-12 * w[-1]:
        combo = ", ".join(f"{c:+.2f} {names[i]}" for i, c in enumerate(V[:, 0]) if abs(c) > 0.2)
        raise IdentificationError(
            f"the information matrix is singular (condition {w[-1] / max(w[0], 1e-300):.3g}): "
            f"the record does not determine {combo} apart"
        )
    return (V / w).dot(V.T) / np.outer(d, d)


def correlated_lags(v: np.ndarray, z: float = WHITE_BAND) -> list[int]:
    """Per output, the lags over which its residuals are correlated: up to the last before the
    first lag whose sample autocorrelation lies inside +-z/sqrt(N), where white residuals' fall
    with probability 95% (Bartlett: each is N(0, 1/N) for white noise). 0 for white residuals."""
    N = len(v)
    gamma0 = np.sum(v * v, axis=0)
    lags = []
    for j in range(v.shape[1]):
        rho = np.array([v[tau:, j].dot(v[: N - tau, j]) for tau in range(1, N)]) / gamma0[j]
        inside = np.flatnonzero(np.abs(rho) < z / math.sqrt(N))
        lags.append(int(inside[0]) if inside.size else N - 1)
    return lags


def coloured(W: np.ndarray, v: np.ndarray, Minv: np.ndarray) -> np.ndarray:
    """Morelli & Klein's covariance for coloured residuals: M^-1 (sum_i sum_j W_i^T Rvv(i-j) W_j)
    M^-1 with W_k = R^-1 S_k and Rvv(tau) = 1/N sum_k v_{k+tau} v_k^T, per output (the outputs'
    noises are independent, R diagonal), the lags tau < 0 the mirror of tau > 0.

    The sum runs over each output's :func:`correlated_lags`, not over all N: the fitted residuals
    are orthogonal to the sensitivities (the normal equations, sum W_k^T v_k = 0), so summed over
    every lag their sample autocorrelation cancels just the part of the score's variance that the
    bounds are made of (for white noise and a bias, all of it: the sum of a zero-mean series'
    autocovariances over all lags is 0), and the bounds come out too small (the Table 1 flight:
    NEES 20 for 7 parameters, where the raw bounds give 7.6). Over the lags the residuals show
    correlation at, white residuals get M^-1 back exactly, coloured ones their widening."""
    N = len(v)
    total = np.zeros_like(Minv)
    for j, last in enumerate(correlated_lags(v)):
        for tau in range(last + 1):
            r = v[tau:, j].dot(v[: N - tau, j]) / N
            c = r * W[tau:, j].T.dot(W[: N - tau, j])
            total += c if tau == 0 else c + c.T
    return Minv.dot(total).dot(Minv)


def start(
    cfg: EstimatorConfig,
    samples: Sequence[Sample],
    compiled: bool | None = None,
    initial_offset: Sequence[float] | None = None,
) -> Sequence[float]:
    """The filter's smoothed estimate of the whole state at the first sample: the filter over the
    record, then its RTS pass (:func:`smoothed_start`). Output error's cost is not convex in the
    parameters that set the motion's frequencies (Cm_alpha: a model that oscillates at another
    rate drifts out of phase, and a local minimum lies at each phase slip), so Gauss-Newton must
    start near the answer; the smoother's t0, conditioned on every sample, is the best start the
    data gives without the fit itself. ``initial_offset``: the filter's (``Estimator``)."""
    est = Estimator(cfg, initial_offset=initial_offset, compiled=compiled)
    est.add(samples[0])
    history = [first_record(est)]
    for _ in est.run(samples[1:], history=history):
        pass
    return smoothed_start(est.model, history)


def first_record(est: Estimator) -> tuple:
    """The smoother's record (x, P, x-, P-, Phi, Q) of the filter just started on its first
    sample, which ``Estimator.run`` gives none (it yields no estimate there)."""
    ekf = est.ekf
    assert ekf is not None  # started by the first sample
    return (ekf.x, ekf.P, ekf.x, ekf.P, np.eye(len(ekf.x)), ekf.Q_pred)


def smoothed_start(model: Any, history: Sequence[tuple]) -> Sequence[float]:
    """The whole state at the first of a run's records (:func:`first_record`, then Estimator.run's),
    smoothed, in the filter's coordinates: :func:`start`'s, and identify's from the run it
    estimates and smooths anyway (offline.Run.start)."""
    # Smoothed in ratio coordinates (smooth_records(model=...)): in the filter's, the product X_l's
    # dynamics, linearised at its first estimates, put Cl/CN_alpha at t0 16 sigma off, and the
    # IMU-alone fit started there found no information on u and w apart. The fit starts in the
    # filter's coordinates.
    xs, Ps = smooth_records(history, model=model)
    return model.internal(xs[0].tolist(), Ps[0])[0]


def held_states(model: Any, attitude_measured: bool) -> tuple[str, ...]:
    """The states output error holds at their start (see the module docstring): roll and pitch
    unless the IMU measures them."""
    return ("phi", "theta") if model.attitude and not attitude_measured else ()


def rate_basis(
    model: Any, t: Sequence[float] | np.ndarray, segment: float = RATE_SEGMENT
) -> tuple[int, np.ndarray, tuple[float, ...]] | None:
    """(state index, B (N, J), knots) of the ratio model's d ln G/dt beyond its value at t0, a
    quadratic spline of t (truncated powers s, s^2 and (s - j)_+^2 in s = t / ``segment``, C1 at
    the knots j ``segment``): its step from sample k-1 to k is B_k . coefficients. Knots only while
    a whole segment of the record follows (the last segment is the longest, up to two: a knot
    near the end would act on a few samples, which would not determine it); None for a model
    without ln G."""
    if "ln_g_rate" not in model.state_names:
        return None
    s = np.asarray(t, dtype=float) / segment
    knots = np.arange(1.0, np.floor(s[-1] + 1e-9))
    phi = np.column_stack([s, s * s] + [np.maximum(s - j, 0.0) ** 2 for j in knots])
    B = np.vstack([np.zeros((1, phi.shape[1])), np.diff(phi, axis=0)])
    return model.state_names.index("ln_g_rate"), B, tuple(float(j * segment) for j in knots)


class Prior:
    """The filter's a priori information on the estimated parameters as pseudo-measurements of the
    fit (Morelli & Klein, ch. 6, a priori information): its initial estimate and P0's block over
    them, in ratio coordinates y(theta), add 1/2 r^T P0^-1 r to the cost with r = y0 - y(theta),
    H^T P0^-1 H to the information (H = dy/dtheta) and H^T P0^-1 r to the score. The bounds are
    then the posterior's, as the filter's sigmas are; where the prior is what the truth was
    drawn from (``montecarlo --random-initial``), they are what the errors have."""

    def __init__(self, est: Estimator, sample: Sample, free: Sequence[int], extra: int) -> None:
        x0, P0, _ = est.initial(sample, offset=est.initial_offset)
        self.model, self.index, self.free, self.extra = est.model, list(est.layout.index), list(free), extra
        self.mean = np.asarray(x0, dtype=float)[self.index]
        self.inverse = np.linalg.inv(np.asarray(P0)[np.ix_(self.index, self.index)])

    def residual(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(r, H (p, unknowns)) at the filter-coordinate state ``theta``."""
        n = len(theta)
        y = np.asarray(self.model.reported(theta, np.zeros((n, n)))[0])
        H = np.zeros((len(self.index), len(self.free) + self.extra))
        H[:, : len(self.free)] = self.model.tangent(theta)[np.ix_(self.index, self.free)]
        return self.mean - y[self.index], H

    def cost(self, theta: np.ndarray) -> float:
        r = self.residual(theta)[0]
        return 0.5 * float(r.dot(self.inverse).dot(r))


def stopped(size: float, drop: float, iteration: int, max_iterations: int) -> tuple[bool, str] | None:
    """The convergence test of a fit's iteration (the module's docstring): (True, '') converged,
    (False, why) out of iterations, None to go on; ``size`` the step in Cramer-Rao bounds,
    ``drop`` the last step's change of the cost."""
    if size < STEP_TOLERANCE and drop < COST_TOLERANCE:
        return True, ""
    if iteration == max_iterations:
        return False, (
            f"not converged in {max_iterations} iterations: the last step was {size:.3g} bounds and "
            f"lowered the cost by {drop:.3g}"
        )
    return None


def descend(evaluate: Any, cost: float, failures: tuple[type[Exception], ...]) -> tuple[float, float, Any] | None:
    """Step halving: (fraction, its cost, its result) of the first fraction 1, 1/2, ... (HALVINGS
    halvings) whose ``evaluate(fraction)`` -> (cost, result) is not above ``cost`` (one raising
    ``failures`` counts as infinite); None if none is (no descent)."""
    fraction = 1.0
    for _ in range(HALVINGS + 1):
        try:
            trial_cost, result = evaluate(fraction)
        except failures:
            trial_cost, result = math.inf, None
        if trial_cost <= cost:
            return fraction, trial_cost, result
        fraction *= 0.5
    return None


def fit(
    cfg: EstimatorConfig,
    samples: Sequence[Sample],
    x0: Sequence[float] | None = None,
    compiled: bool | None = None,
    max_iterations: int = MAX_ITERATIONS,
    initial_offset: Sequence[float] | None = None,
) -> Fit:
    """The output-error fit of one run's ``samples`` with the flight-form model of ``cfg``.

    ``x0``: the starting guess of the whole initial state (the model's state layout, in the
    filter's coordinates: flight_models.PRODUCTS); default :func:`start`. With
    ``estimator.output_error_prior`` the filter's a priori information on the parameters is in
    the cost (:class:`Prior`): the filter is Bayesian, and a fit without it compares a
    posterior with a likelihood alone. ``initial_offset``: the filter's (``Estimator``), for
    the start and the prior. A fit that does not converge returns with ``converged`` False and
    the ``reason``; a record or model it cannot use raises IdentificationError.
    """
    if cfg.form != "flight":
        raise IdentificationError(f"estimator.form {cfg.form!r}: output error fits the flight-form models")
    est = Estimator(cfg, initial_offset=initial_offset, compiled=False)
    model = est.model
    sim = Simulator(model, samples, cfg.substeps, cfg.sigma_attitude, compiled)
    if x0 is None:
        x0 = start(cfg, samples, compiled, initial_offset)
    theta = np.array(x0, dtype=float)
    if theta.shape != (model.n_state,) or not np.all(np.isfinite(theta)):
        raise IdentificationError(
            f"initial guess {list(x0)!r}: {model.n_state} finite values ({', '.join(model.state_names)})"
        )
    held = held_states(model, "phi" in sim.outputs)
    n = model.n_state
    free = [i for i, name in enumerate(model.state_names) if name not in held]
    rate = rate_basis(model, sim.t)
    extra = 0 if rate is None else rate[1].shape[1]
    columns = free + list(range(n, n + extra))
    names = [model.state_names[i] for i in free] + [f"ln_g_rate spline coefficient {j + 1}" for j in range(extra)]
    if sim.m * len(samples) <= len(names):
        raise IdentificationError(f"{len(samples)} samples of {sim.m} outputs cannot determine {len(names)} unknowns")
    prior = Prior(est, samples[0], free, extra) if cfg.output_error_prior else None

    def outputs(x, coefficients):
        z, y, sens = sim.run(x, None if rate is None else (rate[0], rate[1], coefficients))
        return z, y, sens[:, :, columns]

    def total(v, x):
        """The cost (with the prior's term) and the ML R of residuals v at the state x."""
        cost, R = ml_cost(v)
        return cost + (prior.cost(x) if prior is not None else 0.0), R

    coefficients = np.zeros(extra)
    Z, Y, S = outputs(theta, coefficients)
    v = Z - Y
    cost, R = total(v, theta)
    history, drop, converged, reason = [], math.inf, False, ""
    iteration = 0
    f = len(free)
    while True:
        M, W = information(S, R)
        score = np.einsum("kmi,km->i", W, v)
        if prior is not None:
            r, H = prior.residual(theta)
            prior_information = H.T.dot(prior.inverse).dot(H)
            M, score = M + prior_information, score + H.T.dot(prior.inverse).dot(r)
        Minv = invert(M, names)
        crb = np.sqrt(np.diag(Minv))
        step = Minv.dot(score)
        size = float(np.max(np.abs(step) / crb))
        verdict = stopped(size, drop, iteration, max_iterations)
        if verdict is not None:
            converged, reason = verdict
            break
        iteration += 1

        def evaluate(fraction, theta=theta, step=step, coefficients=coefficients):
            trial, trial_coefficients = theta.copy(), coefficients + fraction * step[f:]
            trial[free] += fraction * step[:f]
            Zt, Yt, St = outputs(trial, trial_coefficients)
            vt = Zt - Yt
            cost_t, R_t = total(vt, trial)
            return cost_t, (trial, trial_coefficients, Zt, Yt, St, vt, R_t)

        found = descend(evaluate, cost, (IdentificationError,))
        if found is None:
            reason = (
                f"no descent at iteration {iteration}: the Gauss-Newton step ({size:.3g} bounds), halved "
                f"{HALVINGS} times, never lowered the cost {cost:.6g}"
            )
            break
        fraction, cost_t, (trial, coefficients, Z, Y, S, v, R) = found
        drop = cost - cost_t
        theta, cost = trial, cost_t
        history.append((iteration, cost, drop, size * fraction, fraction))
    cov, cov_corrected = np.zeros((n, n)), np.zeros((n, n))
    corrected = coloured(W, v, Minv)
    if prior is not None:  # the prior's pseudo-measurements: white, their own noise P0
        corrected += Minv.dot(prior_information).dot(Minv)
    cov[np.ix_(free, free)] = Minv[:f, :f]
    cov_corrected[np.ix_(free, free)] = corrected[:f, :f]
    # Reported in ratio coordinates, as the filter's estimates (flight_models.PRODUCTS).
    (theta, cov), cov_corrected = model.reported(theta, cov), model.reported(theta, cov_corrected)[1]
    return Fit(
        names=model.state_names,
        theta=theta,
        free=tuple(free),
        covariance=cov,
        covariance_corrected=cov_corrected,
        cost=cost,
        iterations=iteration,
        converged=converged,
        reason=reason,
        history=history,
        knots=() if rate is None else rate[2],
        rate_coefficients=coefficients,
        prior=prior is not None,
        outputs=sim.outputs,
        t=sim.t,
        measured=Z,
        predicted=Y,
        R=R,
        noise=assumed_noise(cfg, sim),
        layout=est.layout,
    )


def run_columns(model: str, names: Iterable[str]) -> tuple[str, ...]:
    """identify_runs.csv's columns (``montecarlo --method output-error``): the run, the NEES of the
    parameter vector against the raw and the corrected covariance, then for each estimated
    parameter P its fit, raw and corrected bounds and truth, and for a coefficient the
    same of its ratio over CN_alpha (the ratio model's state, judged against the true ratio)."""
    out: tuple[str, ...] = (
        "run",
        "seed",
        "model",
        "iterations",
        "converged",
        "reason",
        "unexplained",
        "nees",
        "nees_corrected",
        "nees_dof",
    )
    for p in names:
        out += (p, p + "_crb", p + "_crb_corrected", p + "_true")
        if p not in BIASES:
            out += (p + "_ratio", p + "_ratio_crb", p + "_ratio_crb_corrected", p + "_ratio_true")
    return out


def run_one(
    case: Case, cfg: EstimatorConfig, seed: int, random_initial: bool = False, fitter: Any = None
) -> dict[str, Any]:
    """Fly noise seed ``seed`` (truth.simulate, as montecarlo.run_one does) and fit it: one row of
    :func:`run_columns`. ``random_initial``: the filter that gives the fit its start (:func:`start`)
    starts at the truth plus montecarlo's draw from P0 for that seed. A fit that cannot be made
    is a row with ``converged`` 0 and the reason, its values empty. ``fitter(cfg, samples,
    offset)``: another method's Fit of the same parameters (core/filter_error.fit_run), the
    filter's offset given; default this module's, from :func:`start`."""
    flight = simulate(replace(case, seed=seed))
    samples = flight_samples(flight)
    est = Estimator(cfg)
    offset = montecarlo.initial_offset(est, flight, samples[0], seed + 1_000_000) if random_initial else None
    row = dict.fromkeys(run_columns(cfg.model, est.layout.names))
    row.update(run=seed, seed=seed, model=cfg.model)
    try:
        fit_ = fit(cfg, samples, initial_offset=offset) if fitter is None else fitter(cfg, samples, offset)
    except FAILURES as error:
        row.update(converged=0, reason=f"{type(error).__name__}: {' '.join(str(error).split())}")
        return row
    true = montecarlo.true_values(flight)
    cna, true_cna = cfg.cn_alpha, float(true["cn_alpha"][0])
    idx = list(fit_.layout.index)
    miss = fit_.theta[idx] - np.array(
        [
            float(true[p][0]) / true_cna if montecarlo.is_ratio(cfg.model, p) else float(true[p][0]) / s
            for p, s in zip(fit_.parameter_names, fit_.layout.scales)
        ]
    )
    nees = [
        float(miss.dot(np.linalg.solve(c[np.ix_(idx, idx)], miss)))
        for c in (fit_.covariance, fit_.covariance_corrected)
    ]
    row.update(
        iterations=fit_.iterations,
        converged=int(fit_.converged),
        reason=fit_.reason,
        unexplained=" ".join(fit_.unexplained),
        nees=nees[0],
        nees_corrected=nees[1],
        nees_dof=len(idx),
    )
    for p, v, s, sc in zip(fit_.parameter_names, fit_.values, fit_.sigmas, fit_.sigmas_corrected):
        t = float(true[p][0])
        row.update({p: v, p + "_crb": s, p + "_crb_corrected": sc, p + "_true": t})
        if p not in BIASES:
            row.update(
                {
                    p + "_ratio": v / cna,
                    p + "_ratio_crb": s / cna,
                    p + "_ratio_crb_corrected": sc / cna,
                    p + "_ratio_true": t / true_cna,
                }
            )
    return row


def run_chunk(
    case: Case, cfg: EstimatorConfig, first: int, stop: int, random_initial: bool, fitter: Any = None
) -> tuple[tuple[str, ...], list[tuple[Any, ...]]]:
    """:func:`run_one` for seeds first..stop-1 (one Dask task): (keys, [values of a row])."""
    rows = [run_one(case, cfg, seed, random_initial, fitter) for seed in range(first, stop)]
    keys = tuple(rows[0]) if rows else ()
    return keys, [tuple(r[k] for k in keys) for r in rows]


SUMMARY_COLUMNS = (
    "parameter",
    "judged",
    "n",
    "error_mean",
    "error_sd",
    "crb_mean",
    "crb_corrected_mean",
    "nees",
    "nees_corrected",
    "nees_lo",
    "nees_hi",
    "nees_in_band",
    "nees_corrected_in_band",
)


def summarize(rows: Sequence[dict[str, Any]], model: str) -> list[dict[str, Any]]:
    """identify_summary.csv's rows: per estimated parameter, over the runs that converged, the
    mean and sd of its error, its mean bounds and the mean NEES against the raw and the corrected
    bounds with the two-sided 95% band for that many runs (montecarlo.band); then the parameter
    vector's NEES (``parameter`` 'vector'). A parameter is judged as the model estimates it
    (montecarlo.is_ratio: the ratio model's coefficients as ratios over CN_alpha)."""
    band, is_ratio = montecarlo.band, montecarlo.is_ratio
    done = [r for r in rows if r["converged"] == 1]
    out: list[dict[str, Any]] = []
    if not done:
        return out
    n = len(done)
    names = [k for k in done[0] if k + "_crb" in done[0] and not k.endswith("_ratio")]
    for p in names:
        key = p + "_ratio" if is_ratio(model, p) else p
        e = np.array([r[key] - r[key + "_true"] for r in done])
        s = np.array([r[key + "_crb"] for r in done])
        sc = np.array([r[key + "_crb_corrected"] for r in done])
        out.append(
            dict(
                parameter=p,
                judged=key,
                n=n,
                error_mean=float(e.mean()),
                error_sd=float(e.std(ddof=1)) if n > 1 else math.nan,
                crb_mean=float(s.mean()),
                crb_corrected_mean=float(sc.mean()),
                **_nees_cells(np.mean((e / s) ** 2), np.mean((e / sc) ** 2), band(n, n)),
            )
        )
    dof = done[0]["nees_dof"]
    out.append(
        dict(
            parameter="vector",
            judged=f"{dof} parameters",
            n=n,
            **_nees_cells(
                np.mean([r["nees"] for r in done]), np.mean([r["nees_corrected"] for r in done]), band(n, n * dof)
            ),
        )
    )
    return out


def _nees_cells(raw, corrected, limits):
    lo, hi = limits
    return dict(
        nees=float(raw),
        nees_corrected=float(corrected),
        nees_lo=lo,
        nees_hi=hi,
        nees_in_band=int(lo <= raw <= hi),
        nees_corrected_in_band=int(lo <= corrected <= hi),
    )
