"""The flight case and the estimator settings as data: ROS 2 params in, SI values out.

Every quantity here is SI (m, kg, s, rad); ``config/table1.yaml`` documents how the paper's
imperial Table 1 was converted with the exact factors of :mod:`units`. Validation happens
once, here, so the simulator, the filter and the nodes can trust what they receive.
"""

from dataclasses import dataclass, replace

import numpy as np

from .atmosphere import ATMOSPHERES
from .flight_models import BIASES, MEASUREMENTS, PARAMETERS
from .params import ParameterError, Reader

MODELS = ("ratio", "kelsey")
CASE_NAMESPACES = ("vehicle.", "aero.", "environment.", "initial.", "sampling.", "noise.")   # the flight's
FORMS = ("flight", "paper")
PROCESS_NOISE = ("velocity", "rate", "attitude", "ln_g", "ln_g_rate", "cx", "cl", "cm_alpha", "cm_q", "cm_0",
                 "cm_alpha3")
PRIOR_PARAMETERS = ("cx", "cm_q", "cm_0", "cm_alpha3")   # a priori from known.*, with initial_sigma.*
PAPER_PARAMETERS = ("cl", "cm_alpha")                    # Eq. 21


@dataclass(frozen=True)
class Vehicle:
    """A body of revolution: transverse inertia ``iyy`` stands for both I_y and I_z."""
    diameter: float
    reference_area: float
    mass: float
    ixx: float
    iyy: float


MACH_COEFFICIENTS = ("cx", "cn_alpha", "cm_alpha", "cm_q", "cl")   # those with an ``<name>_per_mach`` slope


@dataclass(frozen=True)
class Aero:
    """The truth's aerodynamics: Eq. 2's linear, symmetric coefficients (per radian where it
    applies) at the initial Mach number, and what the paper leaves out (core/truth.py says how
    each enters; all 0 is Eq. 2): a trim moment ``cm_0``, a cubic static moment ``cm_alpha3``
    (per rad^3) and linear Mach slopes ``<c>_per_mach`` of MACH_COEFFICIENTS."""
    cx: float
    cn_alpha: float
    cm_alpha: float
    cm_q: float
    cl: float
    cm_0: float = 0.0
    cm_alpha3: float = 0.0
    cx_per_mach: float = 0.0
    cn_alpha_per_mach: float = 0.0
    cm_alpha_per_mach: float = 0.0
    cm_q_per_mach: float = 0.0
    cl_per_mach: float = 0.0


@dataclass(frozen=True)
class Case:
    """Everything that defines one truth flight and its measurements."""
    vehicle: Vehicle
    aero: Aero
    gravity: float
    atmosphere: str
    state0: tuple          # u v w p q r phi theta psi, SI
    altitude0: float
    dt: float
    duration: float
    truth_step: float
    sigma_velocity: float
    sigma_rate: float
    sigma_altitude: float
    sigma_specific_force: float    # per accelerometer axis
    specific_force_bias: tuple     # constant accelerometer bias, a_x a_y a_z
    seed: int

    def scaled_noise(self, variance_scale):
        """The same case with every measurement noise variance multiplied (Table 2, groups 4-5)."""
        s = float(np.sqrt(variance_scale))
        return replace(self, sigma_velocity=self.sigma_velocity * s, sigma_rate=self.sigma_rate * s,
                       sigma_altitude=self.sigma_altitude * s,
                       sigma_specific_force=self.sigma_specific_force * s)


def check_dt(name, dt, duration):
    """A sample interval must leave at least one interval in the flight."""
    if dt > duration:
        raise ParameterError(f"parameter '{name}' = {dt!r}: longer than sampling.duration = {duration!r}")


def read_vehicle(params):
    r = Reader(params, "vehicle.")
    vehicle = Vehicle(diameter=r.number("diameter", positive=True),
                      reference_area=r.number("reference_area", positive=True),
                      mass=r.number("mass", positive=True),
                      ixx=r.number("ixx", positive=True),
                      iyy=r.number("iyy", positive=True))
    r.check_unknown()
    return vehicle


def read_case(params):
    """The truth case from flat parameters (``vehicle.*``, ``aero.*``, ``environment.*``, ...)."""
    vehicle = read_vehicle(params)
    r = Reader(params, "aero.")
    aero = Aero(cx=r.number("cx"), cn_alpha=r.number("cn_alpha", positive=True),
                cm_alpha=r.number("cm_alpha"), cm_q=r.number("cm_q"), cl=r.number("cl"),
                cm_0=r.number("cm_0", 0.0), cm_alpha3=r.number("cm_alpha3", 0.0),
                **{f"{c}_per_mach": r.number(f"{c}_per_mach", 0.0) for c in MACH_COEFFICIENTS})
    r.check_unknown()
    env = Reader(params, "environment.")
    gravity = env.number("gravity", nonnegative=True)
    atmosphere = env.choice("atmosphere", tuple(ATMOSPHERES))
    env.check_unknown()
    ini = Reader(params, "initial.")
    state0 = tuple(ini.number(k) for k in ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi"))
    if not state0[0] > 0.0:
        raise ParameterError(f"parameter 'initial.u' = {state0[0]!r}: must be > 0 (flying forward)")
    altitude0 = ini.number("altitude")
    ini.check_unknown()
    smp = Reader(params, "sampling.")
    dt = smp.number("dt", positive=True)
    duration = smp.number("duration", positive=True)
    truth_step = smp.number("truth_step", positive=True)
    smp.check_unknown()
    check_dt("sampling.dt", dt, duration)
    noise = Reader(params, "noise.")
    case = Case(vehicle=vehicle, aero=aero, gravity=gravity, atmosphere=atmosphere,
                state0=state0, altitude0=altitude0, dt=dt, duration=duration, truth_step=truth_step,
                sigma_velocity=noise.number("velocity", nonnegative=True),
                sigma_rate=noise.number("rate", nonnegative=True),
                sigma_altitude=noise.number("altitude", nonnegative=True),
                sigma_specific_force=noise.number("specific_force", nonnegative=True),
                specific_force_bias=tuple(noise.numbers("specific_force_bias", 3)),
                seed=noise.integer("seed", minimum=0))
    noise.check_unknown()
    return case


@dataclass(frozen=True)
class EstimatorConfig:
    """The filter's beliefs and settings; coefficients in coefficient form for both models.

    The ratio model divides ``cx``, ``cm_q``, the initial coefficients and their sigmas by the
    filter's ``cn_alpha`` (Eq. 14): so a wrong ``cn_alpha`` (Table 3) enters the ratio model
    only through those known ratios and through the ratio-to-coefficient conversion.
    ``form`` picks the paper's models or the flight-grade ones (core/flight_models.py); the
    fields after ``initial_state`` are the flight form's.
    """
    model: str
    vehicle: Vehicle
    cx: float
    cn_alpha: float
    cm_q: float
    atmosphere: str
    cl0: float
    cm_alpha0: float
    sigma0_state: tuple     # u v w p q r
    sigma0_cl: float
    sigma0_cm_alpha: float
    sigma_velocity: float
    sigma_rate: float
    eta_floor: float
    substeps: int
    convergence_window: int
    convergence_threshold: float
    initial_state: tuple = None    # u v w p q r phi theta to start from; None: the first sample's
    form: str = "paper"
    gravity: str = "neglect"
    g: float = 0.0
    initial_attitude: tuple = (0.0, 0.0)      # phi theta when the first sample gives none
    sigma0_attitude: tuple = (0.0174533, 0.0174533)
    sigma0_ln_g: float = 0.0
    sigma0_ln_g_rate: float = 1.0
    sigma_specific_force: float = 0.05
    sigma_attitude: float = 0.0174533
    process_noise: tuple = (0.0,) * len(PROCESS_NOISE)     # spectral densities, PROCESS_NOISE order
    excitation_quantile: float = 0.99
    consistency_window: int = 20
    consistency_quantile: float = 0.999
    relative_sigma: float = 0.01
    jump_false_alarm: float = 1e-9
    parameters: tuple = PAPER_PARAMETERS     # the flight form's estimated parameters (flight_models.PARAMETERS)
    cm_0: float = 0.0
    cm_alpha3: float = 0.0
    cl: float = 0.0                           # Cl where it is not estimated
    sigma0_priors: tuple = (0.012, 4.0, 0.005, 1.0)     # initial sigma of PRIOR_PARAMETERS
    sigma0_bias: float = 0.1                  # m/s^2, each accelerometer axis
    bias_noise: float = 0.0                   # (m/s^2)^2/s, the biases' random walk
    identified_fraction: float = 0.5
    measurements: str = "velocity"            # flight form: u v w and the IMU, or 'imu' alone

    def prior(self, name):
        """(initial estimate, its sigma) of a parameter, coefficient form (biases in m/s^2)."""
        if name in BIASES:
            return 0.0, self.sigma0_bias
        if name == "cl":
            return self.cl0, self.sigma0_cl
        if name == "cm_alpha":
            return self.cm_alpha0, self.sigma0_cm_alpha
        return getattr(self, name), self.sigma0_priors[PRIOR_PARAMETERS.index(name)]

    @property
    def known(self):
        """Every coefficient's value where it is not estimated: known.* (Cm_alpha always is)."""
        return dict(cx=self.cx, cl=self.cl, cm_alpha=self.cm_alpha0, cm_q=self.cm_q, cm_0=self.cm_0,
                    cm_alpha3=self.cm_alpha3)

    def scaled(self, noise_variance=1.0, p0=1.0):
        """Table 2's groups 4-7: R or P0 scaled as a whole (sigmas by the square root)."""
        sr, sp = float(np.sqrt(noise_variance)), float(np.sqrt(p0))
        return replace(self, sigma_velocity=self.sigma_velocity * sr, sigma_rate=self.sigma_rate * sr,
                       sigma_specific_force=self.sigma_specific_force * sr,
                       sigma0_state=tuple(s * sp for s in self.sigma0_state),
                       sigma0_cl=self.sigma0_cl * sp, sigma0_cm_alpha=self.sigma0_cm_alpha * sp,
                       sigma0_priors=tuple(s * sp for s in self.sigma0_priors), sigma0_bias=self.sigma0_bias * sp)


def read_estimator(params):
    """The estimator settings from flat parameters (``vehicle.*``, ``known.*``, ``estimator.*``)."""
    vehicle = read_vehicle(params)
    k = Reader(params, "known.")
    known = dict(cx=k.number("cx"), cn_alpha=k.number("cn_alpha", positive=True), cm_q=k.number("cm_q"),
                 cl=k.number("cl"), cm_0=k.number("cm_0"), cm_alpha3=k.number("cm_alpha3"),
                 g=k.number("gravity", nonnegative=True))
    k.check_unknown()
    r = Reader(params, "estimator.")
    form = r.choice("form", FORMS)
    gravity = r.choice("gravity", ("attitude", "neglect"))
    if form == "paper":
        gravity = "neglect"               # the paper's models neglect gravity (Eqs. 2 and 15)
    cfg = EstimatorConfig(
        model=r.choice("model", MODELS), vehicle=vehicle, **known, form=form, gravity=gravity,
        atmosphere=r.choice("atmosphere", tuple(ATMOSPHERES)),
        cl0=r.number("initial_estimate.cl"), cm_alpha0=r.number("initial_estimate.cm_alpha"),
        sigma0_state=tuple(r.number(f"initial_sigma.{n}", positive=True) for n in "uvwpqr"),
        sigma0_cl=r.number("initial_sigma.cl", positive=True),
        sigma0_cm_alpha=r.number("initial_sigma.cm_alpha", positive=True),
        sigma_velocity=r.number("measurement_sigma.velocity", positive=True),
        sigma_rate=r.number("measurement_sigma.rate", positive=True),
        eta_floor=r.number("eta_floor", positive=True),
        substeps=r.integer("substeps", minimum=1),
        convergence_window=r.integer("convergence.window", minimum=1),
        convergence_threshold=r.number("convergence.threshold", positive=True),
        initial_state=read_initial_state(params, r.choice("initial_estimate.state", ("case", "first_sample"))),
        initial_attitude=(r.number("initial_estimate.phi"), r.number("initial_estimate.theta")),
        sigma0_attitude=(r.number("initial_sigma.phi", positive=True), r.number("initial_sigma.theta", positive=True)),
        sigma0_ln_g=r.number("initial_sigma.ln_g", nonnegative=True),
        sigma0_ln_g_rate=r.number("initial_sigma.ln_g_rate", positive=True),
        sigma_specific_force=r.number("measurement_sigma.specific_force", positive=True),
        sigma_attitude=r.number("measurement_sigma.attitude", positive=True),
        process_noise=tuple(r.number(f"process_noise.{n}", nonnegative=True) for n in PROCESS_NOISE),
        excitation_quantile=_probability(r, "excitation_quantile"),
        consistency_window=r.integer("consistency.window", minimum=1),
        consistency_quantile=_probability(r, "consistency.quantile"),
        relative_sigma=r.number("convergence.relative_sigma", positive=True),
        jump_false_alarm=_probability(r, "jump_false_alarm"),
        parameters=(read_parameters(r), PAPER_PARAMETERS)[form == "paper"],
        sigma0_priors=tuple(r.number(f"initial_sigma.{n}", positive=True) for n in PRIOR_PARAMETERS),
        sigma0_bias=r.number("initial_sigma.bias", positive=True),
        bias_noise=r.number("bias_instability.value", nonnegative=True) ** 2
        / r.number("bias_instability.time", positive=True),
        identified_fraction=_probability(r, "identified_fraction"),
        measurements=r.choice("measurements", MEASUREMENTS))
    r.check_unknown(ignore=("estimator.input.",))
    if cfg.form == "paper" and cfg.measurements != "velocity":
        raise ParameterError("parameter 'estimator.measurements' = 'imu': the paper's form measures u v w "
                             "(Eq. 20); the IMU alone is the flight form's")
    if cfg.measurements == "imu" and cfg.initial_state is None:
        raise ParameterError("parameter 'estimator.initial_estimate.state' = 'first_sample': with "
                             "estimator.measurements 'imu' no sample has a velocity; start from the entry "
                             "state ('case': initial.* with initial_sigma.u/v/w, as tracked before the flight)")
    return cfg


def read_parameters(reader):
    """The flight form's estimated parameters: each of flight_models.PARAMETERS at most once
    (read and checked in the paper's form too, which estimates Eq. 21's pair whatever it says)."""
    names = reader.texts("parameters")
    reader._note("parameters", "strings", rule="any of " + ", ".join(PARAMETERS) + ", each once")
    bad = [n for n in names if n not in PARAMETERS]
    if bad or len(set(names)) != len(names) or not names:
        raise ParameterError(f"parameter '{reader.prefix}parameters' = {list(names)!r}: must list each of "
                             f"{', '.join(PARAMETERS)} at most once (at least one)")
    return tuple(p for p in PARAMETERS if p in names)


def _probability(reader, key):
    value = reader.number(key)
    reader._note(key, "float", 0.0, 1.0, "a probability in (0, 1)")
    if not 0.0 < value < 1.0:
        raise ParameterError(f"parameter '{reader.prefix}{key}' = {value!r}: must be a probability in (0, 1)")
    return value


def read_initial_state(params, source):
    """The filter's initial u v w p q r phi theta: the case's ``initial.*`` or None (the first sample)."""
    if source == "first_sample":
        return None
    ini = Reader(params, "initial.")
    return tuple(ini.number(k) for k in ("u", "v", "w", "p", "q", "r", "phi", "theta"))
