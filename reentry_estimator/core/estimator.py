"""The estimation pipeline for one flight: samples in, coefficient estimates out.

It joins the model, the EKF, the consistency window and the convergence rule, so the offline
CLI, the paper's tables and the ROS estimator node all run exactly the same arithmetic on the
same samples. The paper's form (``estimator.form: paper``) is Eqs. 2-7 / 14-19 with the
eps-based rule of Table 2; the flight form (the default) is core/flight_models.py with process
noise, Cm_alpha held where the data cannot resolve it, and convergence that requires a
consistent filter (:class:`convergence.PrecisionConvergence`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .case import PROCESS_NOISE
from .convergence import ConsistencyWindow, ConvergenceMonitor, PrecisionConvergence, chi2_exceeded, chi2_quantile
from .ekf import ContinuousDiscreteEKF, Jump
from .flight_models import BIASES, FlightKelseyModel, FlightRatioModel
from .kernels import wanted as compiled_wanted
from .models import KelseyModel, RatioModel, make_paper_model

if TYPE_CHECKING:
    from .case import EstimatorConfig
    from .truth import Flight


@dataclass(frozen=True)
class Sample:
    """All inputs of one sample time: measured u v w p q r, A, and altitude (SI).

    ``stamp`` is integer nanoseconds, as ROS stamps are; the filter runs on seconds since its
    first sample, so a large epoch costs no precision. An input the model does not use may be
    NaN. ``variances`` optionally gives the measurement variances of this sample (R): u v w p q r,
    then a_x a_y a_z when the IMU gave them (a model uses as many as it measures).
    ``specific_force`` is the IMU's a_x a_y a_z and ``attitude`` its (phi, theta), when it has them.
    """

    stamp: int
    measured: tuple
    lateral_acceleration: float
    altitude: float
    variances: tuple | None = None
    specific_force: tuple | None = None
    attitude: tuple | None = None


BATCH = 512  # samples per call of the compiled filter's steps: its arrays stay in the cache
IMPLAUSIBLE, OUTLIER = "implausible", "outlier"


class Rejected(ValueError):
    """A sample the filter refuses, leaving itself untouched: one no flight produces
    (``implausible``: u <= 0, where alpha and beta have no meaning) or one whose innovation lies
    beyond the outlier gate (``outlier``). :meth:`Estimator.run` skips it; ``add`` raises it."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def all_finite(values: Sequence[float]) -> bool:
    """Whether no value is NaN or inf, for the inputs of every sample: a finite sum proves it (a
    NaN or an inf anywhere makes the sum one), so only a sum that overflowed is looked through."""
    return math.isfinite(sum(values)) or all(map(math.isfinite, values))


@dataclass(frozen=True)
class Layout:
    """Where a filter keeps its estimated parameters, and how to read them (one per filter)."""

    names: tuple  # the estimated parameters (flight_models.PARAMETERS; the paper's cl, cm_alpha)
    index: tuple[int, ...]  # their state indices
    scales: tuple  # state times scale: the value (coefficient; bias in m/s^2)
    cn_alpha: float  # the filter's CN_alpha, which turns coefficients into ratios
    prior_sigmas: tuple  # initial sigmas, value units
    fraction: float  # identified once sigma < fraction * prior sigma

    def correlation(self, P: np.ndarray) -> np.ndarray:
        """The estimated parameters' correlation matrix, from a covariance P over the states."""
        idx = list(self.index)
        C = P[np.ix_(idx, idx)]
        d = np.sqrt(np.diag(C))
        return C / np.outer(d, d)


@dataclass(slots=True)
class Estimate:
    """The filter's output after one sample."""

    stamp: int  # ns, of the sample this estimate follows
    t: float  # s since the filter's first sample
    k: int
    state: tuple  # u v w p q r
    parameters: tuple  # as estimated: (Cl, Cm_alpha) or (Cl/CN_alpha, Cm_alpha/CN_alpha)
    parameter_sigmas: tuple
    coefficients: tuple  # (Cl, Cm_alpha) implied
    coefficient_sigmas: tuple
    eps: tuple  # gain-innovation product of the two parameters
    convergence_index: float  # paper: running mean of |eps| / sigma_0; flight: sigma / |Cm_alpha|
    converged: bool
    nis: float  # normalised innovation squared of this update
    nis_dof: int = 6  # its degrees of freedom (the measurements of this sample)
    nis_mean: float = 0.0  # windowed mean NIS ...
    nis_limit: float = math.inf  # ... and its chi-square limit at the configured quantile
    mean_chi2: float = 0.0  # the window's mean whitened innovation, as chi-square ...
    mean_limit: float = math.inf  # ... and its limit (convergence.ConsistencyWindow)
    consistent: bool = True  # both within their limits (a window still filling on its own dof)
    excited: bool = True  # Cm_alpha updated by this sample (flight form), not held
    x: tuple = ()  # the whole filter state, layout ``state_names``
    P: np.ndarray | None = field(default=None, compare=False, repr=False)  # its covariance (n x n)
    layout: Layout | None = field(default=None, compare=False, repr=False)

    # The whole estimated vector, read from x and P on demand (an estimate a sample must stay cheap):
    # an Estimator's estimates have both, an Estimate made by hand (a test's) may not.
    @property
    def _layout(self) -> Layout:
        assert self.layout is not None, "an Estimate without its filter's layout"
        return self.layout

    @property
    def _covariance(self) -> np.ndarray:
        assert self.P is not None, "an Estimate without its covariance"
        return self.P

    @property
    def names(self) -> tuple:
        return self._layout.names

    @property
    def values(self) -> tuple:
        """Every estimated parameter: coefficients, and biases in m/s^2."""
        return tuple(self.x[i] * s for i, s in zip(self._layout.index, self._layout.scales))

    @property
    def sigmas(self) -> tuple:
        P = self._covariance
        return tuple(math.sqrt(P.item(i, i)) * abs(s) for i, s in zip(self._layout.index, self._layout.scales))

    @property
    def ratios(self) -> tuple:
        """Each coefficient over the filter's CN_alpha (NaN for a bias): the ratio model's own states."""
        cna = self._layout.cn_alpha
        return tuple(math.nan if n in BIASES else v / cna for n, v in zip(self.names, self.values))

    @property
    def ratio_sigmas(self) -> tuple:
        cna = self._layout.cn_alpha
        return tuple(math.nan if n in BIASES else s / cna for n, s in zip(self.names, self.sigmas))

    @property
    def prior_sigmas(self) -> tuple:
        return self._layout.prior_sigmas

    @property
    def identified(self) -> tuple:
        """Per parameter: whether its sigma has fallen below the stated fraction of its prior."""
        f = self._layout.fraction
        return tuple(s < f * s0 for s, s0 in zip(self.sigmas, self._layout.prior_sigmas))

    @property
    def correlation(self) -> np.ndarray:
        """The estimated parameters' correlation matrix."""
        return self._layout.correlation(self._covariance)


def to_stamp(seconds: float) -> int:
    """Seconds to integer nanoseconds, the one rounding every path (messages, bags, offline) shares."""
    return round(seconds * 1e9)


def flight_samples(flight: Flight, start_time: float = 0.0, attitude: bool = False) -> list[Sample]:
    """The samples a simulated flight yields, in time order, stamped from ``start_time`` (s).

    ``attitude``: the IMU reports its orientation (the true roll and pitch).
    """
    start = to_stamp(start_time)
    att = flight.truth[:, 6:8].tolist() if attitude else [None] * len(flight.t)
    return [
        Sample(
            start + to_stamp(t),
            tuple(m),
            float(a),
            float(h),
            specific_force=tuple(sf),
            attitude=None if o is None else tuple(o),
        )
        for t, m, a, h, sf, o in zip(
            flight.t.tolist(),
            flight.measured.tolist(),
            flight.lateral_acceleration.tolist(),
            flight.altitude.tolist(),
            flight.measured_specific_force.tolist(),
            att,
        )
    ]


def make_model(cfg: EstimatorConfig) -> KelseyModel | RatioModel | FlightKelseyModel | FlightRatioModel:
    """The identification model of ``cfg``: the paper's form, or the flight-grade one."""
    if cfg.form == "paper":
        return make_paper_model(cfg)
    if "cm_alpha" not in cfg.parameters:
        raise ValueError(
            f"parameters {list(cfg.parameters)!r}: the flight form estimates cm_alpha at least "
            f"(its convergence is Cm_alpha's precision)"
        )
    known: dict[str, Any] = dict(
        vehicle=cfg.vehicle,
        known=cfg.known,
        cn_alpha=cfg.cn_alpha,
        estimated=cfg.parameters,
        gravity=cfg.gravity,
        g=cfg.g,
        measurements=cfg.measurements,
    )
    if cfg.model == "kelsey":
        return FlightKelseyModel(atmosphere=cfg.atmosphere, **known)
    if cfg.model == "ratio":
        return FlightRatioModel(**known)
    raise ValueError(f"unknown model {cfg.model!r}; known: ratio, kelsey")


def required_inputs(cfg: EstimatorConfig) -> tuple[str, ...]:
    """The input topics a configuration needs: the flight-form ratio model takes A from the IMU,
    and with ``measurements: imu`` the IMU is all it takes."""
    velocity = () if cfg.form == "flight" and cfg.measurements == "imu" else ("velocity",)
    if cfg.model == "kelsey":
        return ("rates", *velocity, "altitude")
    return ("rates", *velocity) if cfg.form == "flight" else ("rates", "velocity", "lateral_acceleration")


class Estimator:
    """Initialised by the first sample (the filter's t0 and interpolation anchor), stepped by the rest.

    The initial state is ``initial_state`` if given, else the configuration's, else the first
    sample's measurement (u v w p q r; then phi theta if given, else the first sample's
    orientation, else ``estimator.initial_estimate.phi/theta``). ``initial_offset``, if given,
    is added to the initial estimate (a Monte Carlo draw from P0, in the filter's state layout).
    ``compiled``: step the compiled filter (core/kernels) or the Python reference
    (:class:`ContinuousDiscreteEKF`); None leaves the choice to ``kernels.wanted`` (the
    environment, compiled by default).
    """

    def __init__(
        self,
        cfg: EstimatorConfig,
        initial_state: Sequence[float] | None = None,
        initial_offset: Sequence[float] | np.ndarray | None = None,
        compiled: bool | None = None,
    ) -> None:
        self.cfg = cfg
        # The paper's or the flight form's model, which the methods tell apart by flight_form
        # (mypy does not): Any, not make_model's union, which every flight attribute would fail.
        self.model: Any
        self.model = make_model(cfg)
        self.compiled = compiled_wanted(compiled)
        self.filter_class: type[ContinuousDiscreteEKF]
        if self.compiled:
            # numba loads only for this path, here rather than at the first sample: loading the
            # kernels from the cache takes 0.3-0.4 s, which is start-up, not a step's time.
            from .kernels.ekf import CompiledEKF

            self.filter_class = CompiledEKF
        else:
            self.filter_class = ContinuousDiscreteEKF
        self.flight_form = cfg.form == "flight"
        if initial_state is None:
            initial_state = cfg.initial_state
        self.initial_state = None if initial_state is None else tuple(float(v) for v in initial_state)
        self.initial_offset = initial_offset
        # The filter, its convergence monitor and its first sample's stamp, from the first sample on.
        self.ekf: ContinuousDiscreteEKF | None = None
        self.monitor: ConvergenceMonitor | PrecisionConvergence | None = None
        self.stamp0: int | None = None
        self.tf: float | None = None  # s from the first sample to convergence (Tf), once converged
        self.clock = 0.0  # the filter's own time in run() (s) ...
        self.tc: float | None = None  # ... and at convergence (Tc)
        model = self.model
        if self.flight_form:
            names, self.i_param, scales = model.estimated, model.i_param, [model.scale(p) for p in model.estimated]
        else:
            names, self.i_param = ("cl", "cm_alpha"), model.n_state - 2
            scales = [model.parameter_scale] * 2
        priors = [cfg.prior(p) for p in names]
        self.parameter0 = [v / s for (v, _), s in zip(priors, scales)]
        self.parameter_sigma0 = [sigma / abs(s) for (_, sigma), s in zip(priors, scales)]
        self.layout = Layout(
            names=tuple(names),
            index=tuple(range(self.i_param, self.i_param + len(names))),
            scales=tuple(scales),
            cn_alpha=cfg.cn_alpha,
            prior_sigmas=tuple(sigma for _, sigma in priors),
            fraction=cfg.identified_fraction,
        )
        where: dict[str, int] = dict(zip(names, self.layout.index))
        self.i_cl, self.i_cma = where.get("cl"), where["cm_alpha"]
        self.cl_scale = model.parameter_scale
        self.held = model.held if self.flight_form else ()
        self.excitation_threshold = chi2_quantile(cfg.excitation_quantile, 2)
        self.jumps = 0  # samples at which the state was found to have jumped
        self.rejected = {IMPLAUSIBLE: 0, OUTLIER: 0}
        self.last_rejection: str | None = None  # why the last sample was rejected
        self._beyond_gate = 0  # consecutive updates beyond the gate
        self._restart_next = False
        self._first_measured = 0 if getattr(model, "velocity", True) else 3  # u's column, if measured

    def _exo(self, sample):
        name = self.model.exo_name
        if name is None:
            return 0.0
        return sample.altitude if name == "altitude" else sample.lateral_acceleration

    def initial(
        self, sample: Sample, measured: bool = False, offset: Sequence[float] | np.ndarray | None = None
    ) -> tuple[list[float], np.ndarray, list[int]]:
        """(x0, P0, rows) of the filter started on ``sample``, in the model's state layout
        (``measured``: from the sample's measurement whatever the configuration says). ``rows``
        are the sample's measurement rows that started no state, which its first update may use:
        a value is used once, to start a state or to update it. ``offset`` is added to x0 (a
        Monte Carlo draw): before ln G is taken from the accelerometers, which it then starts
        from the offset biases and velocity, as a filter started there would."""
        cfg, model, names = self.cfg, self.model, self.model.state_names
        from_sample = self.initial_state is None or measured
        state = tuple(sample.measured) if from_sample else self.initial_state
        assert state is not None  # from the sample where there is no initial state
        velocity = self._first_measured == 0
        if from_sample and not velocity:  # the IMU alone: u v w from the filter, or the entry state
            entry = self.ekf.x if self.ekf is not None else self.initial_state
            assert entry is not None  # the IMU alone needs an entry state (case.read_estimator)
            state = tuple(entry[:3]) + state[3:6]
        x0 = list(state[:6])
        # A state started from a measurement is as uncertain as that measurement.
        # (The paper's form keeps its Table 1 sigmas, and uses every measurement: Eqs. 8-9 as they are.)
        if from_sample and self.flight_form:
            sigma0, used = [cfg.sigma_velocity] * 3 + [cfg.sigma_rate] * 3, set(range(6))
            if not velocity:
                sigma0[:3], used = cfg.sigma0_state[:3], {3, 4, 5}
        else:
            sigma0, used = list(cfg.sigma0_state), set()
        if "phi" in names:
            if len(state) >= 8 and not from_sample:
                x0 += list(state[6:8])
                sigma0 += list(cfg.sigma0_attitude)
            elif sample.attitude is not None:
                x0 += list(sample.attitude)
                sigma0 += [cfg.sigma_attitude] * 2
                used |= {9, 10}
            else:
                x0 += list(cfg.initial_attitude)
                sigma0 += list(cfg.sigma0_attitude)
        if "ln_g" in names:
            x0 += [0.0, 0.0]  # ln G itself from the accelerometers, below
            sigma0 += [cfg.sigma0_ln_g, cfg.sigma0_ln_g_rate]
        x0 += list(self.parameter0)
        sigma0 += list(self.parameter_sigma0)
        if offset is not None:
            x0 = [a + b for a, b in zip(x0, offset)]
        P0 = np.diag(np.square(sigma0))
        if "ln_g" in names:
            used |= self._start_ln_g(sample, x0, P0)
            if offset is not None:
                x0[model.i_g] += offset[model.i_g]
        # ``used`` counts rows as u v w p q r a_x a_y a_z phi theta; the IMU alone has no u v w rows.
        first = self._first_measured
        m = 9 + (2 if sample.attitude is not None and getattr(model, "attitude", False) else 0)
        return x0, P0, [i - first for i in range(first, m) if i not in used]

    def _start_ln_g(self, sample, x, P):
        """ln G from the sample's accelerometers, into x and P (with its correlations); returns the
        measurement rows it used.

        From the drag, a_x = (Cx/CN_alpha) G + b_x, where Cx is known; else (Cx estimated, or
        no drag) from Eq. 11, G = A / eta with A the lateral specific force less its biases and
        eta from the velocity state. Its variance is the configured ln G sigma (what the relation
        leaves out) plus what the accelerometer's noise, the biases' and the velocity's
        uncertainty give through the relation's gradient, and its covariance with those states
        follows from the same gradient."""
        model, cfg = self.model, self.cfg
        if sample.specific_force is None:
            raise ValueError(
                f"sample at {sample.stamp} ns has no specific force (the IMU's linear "
                f"acceleration), which the flight-grade ratio model measures"
            )
        ig = model.i_g
        ax, ay, az = sample.specific_force
        b = [x[i] if i >= 0 else 0.0 for i in model.b_index]
        cx_index, cx_bar = model.c_index[0], model.c_fixed[0]
        # The accelerometer's variances: the sample's own where it gave them (R from the messages).
        var_a = [cfg.sigma_specific_force**2] * 3
        if sample.variances is not None:
            var_a = [v if math.isfinite(v) and v > 0.0 else d for v, d in zip(sample.variances[6:9], var_a)]
        grad = {}  # d ln G / d state
        if cx_index < 0 and cx_bar and (ax - b[0]) / cx_bar > 0.0:
            g = (ax - b[0]) / cx_bar
            var_meas, rows = var_a[0] / (ax - b[0]) ** 2, {6}
            grad[model.b_index[0]] = -1.0 / (ax - b[0])
        else:
            u, v, w = x[0], x[1], x[2]
            lat2, ly, lz = v * v + w * w, ay - b[1], az - b[2]
            a2 = ly * ly + lz * lz
            g = math.sqrt(a2 / lat2) * u if lat2 > 0.0 else 0.0
            var_meas = (ly * ly * var_a[1] + lz * lz * var_a[2]) / (a2 * a2) if a2 > 0.0 else math.inf
            rows = {7, 8}
            if lat2 > 0.0 and a2 > 0.0:
                grad.update(
                    {0: 1.0 / u, 1: -v / lat2, 2: -w / lat2, model.b_index[1]: -ly / a2, model.b_index[2]: -lz / a2}
                )
        if not (g > 0.0 and math.isfinite(g) and math.isfinite(var_meas)):
            raise ValueError(
                f"sample at {sample.stamp} ns: no dynamic pressure in the accelerations {sample.specific_force!r}"
            )
        grad.pop(-1, None)  # a bias the model does not estimate
        x[ig] = math.log(g)
        idx = list(grad)
        J = np.array([grad[i] for i in idx])
        P[ig, :] = P[:, ig] = 0.0
        cross = P[:, idx].dot(J)
        P[ig, :] = P[:, ig] = cross
        P[ig, ig] = self.cfg.sigma0_ln_g**2 + var_meas + float(J.dot(cross[idx]))
        return rows

    def process_noise(self) -> list[float]:
        """Q of the flight form per state (PROCESS_NOISE of case.py), in the filter's units (a
        product's in its ratio's: the filter scales it, ContinuousDiscreteEKF.noise)."""
        model, cfg = self.model, self.cfg
        q = dict(zip(PROCESS_NOISE, cfg.process_noise))
        group = {
            "u": "velocity",
            "v": "velocity",
            "w": "velocity",
            "p": "rate",
            "q": "rate",
            "r": "rate",
            "phi": "attitude",
            "theta": "attitude",
            "ln_g": "ln_g",
            "ln_g_rate": "ln_g_rate",
        }
        Q = [q[group[n]] for n in model.state_names[: self.i_param]]
        return Q + [cfg.bias_noise if p in BIASES else q[p] / model.scale(p) ** 2 for p in model.estimated]

    def start(self, sample: Sample) -> None:
        cfg = self.cfg
        x0, P0, rows = self.initial(sample, offset=self.initial_offset)
        r = [cfg.sigma_velocity] * 3 + [cfg.sigma_rate] * 3 + [cfg.sigma_specific_force] * 3
        r = r[9 - self.model.n_meas :] if self.flight_form else r[:6]
        Q = self.process_noise() if self.flight_form else None
        if self.flight_form:
            x0, P0 = self.model.internal(x0, P0)  # the filter's coordinates (flight_models.PRODUCTS)
        self.stamp0 = sample.stamp
        self.ekf = self.filter_class(
            self.model, x0, P0, np.diag(np.square(r)), 0.0, self._exo(sample), Q=Q, substeps=cfg.substeps
        )
        self.consistency = ConsistencyWindow(
            cfg.consistency_window, cfg.consistency_quantile, cfg.consistency_mean_quantile
        )
        if self.flight_form:
            self.monitor = PrecisionConvergence(cfg.relative_sigma)
            # The first sample's measurements are data too: used before the first propagation, they
            # take the rates from P0's 0.7 rad/s to the gyros' 0.1, so that first step's
            # linearisation (p times v and w, Cl times G) is made on far smaller errors. Only the
            # rows that started no state: the others are in P0 already.
            self._update(sample, rows=rows)
        else:
            self.monitor = ConvergenceMonitor(
                cfg.convergence_window, cfg.convergence_threshold, self.parameter_sigma0[1]
            )

    def reset_states(self) -> None:
        """Make the next sample restart the dynamic states from what it measures, as after a jump,
        the parameters keeping their estimate and covariance (a node's ~/reset: a flight restarted
        upstream must not cost what the filter has learnt). The paper's form restarts whole."""
        if self.flight_form and self.ekf is not None:
            self._restart_next = True
        else:
            type(self).__init__(self, self.cfg, self.initial_state, self.initial_offset, self.compiled)

    def _check_plausible(self, sample):
        """Refuse a sample no flight produces (the filter untouched): u <= 0 where u is measured,
        an altitude outside the assumed atmosphere's range where the model reads one (a NaN is
        the finiteness check's)."""
        if self._first_measured == 0 and sample.measured[0] <= 0.0:
            self._implausible(
                f"sample at {sample.stamp} ns: u = {sample.measured[0]!r} m/s, not > 0 "
                f"(flying forward): alpha and beta have no meaning"
            )
        if self.model.exo_name == "altitude":
            low, high = self.model.atmosphere.altitude_range
            if math.isfinite(sample.altitude) and not low <= sample.altitude < high:
                self._implausible(
                    f"sample at {sample.stamp} ns: altitude {sample.altitude!r} m outside "
                    f"the {self.model.atmosphere.name} atmosphere's [{low:g}, {high:g}) m"
                )

    def _implausible(self, why):
        self.rejected[IMPLAUSIBLE] += 1
        raise Rejected(IMPLAUSIBLE, why)

    def add(self, sample: Sample) -> Estimate | None:
        """Consume one sample; returns the new Estimate, or None for the first (initialising) one.
        Raises :class:`Rejected` for a sample it refuses (the filter untouched)."""
        self._check_plausible(sample)
        if self.ekf is None:
            values = self.model.measured(sample) if self.flight_form else sample.measured
            if not all(math.isfinite(v) for v in (self._exo(sample), *values)):
                raise ValueError(f"non-finite first sample at stamp {sample.stamp} ns")
            self.start(sample)
            return None
        ekf, c = self.ekf, self.i_cma
        assert self.stamp0 is not None  # set with the filter
        t = (sample.stamp - self.stamp0) * 1e-9
        if self.flight_form:
            excited = self._update(sample, t)
            assert isinstance(self.monitor, PrecisionConvergence)  # the flight form's (start)
            done = self.monitor.update(
                ekf.x[c], math.sqrt(ekf.P.item(c, c)), self.consistency.full and self.consistency.consistent
            )
        else:
            excited = True
            ekf.step(t, sample.measured, self._exo(sample), sample.variances)
            self.consistency.update(ekf.nis, len(ekf.nu), ekf.white)
            assert isinstance(self.monitor, ConvergenceMonitor)  # the paper's form's (start)
            done = self.monitor.update(ekf.eps[c])
        if done and self.tf is None:
            self.tf = ekf.t
        return self.estimate(sample.stamp, excited)

    def _update(self, sample, t=None, rows=None):
        """The flight form's step to ``sample`` (only its update at the start, ``t`` None, with
        the measurement ``rows`` given): every sensor measured, the incidence's coefficients held
        unless the incidence is resolved. Returns whether it was."""
        ekf, model = self.ekf, self.model
        z, _, gate = self._measured(sample)
        excited = model.excited(ekf.x, ekf.P, self.excitation_threshold)
        measurement = model.measurement(sample, self.cfg.sigma_attitude)
        variances = self._variances(sample)
        hold = () if excited else self.held
        if t is None:
            nis, dof, white, channels = self._start_update(sample, measurement, hold, variances, rows)
        else:
            restart = self._restart_next
            if not restart:
                try:
                    ekf.step(t, None, self._exo(sample), variances, measurement, hold, gate=gate)
                except Jump as jump:
                    self._beyond_gate += 1
                    # The window hears every innovation: a filter that rejects what it cannot explain
                    # is no more consistent for it.
                    self.consistency.update(jump.nis, len(z))
                    if self._beyond_gate < 2:
                        self.rejected[OUTLIER] += 1
                        raise Rejected(
                            OUTLIER,
                            f"sample at {sample.stamp} ns: {jump}; rejected as an outlier (the filter untouched)",
                        ) from None
                    restart = True  # twice in a row: the state jumped
                    self.jumps += 1
            self._beyond_gate = 0
            if restart:
                self._restart_next = False
                rows = self._restart_states(sample, t)
                excited = model.excited(ekf.x, ekf.P, self.excitation_threshold)
                nis, dof, white, channels = self._start_update(
                    sample, measurement, () if excited else self.held, None, rows
                )
            else:
                nis, dof, white, channels = ekf.nis, len(ekf.nu), ekf.white, None
        self.consistency.update(nis, dof, white, channels)
        return excited

    def _measured(self, sample):
        """The flight form's measurement of ``sample``, built here for both paths (:meth:`_update`,
        one sample a step, and :meth:`_steps`, many a kernel call): the values the model measures
        (``model.measured``: [u v w] p q r a_x a_y a_z, then the IMU's roll and pitch where the
        model carries phi and theta and the IMU gave them), how many of those angles it holds, and
        the jump gate of its len(z) degrees of freedom. Raises ValueError for a sample without
        specific force or with a value that is not finite."""
        z = self.model.measured(sample)
        if not all_finite(z):
            raise ValueError(f"non-finite input at stamp {sample.stamp} ns: {z!r}")
        return z, len(z) - self.model.n_meas, self._gate(len(z))

    def _start_update(self, sample, measurement, hold, variances, rows):
        """The update of a (re)start at ``sample`` with the measurement ``rows`` that started no
        state. ln G is then started again, from the posterior of the rows
        that do not depend on it (velocity, rates, attitude: the velocity gives eta of Eq. 11),
        and the accelerometer rows it did not take update last: every row is used once, and
        G's start carries the velocity's error after the sample, not before it. Returns the
        (NIS, dof) of the rows used, their whitened innovations and the rows each came from."""
        ekf, model = self.ekf, self.model
        if "ln_g" not in model.state_names:
            ekf.update(None, measurement, hold, variances, rows)
            return ekf.nis, len(ekf.nu), ekf.white, rows
        acc = range(model.n_meas - 3, model.n_meas)
        nis, dof, white, channels = 0.0, 0, [], []
        for part in ([r for r in rows if r not in acc], None, [r for r in rows if r in acc]):
            if part is None:  # in ratio coordinates: the ratios keep, a product follows G
                x, P = model.reported(ekf.x, ekf.P)
                x = x.tolist()
                self._start_ln_g(sample, x, P)
                ekf.x, ekf.P = model.internal(x, P)
            elif part:
                ekf.update(None, measurement, hold, variances, part)
                nis, dof = nis + ekf.nis, dof + len(ekf.nu)
                white += ekf.white.tolist()
                channels += part
        return nis, dof, white, channels

    def _variances(self, sample):
        """The sample's variances in the model's measurement order (u v w ... a_z, or p q r ... a_z)."""
        v = sample.variances
        return v if v is None or self.model.velocity else v[3:]

    def _gate(self, m):
        """The NIS no consistent update of m measurements exceeds but with ``jump_false_alarm``:
        once, the sample is an outlier (rejected, counted); twice in a row, which a consistent
        filter does with that probability squared, the state jumped (its states restart)."""
        return chi2_exceeded(self.cfg.jump_false_alarm, m)

    def _restart_states(self, sample, t):
        """After a jump (a looped replay, a telemetry gap, a restart upstream): the dynamic states
        start again from this sample as at start-up; the parameters, which a jump of the state
        does not change, keep their estimate and covariance (as ratios: a product of G follows the
        new G). Returns the rows still to update with."""
        ekf, c, model = self.ekf, self.i_param, self.model
        x0, P, rows = self.initial(sample, measured=True)
        x = x0[:c] + model.reported(ekf.x, ekf.P)[0].tolist()[c:]
        y = model.internal(x, P)[0]
        ekf.restart(
            t, y, P, self._exo(sample), kept=range(c, ekf.n), tangents=(model.tangent(ekf.x), model.inverse_tangent(x))
        )
        return rows

    def estimate(self, stamp: int, excited: bool = True) -> Estimate:
        """The Estimate of the filter now, in ratio coordinates (flight_models.PRODUCTS)."""
        ekf = self.ekf
        assert ekf is not None, "no estimate before the first sample"
        x, P, eps = ekf.x, ekf.P, ekf.eps
        if self.flight_form:
            x, P, eps = self.model.reported(x, P, eps)
            x = x.tolist()
        return self._estimate(stamp, ekf.t, ekf.k, x, P, eps.tolist(), ekf.nis, len(ekf.nu), excited)

    def _estimate(self, stamp, t, k, x, P, eps, nis, dof, excited):
        """The Estimate of filter state (x, P); ``eps`` is the whole state's gain-innovation product."""
        scale, cl, cma = self.cl_scale, self.i_cl, self.i_cma
        if cl is None:  # Cl known: the paper's pair still reads (Cl, Cm_alpha), Cl's sigma 0
            params, sigmas = (self.cfg.cl / scale, x[cma]), (0.0, math.sqrt(P.item(cma, cma)))
            eps = (0.0, eps[cma])
        else:
            params, sigmas = (x[cl], x[cma]), (math.sqrt(P.item(cl, cl)), math.sqrt(P.item(cma, cma)))
            eps = (eps[cl], eps[cma])
        w = self.consistency
        return Estimate(
            stamp=stamp,
            t=t,
            k=k,
            state=tuple(x[:6]),
            parameters=params,
            parameter_sigmas=sigmas,
            coefficients=(params[0] * scale, params[1] * scale),
            coefficient_sigmas=(sigmas[0] * scale, sigmas[1] * scale),
            eps=eps,
            convergence_index=self.monitor.index,
            converged=self.monitor.converged,
            nis=nis,
            nis_dof=dof,
            nis_mean=w.mean,
            nis_limit=w.limit,
            mean_chi2=w.mean_chi2,
            mean_limit=w.mean_limit,
            consistent=w.consistent,
            excited=excited,
            x=tuple(x),
            P=P,
            layout=self.layout,
        )

    def run(
        self, samples: Sequence[Sample], batch: int = BATCH, history: list | None = None
    ) -> Iterator[Estimate | None]:
        """The estimates of ``samples`` in turn (None for the first, initialising one), exactly as
        :meth:`add` gives them, the compiled filter stepping runs of up to ``batch`` samples in one
        kernel call, which pays the call's fixed overhead once. A generator: a sample that
        raises ends it, the samples before it consumed; a :class:`Rejected` one is skipped (and
        counted in ``rejected``), so ``consumed`` says how many of ``samples`` are behind it (at
        each yield, and where it raised: the failing sample is ``samples[consumed]``). Between its
        yields the filter may be
        ahead of the estimate just yielded: a caller reads the estimate, not the filter (or
        passes ``batch=1``, which steps every sample on its own). ``history``, a list, gets the
        smoother's record of each estimate (x, P, x-, P-, Phi, Q) before it is yielded.

        It keeps the filter's time: ``clock``, the seconds spent in it (a batch's shared out
        evenly over its samples), and ``tc``, the clock at the first converged estimate.
        """
        i, count = 0, len(samples)
        self.consumed = 0
        clock = time.perf_counter
        while i < count:
            if self.compiled and self.ekf is not None and count - i > 1 and batch > 1 and not self._restart_next:
                start = clock()
                estimates = self._steps(samples[i : i + batch], history)
                each = (clock() - start) / max(len(estimates), 1)
                for e in estimates:
                    i += 1
                    self.consumed = i
                    self._spent(each, e)
                    yield e
                if i == count or len(estimates) == batch:
                    continue
            start = clock()
            try:
                e = self.add(samples[i])  # what the kernel does not take: the per-sample path
            except Rejected as rejection:
                self.last_rejection = str(rejection)
                i += 1
                self.consumed = i
                continue
            self._spent(clock() - start, e)
            if history is not None and e is not None:
                ekf = self.ekf
                assert ekf is not None  # e is an estimate: the filter has started
                history.append((ekf.x, ekf.P, ekf.x_pred, ekf.P_pred, ekf.phi, ekf.Q_pred))
            i += 1
            self.consumed = i
            yield e

    def _spent(self, seconds, estimate):
        self.clock += seconds
        if self.tc is None and estimate is not None and estimate.converged:
            self.tc = self.clock

    def _steps(self, batch, history=None):
        """The estimates of the leading samples of ``batch`` that one call of the compiled
        filter's ``steps`` takes (see CompiledEKF.steps), their records appended to ``history``
        if it is a list; the rest are left to :meth:`add`."""
        ekf, cfg = self.ekf, self.cfg
        m = ekf.m
        if self.flight_form:
            rows, n_att, gates = [], [], []
            for sample in batch:
                if self._first_measured == 0 and not sample.measured[0] > 0.0:
                    break  # add() says what is wrong with it
                try:
                    z, angles, gate = self._measured(sample)
                except ValueError:
                    break
                rows.append(z + [0.0] * (2 - angles))  # m + 2 columns, of which the kernel reads m + n_att
                n_att.append(angles)
                gates.append(gate)
            batch = batch[: len(rows)]
            if not batch:
                return []
            z, n_att = np.array(rows), np.array(n_att, dtype=np.int64)
            extra = dict(
                n_att=n_att,
                altitude=np.array([s.altitude for s in batch], dtype=float),
                gate=np.array(gates),
                var_att=cfg.sigma_attitude**2,
                held=self.held,
                threshold=self.excitation_threshold,
            )
        else:
            try:
                z = np.array([s.measured for s in batch], dtype=float).reshape(len(batch), m)
            except ValueError:  # a sample of another length: add() refuses it
                return []
            bad = np.flatnonzero(~(z[:, 0] > 0.0))  # u <= 0 (or NaN): add() refuses it
            if bad.size:
                batch, z = batch[: bad[0]], z[: bad[0]]
                if not batch:
                    return []
            extra = {}
        k = len(batch)
        t = (np.fromiter((s.stamp for s in batch), dtype=np.int64, count=k) - self.stamp0) * 1e-9
        exo = np.fromiter((self._exo(s) for s in batch), dtype=float, count=k)
        variances = np.full((k, m), math.nan)
        for i, sample in enumerate(batch):
            v = sample.variances
            if v is not None:
                v = (self._variances(sample) if self.flight_form else v)[:m]
                variances[i, : len(v)] = v
        done, X, PP, EPS, NIS, WHITE, excited, records = ekf.steps(
            t, z, exo, variances, records=history is not None, **extra
        )
        if not done:
            return []
        self._beyond_gate = 0  # an update within the gate ends a run of outliers
        if records is not None:
            history += zip(X.tolist(), PP, *records)
        if self.flight_form:  # the estimates in ratio coordinates, the records in the filter's
            X, PP, EPS = self.model.reported(X, PP, EPS)
        w, mon, k0, c = self.consistency, self.monitor, ekf.k - done, self.i_cma
        dofs = (m + n_att[:done]).tolist() if self.flight_form else [m] * done
        estimates = []
        for i, (x, eps, nis, dof, ok, tt) in enumerate(
            zip(X.tolist(), EPS.tolist(), NIS.tolist(), dofs, excited.tolist(), t.tolist())
        ):
            P = PP[i].copy()  # its own: a view would keep the whole batch's stack alive with it
            w.update(nis, dof, WHITE[i, :dof])
            if self.flight_form:
                converged = mon.update(x[c], math.sqrt(P.item(c, c)), w.full and w.consistent)
            else:
                converged = mon.update(eps[c])
            if converged and self.tf is None:
                self.tf = tt
            estimates.append(
                self._estimate(batch[i].stamp, tt, k0 + i + 1, x, P, eps, nis, dof, ok if self.flight_form else True)
            )
        return estimates
