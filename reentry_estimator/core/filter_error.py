"""Post-flight identification by filter error: maximum likelihood with process noise in the model.

Output error (core/output_error.py) integrates the model with no process noise, so a flight the
deterministic model cannot follow (coefficients moving with Mach, a density law that is not the
air's) leaves its error in the residuals: they are coloured and the fit is biased. The
filter-error method (Jategaonkar, *Flight Vehicle System Identification*, ch. 5; Maine & Iliff,
NASA RP-1168) filters the states instead, so that the process noise absorbs what the model leaves
out, and fits the parameters to the filter's innovations nu_k, whose covariance is the filter's
S_k. The negative log-likelihood of the record is

    J(theta) = 1/2 sum_k (nu_k^T S_k^-1 nu_k + ln det S_k),

both nu_k and S_k functions of theta through the filter.

* The unknowns are the parameter vector of the filter (``estimator.parameters``, the same
  coefficients in the same coordinates: the ratio model's ratios over CN_alpha), held constant
  within a pass: the project's own filter (:class:`Estimator`) runs with each parameter's prior
  at theta, no process noise and a prior sigma of HELD_SIGMA of the configured one (the filter
  takes a positive definite P0 only), so its gain moves it by some HELD_SIGMA prior sigmas over
  a record: nothing beside a bound or the difference step. The dynamic
  states start as the filter starts them (from the first sample or ``estimator.initial_estimate``,
  with P0), their process noise Q and the measurement noise R the configuration's. The first
  sample's rows start or update the states and are not in J: it is the likelihood of the rest
  given the first. The jump gate is off (every sample counts, as in output error).
  The ratio model carries Cl as its ratio here, not as its product with G
  (flight_models.PRODUCTS, :func:`held_model`): a held product follows G only to first order
  in each update, and the gyros' updates moved the ratio by a prior sigma over Table 1's record.
* Sensitivities: central differences of the filtered innovations (and of S), each parameter
  stepped by FD_STEP of its Cramer-Rao bound at the last iterate (FIRST_STEP of its prior sigma
  before there is one): Jategaonkar's FEM perturbs each parameter and runs the filter again. A
  step of the prior's size is not small: Cl's prior sigma is 25 of its bounds on Table 1's
  flight, over which the innovations are not linear in it, and its gradient came out of the wrong
  sign there. The gradient of J is exact to that difference (the S terms included); the
  information matrix M = sum dnu_k^T S_k^-1 dnu_k (Gauss-Newton, modified Newton-Raphson: the
  second derivatives of nu left out) gives the step -M^-1 grad J, halved while it does not lower
  J, and the Cramer-Rao bounds sqrt(diag M^-1).
* In whitened form (nu~_k = L_k^-1 nu_k, S_k = L_k L_k^T) the innovations are output error's
  residuals with R = I, so output_error's information, inversion, coloured-residual correction
  (Morelli & Klein) and convergence test apply as they are; the correction then measures how far
  the innovations are from the white sequence a right filter gives.
* NO GOOD FIT: for a right filter nu_kj / sqrt(S_kjj) is N(0, 1) and independent over k, so
  mean_k nu_kj^2 / S_kjj is chi2(N)/N per output, and the same limit as output error's names the
  outputs that exceed it (:attr:`FilterFit.excess`).

Plain numpy (+ the compiled filter of core/kernels when that path runs), no ROS.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from . import output_error as oe
from .case import PROCESS_NOISE, EstimatorConfig
from .ekf import FilterError
from .estimator import Estimator, Sample
from .flight_models import COEFFICIENTS, P_PRODUCT
from .kernels import wanted as compiled_wanted

FD_STEP = 0.01  # the central difference's step, in Cramer-Rao bounds of the parameter ...
FIRST_STEP = 1e-5  # ... and in prior sigmas at the first iterate, where no bound is known yet
HELD_SIGMA = 1e-9  # a held parameter's prior sigma, in its configured prior sigmas


@dataclass
class FilterFit(oe.Fit):
    """A filter-error fit: output error's Fit with the innovations as residuals (``measured`` the
    measurements from the second sample on, ``predicted`` the filter's predictions of them) and
    their covariances S (N, m, m) from the filter."""

    S: np.ndarray = field(repr=False)

    @property
    def excess(self) -> np.ndarray:
        """Per output, the mean normalised innovation square nu_kj^2 / S_kjj: chi2(N)/N when the
        filter is right."""
        v = self.residuals
        return np.mean(v * v / np.diagonal(self.S, axis1=1, axis2=2), axis=0)


def held_config(cfg: EstimatorConfig) -> EstimatorConfig:
    """``cfg`` with every parameter held where its prior puts it (prior sigma HELD_SIGMA of its
    own, no process noise) and the jump gate off."""
    q = [0.0 if name in COEFFICIENTS else v for name, v in zip(PROCESS_NOISE, cfg.process_noise)]
    return replace(
        cfg,
        sigma0_cl=cfg.sigma0_cl * HELD_SIGMA,
        sigma0_cm_alpha=cfg.sigma0_cm_alpha * HELD_SIGMA,
        sigma0_priors=tuple(s * HELD_SIGMA for s in cfg.sigma0_priors),
        sigma0_bias=cfg.sigma0_bias * HELD_SIGMA,
        bias_noise=0.0,
        process_noise=tuple(q),
        jump_false_alarm=0.0,
    )


def held_model(model: Any) -> Any:
    """``model`` with every coefficient a ratio state (no product with G: flight_models.PRODUCTS).
    The product keeps the filter consistent where Cl is estimated; held, its ratio is a constant
    state, and the product would not hold it (see the module docstring)."""
    if not getattr(model, "products", ()):
        return model
    held = copy.copy(model)
    held.products = ()
    held.prm = list(model.prm)
    held.prm[P_PRODUCT : P_PRODUCT + len(COEFFICIENTS)] = [0.0] * len(COEFFICIENTS)
    return held


class Innovations:
    """The filter's innovations over a record at given parameters (:meth:`run`)."""

    def __init__(
        self,
        cfg: EstimatorConfig,
        samples: Sequence[Sample],
        initial_offset: Sequence[float] | None = None,
        compiled: bool | None = None,
    ) -> None:
        if cfg.form != "flight":
            raise oe.IdentificationError(f"estimator.form {cfg.form!r}: filter error fits the flight-form models")
        if len(samples) < 2:
            raise oe.IdentificationError(f"{len(samples)} sample(s): filter error needs a record of two at least")
        self.cfg, self.samples, self.compiled = held_config(cfg), list(samples), compiled
        est = Estimator(self.cfg, compiled=False)
        self.model, self.layout, self.parameter0 = held_model(est.model), est.layout, np.array(est.parameter0)
        # The record's checks and its outputs' names, as output error's.
        self.sim = oe.Simulator(self.model, self.samples, cfg.substeps, cfg.sigma_attitude, compiled=False)
        offset = np.zeros(self.model.n_state) if initial_offset is None else np.array(initial_offset, dtype=float)
        if offset.shape != (self.model.n_state,):
            raise oe.IdentificationError(f"initial offset of {offset.size} values: {self.model.n_state} states")
        self.offset = offset
        # Each sample's measured values as the measurement takes them (model.measure's inputs).
        self.z_in = [np.array(self.model.measured(s), dtype=float) for s in self.samples[1:]]
        self.n_att = [2 if self.model.attitude and s.attitude is not None else 0 for s in self.samples[1:]]
        self.kernel = None
        if compiled_wanted(compiled):
            from .kernels.models import measure, pack

            self.kernel, (self.code, self.prm) = measure, pack(self.model)

    def measure(self, k: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z, h, H) of sample k + 1 at the filter's x: the model's measurement (compiled where the
        filter is)."""
        sample = self.samples[k + 1]
        if self.kernel is None:
            z, h, H, _ = self.model.measure(x.tolist(), sample, self.cfg.sigma_attitude)
            return np.asarray(z), h, H
        m = len(self.z_in[k])
        z, h, H = np.empty(m), np.empty(m), np.empty((m, self.model.n_state))
        if not self.kernel(self.code, self.prm, x, sample.altitude, self.z_in[k], self.n_att[k], z, h, H):
            self.model.measure(x.tolist(), sample, self.cfg.sigma_attitude)  # raises what the model rejects
            h[:] = math.nan
        return z, h, H

    def run(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z (N-1, m), nu (N-1, m), S (N-1, m, m)) of samples 1.. with the parameters at ``theta``
        (state units): the filter's own innovations, z - h(x-), and their covariances
        H P- H^T + R, from its records. A filter that fails raises FilterError."""
        offset = self.offset.copy()
        idx = list(self.layout.index)
        offset[idx] = theta - self.parameter0
        est = Estimator(self.cfg, initial_offset=offset, compiled=self.compiled)
        est.model = self.model
        est.add(self.samples[0])
        ekf = est.ekf
        assert ekf is not None  # started by the first sample
        r = ekf.R.diagonal().copy()
        history: list = []
        for _ in est.run(self.samples[1:], history=history):
            pass
        if len(history) != len(self.samples) - 1:
            raise oe.IdentificationError(
                f"the filter rejected {len(self.samples) - 1 - len(history)} sample(s) ({est.last_rejection}): "
                f"filter error needs every sample"
            )
        N, m = len(history), self.sim.m
        Z, V, H = np.empty((N, m)), np.empty((N, m)), np.empty((N, m, self.model.n_state))
        R = np.empty((N, m))
        R[:, len(r) :] = self.cfg.sigma_attitude**2  # the orientation's rows, where the IMU gives one
        ekf.R = np.diag(r)  # R as the filter had it at each sample: the variances the samples brought
        for k, (sample, record) in enumerate(zip(self.samples[1:], history)):
            variances = est._variances(sample)
            if variances is not None:
                ekf._set_variances(variances)
            R[k, : len(r)] = ekf.R.diagonal()
            z, h, H[k] = self.measure(k, np.asarray(record[2], dtype=float))
            Z[k], V[k] = z, z - h
        S = H @ np.array([record[3] for record in history]) @ H.transpose(0, 2, 1)
        S[:, range(m), range(m)] += R
        if not np.all(np.isfinite(V)) or not np.all(np.isfinite(S)):
            raise FilterError("a value not finite in the innovations", float(self.sim.t[-1]))
        return Z, V, S


def cost(V: np.ndarray, S: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(J, L, whitened nu): J = 1/2 sum(nu^T S^-1 nu + ln det S), L the Cholesky factors of S."""
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        raise oe.IdentificationError("an innovation covariance is not positive definite") from None
    w = np.linalg.solve(L, V[:, :, None])[:, :, 0]
    logdet = 2.0 * np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)))
    return 0.5 * (float(np.sum(w * w)) + float(logdet)), L, w


def sensitivities(inn: Innovations, theta: np.ndarray, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(dnu/dtheta (N, m, p), dS/dtheta (N, m, m, p)) by central differences of step ``steps``."""
    dV, dS = [], []
    for j, h in enumerate(steps):
        e = np.zeros_like(theta)
        e[j] = h
        _, Vp, Sp = inn.run(theta + e)
        _, Vm, Sm = inn.run(theta - e)
        dV.append((Vp - Vm) / (2.0 * h))
        dS.append((Sp - Sm) / (2.0 * h))
    return np.stack(dV, axis=-1), np.stack(dS, axis=-1)


def gradient(V: np.ndarray, S: np.ndarray, dV: np.ndarray, dS: np.ndarray) -> np.ndarray:
    """dJ/dtheta: sum_k nu^T S^-1 dnu - 1/2 nu^T S^-1 dS S^-1 nu + 1/2 tr(S^-1 dS)."""
    Sinv = np.linalg.inv(S)
    a = np.einsum("kij,kj->ki", Sinv, V)  # S^-1 nu
    return (
        np.einsum("ki,kip->p", a, dV)
        - 0.5 * np.einsum("ki,kijp,kj->p", a, dS, a)
        + 0.5 * np.einsum("kij,kjip->p", Sinv, dS)
    )


def fit(
    cfg: EstimatorConfig,
    samples: Sequence[Sample],
    theta0: Sequence[float] | np.ndarray | None = None,
    initial_offset: Sequence[float] | None = None,
    compiled: bool | None = None,
    max_iterations: int = oe.MAX_ITERATIONS,
) -> FilterFit:
    """The filter-error fit of one run's ``samples`` with the flight-form model of ``cfg``.

    ``theta0``: the parameters to start from (state units, the filter's Layout); default the
    filter's final estimate over the record (started with ``initial_offset``, as montecarlo's
    draw). ``initial_offset``: the filter's, in the model's state layout; its dynamic states
    start every pass. A fit that does not converge returns with ``converged`` False and the
    ``reason``; a record or model it cannot use raises IdentificationError."""
    inn = Innovations(cfg, samples, initial_offset, compiled)
    layout, model = inn.layout, inn.model
    idx = list(layout.index)
    if theta0 is None:
        est = Estimator(cfg, initial_offset=initial_offset, compiled=compiled)
        last = None
        for e in est.run(samples):
            last = e if e is not None else last
        if last is None:
            raise oe.IdentificationError("the filter gave no estimate to start from")
        theta0 = np.asarray(last.x)[idx]
    theta = np.array(theta0, dtype=float)
    if theta.shape != (len(idx),) or not np.all(np.isfinite(theta)):
        raise oe.IdentificationError(
            f"initial parameters {theta.tolist()!r}: {len(idx)} finite values ({', '.join(layout.names)})"
        )
    steps = FIRST_STEP * np.array(Estimator(cfg, compiled=False).parameter_sigma0)
    names = list(layout.names)
    try:
        Z, V, S = inn.run(theta)
    except FilterError as error:
        raise oe.IdentificationError(f"the filter failed at the starting parameters: {error}") from None
    J, L, w = cost(V, S)
    history, drop, converged, reason, iteration = [], math.inf, False, "", 0
    while True:
        dV, dS = sensitivities(inn, theta, steps)
        sens = -np.linalg.solve(L, dV)  # the whitened predictions' sensitivities
        M, W = oe.information(sens, np.ones(V.shape[1]))
        Minv = oe.invert(M, names)
        crb = np.sqrt(np.diag(Minv))
        steps = FD_STEP * crb
        step = -Minv.dot(gradient(V, S, dV, dS))
        size = float(np.max(np.abs(step) / crb))
        verdict = oe.stopped(size, drop, iteration, max_iterations)
        if verdict is not None:
            converged, reason = verdict
            break
        iteration += 1

        def evaluate(fraction, theta=theta, step=step):
            trial = theta + fraction * step
            Zt, Vt, St = inn.run(trial)
            J_t, L_t, w_t = cost(Vt, St)
            return J_t, (trial, Zt, Vt, St, L_t, w_t)

        found = oe.descend(evaluate, J, (FilterError, oe.IdentificationError))
        if found is None:
            reason = (
                f"no descent at iteration {iteration}: the modified Newton-Raphson step ({size:.3g} bounds), "
                f"halved {oe.HALVINGS} times, never lowered the cost {J:.6g}"
            )
            break
        fraction, J_t, (theta, Z, V, S, L, w) = found
        drop, J = J - J_t, J_t
        history.append((iteration, J, drop, size * fraction, fraction))
    n = model.n_state
    cov, cov_corrected = np.zeros((n, n)), np.zeros((n, n))
    cov[np.ix_(idx, idx)] = Minv
    cov_corrected[np.ix_(idx, idx)] = oe.coloured(W, w, Minv)
    x = np.zeros(n)
    x[idx] = theta
    return FilterFit(
        names=model.state_names,
        theta=x,
        free=tuple(idx),
        covariance=cov,
        covariance_corrected=cov_corrected,
        cost=J,
        iterations=iteration,
        converged=converged,
        reason=reason,
        knots=(),
        rate_coefficients=np.zeros(0),
        prior=False,
        history=history,
        outputs=inn.sim.outputs,
        t=inn.sim.t[1:],
        measured=Z,
        predicted=Z - V,
        R=np.mean(V * V, axis=0),
        noise=np.mean(np.diagonal(S, axis1=1, axis2=2), axis=0),
        layout=layout,
        S=S,
    )


def fit_run(cfg: EstimatorConfig, samples: Sequence[Sample], initial_offset: Sequence[float] | None) -> FilterFit:
    """output_error.run_one's fitter: the filter-error fit started as the filter is."""
    return fit(cfg, samples, initial_offset=initial_offset)
