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
    """All inputs of one sample time: measured u v w p q r, A, and altitude (SI).

    ``stamp`` is integer nanoseconds, as ROS stamps are; the filter runs on seconds since its
    first sample, so a large epoch costs no precision. An input the model does not use may be
    NaN. ``variances`` optionally gives the six measurement variances of this sample (R).
    """
    stamp: int
    measured: tuple
    lateral_acceleration: float
    altitude: float
    variances: tuple = None


@dataclass(slots=True)
class Estimate:
    """The filter's output after one sample."""
    stamp: int                # ns, of the sample this estimate follows
    t: float                  # s since the filter's first sample
    k: int
    state: tuple              # u v w p q r
    parameters: tuple         # as estimated: (Cl, Cm_alpha) or (Cl/CN_alpha, Cm_alpha/CN_alpha)
    parameter_sigmas: tuple
    coefficients: tuple       # (Cl, Cm_alpha) implied
    coefficient_sigmas: tuple
    eps: tuple                # gain-innovation product of the two parameters
    convergence_index: float  # running mean of |eps| / sigma_0 of the monitored parameter
    converged: bool
    nis: float                # normalised innovation squared of this update


def to_stamp(seconds):
    """Seconds to integer nanoseconds, the one rounding every path (messages, bags, offline) shares."""
    return int(round(seconds * 1e9))


def flight_samples(flight, start_time=0.0):
    """The samples a simulated flight yields, in time order, stamped from ``start_time`` (s)."""
    start = to_stamp(start_time)
    return [Sample(start + to_stamp(t), tuple(m), float(a), float(h)) for t, m, a, h in
            zip(flight.t.tolist(), flight.measured.tolist(), flight.lateral_acceleration.tolist(),
                flight.altitude.tolist())]


class Estimator:
    """Initialised by the first sample (the filter's t0 and interpolation anchor), stepped by the rest.

    The initial state is ``initial_state`` if given, else the configuration's, else the first
    sample's measurement.
    """

    def __init__(self, cfg, initial_state=None):
        self.cfg = cfg
        self.model = make_model(cfg)
        if initial_state is None:
            initial_state = cfg.initial_state
        self.initial_state = None if initial_state is None else tuple(float(v) for v in initial_state)
        self.ekf = None
        self.monitor = None
        self.stamp0 = None
        self.tf = None            # s from the first sample to convergence (Tf), once converged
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
        self.stamp0 = sample.stamp
        self.ekf = ContinuousDiscreteEKF(self.model, x0, P0, R, 0.0, self._exo(sample),
                                         Q=Q, substeps=cfg.substeps)
        self.monitor = ConvergenceMonitor(cfg.convergence_window, cfg.convergence_threshold,
                                          self.parameter_sigma0[1])

    def add(self, sample):
        """Consume one sample; returns the new Estimate, or None for the first (initialising) one."""
        if self.ekf is None:
            if not all(math.isfinite(v) for v in (self._exo(sample), *sample.measured)):
                raise ValueError(f"non-finite first sample at stamp {sample.stamp} ns")
            self.start(sample)
            return None
        ekf = self.ekf
        ekf.step((sample.stamp - self.stamp0) * 1e-9, sample.measured, self._exo(sample),
                 sample.variances)
        if self.monitor.update(ekf.eps[7]) and self.tf is None:
            self.tf = ekf.t
        return self.estimate(sample.stamp)

    def estimate(self, stamp):
        ekf, scale = self.ekf, self.model.parameter_scale
        params = (ekf.x[6], ekf.x[7])
        sigmas = (math.sqrt(ekf.P[6, 6]), math.sqrt(ekf.P[7, 7]))
        return Estimate(stamp=stamp, t=ekf.t, k=ekf.k, state=tuple(ekf.x[:6]), parameters=params,
                        parameter_sigmas=sigmas,
                        coefficients=(params[0] * scale, params[1] * scale),
                        coefficient_sigmas=(sigmas[0] * scale, sigmas[1] * scale),
                        eps=(float(ekf.eps[6]), float(ekf.eps[7])),
                        convergence_index=self.monitor.mean, converged=self.monitor.converged,
                        nis=ekf.nis)
