"""The flight case and the estimator settings as data: ROS 2 params in, SI values out.

Every quantity here is SI (m, kg, s, rad); ``config/table1.yaml`` documents how the paper's
imperial Table 1 was converted with the exact factors of :mod:`units`. Validation happens
once, here, so the simulator, the filter and the nodes can trust what they receive.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .flight_models import BIASES, COEFFICIENTS
from .parameters import TABLE
from .params import ParameterError, Reader

CASE_NAMESPACES = ("vehicle.", "aero.", "environment.", "initial.", "sampling.", "noise.")  # the flight's
PAPER_PARAMETERS = ("cl", "cm_alpha")  # Eq. 21
# Every coefficient has a process noise; those the paper does not estimate start from a prior
# (known.*, with initial_sigma.*): a coefficient added to flight_models.COEFFICIENTS gets both.
PROCESS_NOISE = ("velocity", "rate", "attitude", "ln_g", "ln_g_rate", *COEFFICIENTS)
PRIOR_PARAMETERS = tuple(c for c in COEFFICIENTS if c not in PAPER_PARAMETERS)


@dataclass(frozen=True)
class Vehicle:
    """A body of revolution: transverse inertia ``iyy`` stands for both I_y and I_z."""

    diameter: float
    reference_area: float
    mass: float
    ixx: float
    iyy: float


MACH_COEFFICIENTS = ("cx", "cn_alpha", "cm_alpha", "cm_q", "cl")  # those with an ``<name>_per_mach`` slope
WALK_COEFFICIENTS = (*MACH_COEFFICIENTS, "cm_0", "cm_alpha3")  # those with a ``<name>_walk`` density


@dataclass(frozen=True)
class Aero:
    """The truth's aerodynamics: Eq. 2's linear, symmetric coefficients (per radian where it
    applies) at the initial Mach number, and what the paper leaves out (core/truth.py says how
    each enters; all 0 is Eq. 2): a trim moment ``cm_0``, a cubic static moment ``cm_alpha3``
    (per rad^3), linear Mach slopes ``<c>_per_mach`` of MACH_COEFFICIENTS and random-walk
    densities ``<c>_walk`` of WALK_COEFFICIENTS; those default to the table's (optional in a
    case file)."""

    cx: float
    cn_alpha: float
    cm_alpha: float
    cm_q: float
    cl: float
    cm_0: float = TABLE["aero.cm_0"].default
    cm_alpha3: float = TABLE["aero.cm_alpha3"].default
    cx_per_mach: float = TABLE["aero.cx_per_mach"].default
    cn_alpha_per_mach: float = TABLE["aero.cn_alpha_per_mach"].default
    cm_alpha_per_mach: float = TABLE["aero.cm_alpha_per_mach"].default
    cm_q_per_mach: float = TABLE["aero.cm_q_per_mach"].default
    cl_per_mach: float = TABLE["aero.cl_per_mach"].default
    cx_walk: float = TABLE["aero.cx_walk"].default
    cn_alpha_walk: float = TABLE["aero.cn_alpha_walk"].default
    cm_alpha_walk: float = TABLE["aero.cm_alpha_walk"].default
    cm_q_walk: float = TABLE["aero.cm_q_walk"].default
    cl_walk: float = TABLE["aero.cl_walk"].default
    cm_0_walk: float = TABLE["aero.cm_0_walk"].default
    cm_alpha3_walk: float = TABLE["aero.cm_alpha3_walk"].default


@dataclass(frozen=True)
class Case:
    """Everything that defines one truth flight and its measurements."""

    vehicle: Vehicle
    aero: Aero
    gravity: float
    atmosphere: str
    state0: tuple  # u v w p q r phi theta psi, SI
    altitude0: float
    dt: float
    duration: float
    truth_step: float
    sigma_velocity: float
    sigma_rate: float
    sigma_altitude: float
    sigma_specific_force: float  # per accelerometer axis
    specific_force_bias: tuple  # constant accelerometer bias, a_x a_y a_z
    seed: int

    def scaled_noise(self, variance_scale: float) -> Case:
        """The same case with every measurement noise variance multiplied (Table 2, groups 4-5)."""
        s = float(np.sqrt(variance_scale))
        return replace(
            self,
            sigma_velocity=self.sigma_velocity * s,
            sigma_rate=self.sigma_rate * s,
            sigma_altitude=self.sigma_altitude * s,
            sigma_specific_force=self.sigma_specific_force * s,
        )


def check_dt(name: str, dt: float, duration: float) -> None:
    """A sample interval must leave at least one interval in the flight."""
    if dt > duration:
        raise ParameterError(f"parameter '{name}' = {dt!r}: longer than sampling.duration = {duration!r}")


def read_vehicle(params: dict) -> Vehicle:
    r = Reader(params, "vehicle.")
    vehicle = Vehicle(**{k: r.get(k) for k in ("diameter", "reference_area", "mass", "ixx", "iyy")})
    r.check_unknown()
    return vehicle


def read_case(params: dict) -> Case:
    """The truth case from flat parameters (``vehicle.*``, ``aero.*``, ``environment.*``, ...)."""
    vehicle = read_vehicle(params)
    r = Reader(params, "aero.")
    aero = Aero(
        **{k: r.get(k) for k in ("cx", "cn_alpha", "cm_alpha", "cm_q", "cl", "cm_0", "cm_alpha3")},
        **{f"{c}_per_mach": r.get(f"{c}_per_mach") for c in MACH_COEFFICIENTS},
        **{f"{c}_walk": r.get(f"{c}_walk") for c in WALK_COEFFICIENTS},
    )
    r.check_unknown()
    env = Reader(params, "environment.")
    gravity = env.get("gravity")
    atmosphere = env.get("atmosphere")
    env.check_unknown()
    ini = Reader(params, "initial.")
    state0 = tuple(ini.get(k) for k in ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi"))
    if not state0[0] > 0.0:
        raise ParameterError(f"parameter 'initial.u' = {state0[0]!r}: must be > 0 (flying forward)")
    altitude0 = ini.get("altitude")
    ini.check_unknown()
    smp = Reader(params, "sampling.")
    dt = smp.get("dt")
    duration = smp.get("duration")
    truth_step = smp.get("truth_step")
    smp.check_unknown()
    check_dt("sampling.dt", dt, duration)
    noise = Reader(params, "noise.")
    case = Case(
        vehicle=vehicle,
        aero=aero,
        gravity=gravity,
        atmosphere=atmosphere,
        state0=state0,
        altitude0=altitude0,
        dt=dt,
        duration=duration,
        truth_step=truth_step,
        sigma_velocity=noise.get("velocity"),
        sigma_rate=noise.get("rate"),
        sigma_altitude=noise.get("altitude"),
        sigma_specific_force=noise.get("specific_force"),
        specific_force_bias=tuple(noise.get("specific_force_bias")),
        seed=noise.get("seed"),
    )
    noise.check_unknown()
    return case


@dataclass(frozen=True)
class EstimatorConfig:
    """The filter's beliefs and settings; coefficients in coefficient form for both models.

    The ratio model divides ``cx``, ``cm_q``, the initial coefficients and their sigmas by the
    filter's ``cn_alpha`` (Eq. 14): so a wrong ``cn_alpha`` (Table 3) enters the ratio model
    only through those known ratios and through the ratio-to-coefficient conversion.
    ``form`` picks the paper's models or the flight-grade ones (core/flight_models.py); the
    fields after ``initial_state`` are the flight form's. No field has a default: a config is
    built by :func:`read_estimator`, whose defaults are the parameter table's.
    """

    model: str
    vehicle: Vehicle
    cx: float
    cn_alpha: float
    cm_q: float
    atmosphere: str
    cl0: float
    cm_alpha0: float
    sigma0_state: tuple  # u v w p q r
    sigma0_cl: float
    sigma0_cm_alpha: float
    sigma_velocity: float
    sigma_rate: float
    eta_floor: float
    substeps: int
    convergence_window: int
    convergence_threshold: float
    initial_state: tuple | None  # u v w p q r phi theta to start from; None: the first sample's
    form: str
    gravity: str
    g: float
    initial_attitude: tuple  # phi theta when the first sample gives none
    sigma0_attitude: tuple
    sigma0_ln_g: float
    sigma0_ln_g_rate: float
    sigma_specific_force: float
    sigma_attitude: float
    process_noise: tuple  # spectral densities, PROCESS_NOISE order
    excitation_quantile: float
    consistency_window: int
    consistency_quantile: float
    consistency_mean_quantile: float
    relative_sigma: float
    jump_false_alarm: float
    parameters: tuple  # the flight form's estimated parameters (flight_models.PARAMETERS)
    cm_0: float
    cm_alpha3: float
    cl: float  # Cl where it is not estimated
    sigma0_priors: tuple  # initial sigma of PRIOR_PARAMETERS
    sigma0_bias: float  # m/s^2, each accelerometer axis
    bias_noise: float  # (m/s^2)^2/s, the biases' random walk
    identified_fraction: float
    measurements: str  # flight form: u v w and the IMU, or 'imu' alone
    output_error_prior: bool  # the parameters' prior in the output-error fit (core/output_error.Prior)

    def prior(self, name: str) -> tuple[float, float]:
        """(initial estimate, its sigma) of a parameter, coefficient form (biases in m/s^2)."""
        if name in BIASES:
            return 0.0, self.sigma0_bias
        if name == "cl":
            return self.cl0, self.sigma0_cl
        if name == "cm_alpha":
            return self.cm_alpha0, self.sigma0_cm_alpha
        return getattr(self, name), self.sigma0_priors[PRIOR_PARAMETERS.index(name)]

    @property
    def known(self) -> dict[str, float]:
        """Every coefficient's value where it is not estimated: known.* (Cm_alpha always is)."""
        return {c: self.cm_alpha0 if c == "cm_alpha" else getattr(self, c) for c in COEFFICIENTS}

    def scaled(self, noise_variance: float = 1.0, p0: float = 1.0) -> EstimatorConfig:
        """Table 2's groups 4-7: R or P0 scaled as a whole (sigmas by the square root)."""
        sr, sp = float(np.sqrt(noise_variance)), float(np.sqrt(p0))
        return replace(
            self,
            sigma_velocity=self.sigma_velocity * sr,
            sigma_rate=self.sigma_rate * sr,
            sigma_specific_force=self.sigma_specific_force * sr,
            sigma0_state=tuple(s * sp for s in self.sigma0_state),
            sigma0_cl=self.sigma0_cl * sp,
            sigma0_cm_alpha=self.sigma0_cm_alpha * sp,
            sigma0_priors=tuple(s * sp for s in self.sigma0_priors),
            sigma0_bias=self.sigma0_bias * sp,
        )


def read_estimator(params: dict) -> EstimatorConfig:
    """The estimator settings from flat parameters (``vehicle.*``, ``known.*``, ``estimator.*``)."""
    vehicle = read_vehicle(params)
    k = Reader(params, "known.")
    known = {n: k.get(n) for n in ("cn_alpha", *(c for c in COEFFICIENTS if c != "cm_alpha"))}
    known["g"] = k.get("gravity")
    k.check_unknown()
    r = Reader(params, "estimator.")
    form = r.get("form")
    gravity = r.get("gravity")
    if form == "paper":
        gravity = "neglect"  # the paper's models neglect gravity (Eqs. 2 and 15)
    cfg = EstimatorConfig(
        model=r.get("model"),
        vehicle=vehicle,
        **known,
        form=form,
        gravity=gravity,
        atmosphere=r.get("atmosphere"),
        cl0=r.get("initial_estimate.cl"),
        cm_alpha0=r.get("initial_estimate.cm_alpha"),
        sigma0_state=tuple(r.get(f"initial_sigma.{n}") for n in "uvwpqr"),
        sigma0_cl=r.get("initial_sigma.cl"),
        sigma0_cm_alpha=r.get("initial_sigma.cm_alpha"),
        sigma_velocity=r.get("measurement_sigma.velocity"),
        sigma_rate=r.get("measurement_sigma.rate"),
        eta_floor=r.get("eta_floor"),
        substeps=r.get("substeps"),
        convergence_window=r.get("convergence.window"),
        convergence_threshold=r.get("convergence.threshold"),
        initial_state=read_initial_state(params, r.get("initial_estimate.state")),
        initial_attitude=(r.get("initial_estimate.phi"), r.get("initial_estimate.theta")),
        sigma0_attitude=(r.get("initial_sigma.phi"), r.get("initial_sigma.theta")),
        sigma0_ln_g=r.get("initial_sigma.ln_g"),
        sigma0_ln_g_rate=r.get("initial_sigma.ln_g_rate"),
        sigma_specific_force=r.get("measurement_sigma.specific_force"),
        sigma_attitude=r.get("measurement_sigma.attitude"),
        process_noise=tuple(r.get(f"process_noise.{n}") for n in PROCESS_NOISE),
        excitation_quantile=r.get("excitation_quantile"),
        consistency_window=r.get("consistency.window"),
        consistency_quantile=r.get("consistency.quantile"),
        consistency_mean_quantile=r.get("consistency.mean_quantile"),
        relative_sigma=r.get("convergence.relative_sigma"),
        jump_false_alarm=r.get("jump_false_alarm"),
        # Read and checked in the paper's form too, which estimates Eq. 21's pair whatever it says.
        parameters=(r.get("parameters"), PAPER_PARAMETERS)[form == "paper"],
        sigma0_priors=tuple(r.get(f"initial_sigma.{n}") for n in PRIOR_PARAMETERS),
        sigma0_bias=r.get("initial_sigma.bias"),
        bias_noise=r.get("bias_instability.value") ** 2 / r.get("bias_instability.time"),
        identified_fraction=r.get("identified_fraction"),
        measurements=r.get("measurements"),
        output_error_prior=r.get("output_error_prior"),
    )
    r.check_unknown(ignore=("estimator.input.",))
    if cfg.form == "paper" and cfg.measurements != "velocity":
        raise ParameterError(
            "parameter 'estimator.measurements' = 'imu': the paper's form measures u v w "
            "(Eq. 20); the IMU alone is the flight form's"
        )
    if cfg.measurements == "imu" and cfg.initial_state is None:
        raise ParameterError(
            "parameter 'estimator.initial_estimate.state' = 'first_sample': with "
            "estimator.measurements 'imu' no sample has a velocity; start from the entry "
            "state ('case': initial.* with initial_sigma.u/v/w, as tracked before the flight)"
        )
    return cfg


def read_initial_state(params: dict, source: str) -> tuple | None:
    """The filter's initial u v w p q r phi theta: the case's ``initial.*`` or None (the first sample)."""
    if source == "first_sample":
        return None
    ini = Reader(params, "initial.")
    return tuple(ini.get(k) for k in ("u", "v", "w", "p", "q", "r", "phi", "theta"))


@dataclass(frozen=True)
class NodeSettings:
    """The estimator node's own settings (``estimator_node.*``): read here, below the nodes, because
    the offline path and the CLI honour them too (the frame, the velocity layout, the QoS)."""

    timer_period: float
    frame_id: str
    qos_depth: int
    qos_reliability: str
    sigma_from_messages: bool
    velocity_type: str
    diagnostics_period: float
    stale_timeout: float
    reset_keeps_parameters: bool


def read_node_settings(params: dict) -> NodeSettings:
    """``estimator_node.*`` by the table's rules; raises ParameterError naming the culprit."""
    r = Reader(params, "estimator_node.")
    s = NodeSettings(
        timer_period=r.get("timer_period"),
        frame_id=r.get("frame_id"),
        qos_depth=r.get("qos_depth"),
        qos_reliability=r.get("qos_reliability"),
        sigma_from_messages=r.get("measurement_sigma_source") == "messages",
        velocity_type=r.get("velocity_type"),
        diagnostics_period=r.get("diagnostics.period"),
        stale_timeout=r.get("diagnostics.stale_timeout"),
        reset_keeps_parameters=r.get("reset_keeps_parameters"),
    )
    r.check_unknown()
    return s
