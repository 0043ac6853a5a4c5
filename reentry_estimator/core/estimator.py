"""The estimation pipeline for one flight: samples in, coefficient estimates out.

It joins the model, the EKF and the convergence monitor, so the offline CLI, the paper's
tables and the ROS estimator node all run exactly the same arithmetic on the same samples.
"""

import math
from dataclasses import dataclass

import numpy as np

from .convergence import ConvergenceMonitor
from .ekf import ContinuousDiscreteEKF
from .models import make_model


@dataclass(frozen=True)
class Sample:
    """All inputs of one sample time: measured u v w p q r, A, and altitude (SI)."""
    t: float
    measured: tuple
    lateral_acceleration: float
    altitude: float


@dataclass(slots=True)
class Estimate:
    """The filter's output after one sample."""
    t: float
    k: int
    state: tuple              # u v w p q r
    parameters: tuple         # as estimated: (Cl, Cm_alpha) or (Cl/CN_alpha, Cm_alpha/CN_alpha)
    parameter_sigmas: tuple
    coefficients: tuple       # (Cl, Cm_alpha) implied
    coefficient_sigmas: tuple
    eps: tuple                # gain-innovation product of the two parameters
    convergence_index: float  # running mean of |eps| / sigma_0 of the monitored parameter
    converged: bool


def flight_samples(flight):
    """The samples a simulated flight yields, in time order."""
    return [Sample(float(t), tuple(m), float(a), float(h)) for t, m, a, h in
            zip(flight.t, flight.measured.tolist(), flight.lateral_acceleration, flight.altitude)]


class Estimator:
    """Initialised by the first sample (the filter's t0 and interpolation anchor), stepped by the rest."""

    def __init__(self, cfg, initial_state=None):
        self.cfg = cfg
        self.model = make_model(cfg)
        self.initial_state = None if initial_state is None else tuple(float(v) for v in initial_state)
        self.ekf = None
        self.monitor = None
        scale = self.model.parameter_scale
        self.parameter0 = (cfg.cl0 / scale, cfg.cm_alpha0 / scale)
        self.parameter_sigma0 = (cfg.sigma0_cl / scale, cfg.sigma0_cm_alpha / scale)

    def _exo(self, sample):
        return sample.altitude if self.model.exo_name == "altitude" else sample.lateral_acceleration

    def start(self, sample):
        cfg = self.cfg
        state = self.initial_state if self.initial_state is not None else tuple(sample.measured)
        x0 = list(state) + list(self.parameter0)
        P0 = np.diag(np.square(list(cfg.sigma0_state) + list(self.parameter_sigma0)))
        R = np.diag(np.square([cfg.sigma_velocity] * 3 + [cfg.sigma_rate] * 3))
        Q = [cfg.process_noise_state] * 6 + [cfg.process_noise_parameter * s for s in self.parameter_sigma0]
        self.ekf = ContinuousDiscreteEKF(self.model, x0, P0, R, sample.t, self._exo(sample),
                                         Q=Q, substeps=cfg.substeps)
        self.monitor = ConvergenceMonitor(cfg.convergence_window, cfg.convergence_threshold,
                                          self.parameter_sigma0[1])

    def add(self, sample):
        """Consume one sample; returns the new Estimate, or None for the first (initialising) one."""
        if self.ekf is None:
            if not all(math.isfinite(v) for v in (sample.t, self._exo(sample), *sample.measured)):
                raise ValueError(f"non-finite first sample at t = {sample.t!r}")
            self.start(sample)
            return None
        ekf = self.ekf
        ekf.step(sample.t, sample.measured, self._exo(sample))
        self.monitor.update(ekf.eps[7])
        return self.estimate()

    def estimate(self):
        ekf, scale = self.ekf, self.model.parameter_scale
        params = (ekf.x[6], ekf.x[7])
        sigmas = (math.sqrt(ekf.P[6, 6]), math.sqrt(ekf.P[7, 7]))
        return Estimate(t=ekf.t, k=ekf.k, state=tuple(ekf.x[:6]), parameters=params,
                        parameter_sigmas=sigmas,
                        coefficients=(params[0] * scale, params[1] * scale),
                        coefficient_sigmas=(sigmas[0] * scale, sigmas[1] * scale),
                        eps=(float(ekf.eps[6]), float(ekf.eps[7])),
                        convergence_index=self.monitor.mean, converged=self.monitor.converged)
