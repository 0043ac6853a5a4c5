"""The one table of the package's parameters: name, default, unit, rule, read-only, description.

Everything else about a parameter is made from its row here: its default (its value in
``config/*.yaml``, what a node declares, what a reader takes where it is optional), its comment
there (the files are written by ``python -m reentry_estimator.core.params --write config/``;
``test_core_params_table`` fails when one disagrees) and its ROS descriptor (``nodes/parameters.py``).
The files stay real ROS 2 params files, so ``--params-file`` gives a node and the offline CLI the
same values.

A rule names the :class:`~reentry_estimator.core.params.Reader` method that checks the value and
its options, so the check itself is written once, in that method; ``Reader.get`` applies it. A
reader that calls a typed method itself (the assembler's, the nodes' settings, Table 2's groups)
must call it with the table's rule: ``test_core_params_table`` runs every reader and compares.
Adding a parameter is a row here and its reader's ``get``; ``--write`` then puts it in its file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .atmosphere import ATMOSPHERES
from .flight_models import MEASUREMENTS, PARAMETERS


@dataclass(frozen=True)
class Rule:
    """A Reader method's name and its keyword options: what a value must be."""

    method: str
    options: tuple = ()

    @classmethod
    def of(cls, method: str, **options: Any) -> Rule:
        """The rule of ``method`` with the options that are set (False and None leave one out)."""
        return cls(method, tuple(sorted((k, v) for k, v in options.items() if v is not None and v is not False)))

    @property
    def kwargs(self) -> dict:
        return dict(self.options)

    def describe(self) -> tuple[str, float | None, float | None, str | None]:
        """(kind, low, high, text) for a ROS descriptor: its type, FloatingPointRange / IntegerRange
        bounds (None: unbounded) and the rule in words."""
        o = self.kwargs
        if self.method == "number":
            if o.get("positive"):
                return "float", 0.0, None, "> 0"
            if o.get("nonnegative"):
                return "float", 0.0, None, ">= 0"
            return "float", None, None, "finite"
        if self.method == "probability":
            return "float", 0.0, 1.0, "a probability in (0, 1)"
        if self.method == "integer":
            minimum = o.get("minimum")
            return "integer", minimum, None, None if minimum is None else f">= {minimum}"
        if self.method == "flag":
            return "bool", None, None, None
        if self.method == "text":
            return "string", None, None, "non-empty"
        if self.method == "choice":
            return "string", None, None, "one of " + ", ".join(o["choices"])
        if self.method == "texts":
            return "strings", None, None, None
        if self.method == "subset":
            return "strings", None, None, "any of " + ", ".join(o["choices"]) + ", each once"
        if self.method == "numbers":
            return "floats", None, None, f"{o['length']} finite numbers" if "length" in o else "finite numbers"
        raise ValueError(f"no Reader method '{self.method}'")


FINITE = Rule.of("number")
POSITIVE = Rule.of("number", positive=True)
NONNEGATIVE = Rule.of("number", nonnegative=True)
PROBABILITY = Rule.of("probability")
FLAG = Rule.of("flag")
TEXT = Rule.of("text")
TEXTS = Rule.of("texts")


def integer(minimum: int) -> Rule:
    return Rule.of("integer", minimum=minimum)


def choice(*choices: str) -> Rule:
    return Rule.of("choice", choices=tuple(choices))


def numbers(length: int | None = None) -> Rule:
    return Rule.of("numbers", length=length)


@dataclass(frozen=True)
class Spec:
    """One parameter. ``optional``: a params file may leave it out (then ``default`` holds);
    ``read_only``: fixed at start-up even in a node that takes changes at runtime."""

    name: str
    default: Any
    unit: str
    rule: Rule
    description: str = ""
    read_only: bool = False
    optional: bool = False

    @property
    def note(self) -> str:
        """Unit and description, as the params file's comment and the descriptor's text."""
        return ": ".join(t for t in (self.unit, self.description) if t)


def _rows(*rows: tuple) -> dict[str, Spec]:
    return {row[0]: Spec(*row[:5], **(row[5] if len(row) > 5 else {})) for row in rows}


OPTIONAL = {"optional": True}
FIXED = {"read_only": True}  # the estimator's: which topics it subscribes to, and their QoS, are set at creation
VELOCITY_TYPES = ("TwistWithCovarianceStamped", "TwistStamped", "Odometry")
MODELS = ("ratio", "kelsey")

CASE = _rows(
    ("vehicle.diameter", 0.381, "m", POSITIVE, "d = 1.25 ft"),
    ("vehicle.reference_area", 0.11399203008, "m^2", POSITIVE, "S = 1.227 ft^2"),
    ("vehicle.mass", 116.75122349765091, "kg", POSITIVE, "m = 8.0 slug"),
    ("vehicle.ixx", 2.0337269224971006, "kg m^2", POSITIVE, "I_x = 1.5 slug ft^2"),
    ("vehicle.iyy", 27.116358966628006, "kg m^2", POSITIVE, "I = 20.0 slug ft^2 (I_y = I_z)"),
    ("aero.cx", -0.06, "", FINITE, "axial force coefficient"),
    ("aero.cn_alpha", 4.0, "per rad", POSITIVE, "normal force slope"),
    ("aero.cm_alpha", -0.7, "per rad", FINITE, "static moment slope"),
    ("aero.cm_q", -20.0, "per rad", FINITE, "damping moment"),
    ("aero.cl", 0.0, "", FINITE, "roll moment coefficient"),
    ("aero.cm_0", 0.0, "", FINITE, "trim moment about the body y axis (body-fixed)", OPTIONAL),
    ("aero.cm_alpha3", 0.0, "per rad^3", FINITE, "Cm = Cm_alpha eta + Cm_alpha3 eta^3", OPTIONAL),
    (
        "aero.cx_per_mach",
        0.0,
        "per Mach",
        FINITE,
        "Cx(M) = cx + this (M - M0), M = V / a(h) with a from the 1976 "
        "atmosphere whatever gives the density, M0 the initial state's (aero.* hold at the start)",
        OPTIONAL,
    ),
    ("aero.cn_alpha_per_mach", 0.0, "per rad per Mach", FINITE, "CN_alpha(M) = cn_alpha + this (M - M0)", OPTIONAL),
    ("aero.cm_alpha_per_mach", 0.0, "per rad per Mach", FINITE, "Cm_alpha(M) = cm_alpha + this (M - M0)", OPTIONAL),
    ("aero.cm_q_per_mach", 0.0, "per Mach", FINITE, "Cm_q(M) = cm_q + this (M - M0)", OPTIONAL),
    ("aero.cl_per_mach", 0.0, "per Mach", FINITE, "Cl(M) = cl + this (M - M0)", OPTIONAL),
    (
        "aero.cx_walk",
        0.0,
        "1/s",
        NONNEGATIVE,
        "density q of a random walk added to Cx (what the filter's process_noise.cx models): "
        "increments N(0, q h) at the truth's RK4 steps h = sampling.truth_step, linear between, drawn from noise.seed",
        OPTIONAL,
    ),
    ("aero.cn_alpha_walk", 0.0, "1/(rad^2 s)", NONNEGATIVE, "the same for CN_alpha", OPTIONAL),
    ("aero.cm_alpha_walk", 0.0, "1/(rad^2 s)", NONNEGATIVE, "the same for Cm_alpha", OPTIONAL),
    ("aero.cm_q_walk", 0.0, "1/(rad^2 s)", NONNEGATIVE, "the same for Cm_q", OPTIONAL),
    ("aero.cl_walk", 0.0, "1/s", NONNEGATIVE, "the same for Cl", OPTIONAL),
    ("aero.cm_0_walk", 0.0, "1/s", NONNEGATIVE, "the same for Cm_0", OPTIONAL),
    ("aero.cm_alpha3_walk", 0.0, "1/(rad^6 s)", NONNEGATIVE, "the same for Cm_alpha3", OPTIONAL),
    ("environment.gravity", 9.8066352, "m/s^2", NONNEGATIVE, "g = 32.174 ft/s^2"),
    ("environment.atmosphere", "kelsey", "", choice(*ATMOSPHERES), "Eq. 7 ('us1976': U.S. Standard Atmosphere 1976)"),
    ("initial.u", 3657.6, "m/s", FINITE, "12,000 ft/s"),
    ("initial.v", 0.0, "m/s", FINITE),
    ("initial.w", 63.843408, "m/s", FINITE, "209.46 ft/s (alpha = 1.0 deg)"),
    ("initial.p", 10.0, "rad/s", FINITE, "roll rate"),
    ("initial.q", 0.0, "rad/s", FINITE, "pitch rate"),
    ("initial.r", 0.0, "rad/s", FINITE, "yaw rate"),
    ("initial.phi", 0.0, "rad", FINITE, "roll"),
    ("initial.theta", -0.5, "rad", FINITE, "pitch"),
    ("initial.psi", 0.0, "rad", FINITE, "yaw"),
    ("initial.altitude", 30480.0, "m", FINITE, "z = -100,000 ft (z down)"),
    ("sampling.dt", 0.02, "s", POSITIVE, "the paper's Dt"),
    ("sampling.duration", 2.0, "s", POSITIVE, '"a flight trajectory section of about 2 s"'),
    ("sampling.truth_step", 0.001, "s", POSITIVE, "RK4 step of the truth, independent of dt"),
    ("noise.velocity", 0.963168, "m/s", NONNEGATIVE, "u v w: 3.16 ft/s"),
    ("noise.rate", 0.1, "rad/s", NONNEGATIVE, "p q r"),
    ("noise.altitude", 0.0, "m", NONNEGATIVE, "h for the K-model: noise-free, as in the paper"),
    (
        "noise.specific_force",
        0.05,
        "m/s^2",
        NONNEGATIVE,
        "per accelerometer axis (~5 mg, tactical grade); A = "
        "hypot(a_y, a_z) of the noisy axes. The paper's A is noise-free: the paper command and Table 2 bags use 0",
    ),
    ("noise.specific_force_bias", [0.0, 0.0, 0.0], "m/s^2", numbers(3), "constant accelerometer bias a_x a_y a_z"),
    ("noise.seed", 1, "", integer(0), "of the noise generator"),
)

ESTIMATOR = _rows(
    ("known.cx", -0.06, "", FINITE, "axial force coefficient"),
    (
        "known.cn_alpha",
        4.0,
        "per rad",
        POSITIVE,
        "the filter's CN_alpha (Table 3 varies it); only turns ratios "
        "into coefficients when the ratio model estimates cx",
    ),
    ("known.cm_q", -20.0, "per rad", FINITE, "damping moment"),
    (
        "known.cl",
        0.0,
        "",
        FINITE,
        "where cl is not estimated (estimated, it starts from initial_estimate.cl): a body of revolution rolls freely",
    ),
    ("known.cm_0", 0.0, "", FINITE, "trim moment fixed in the body about its y axis"),
    ("known.cm_alpha3", 0.0, "per rad^3", FINITE, "Cm = Cm_alpha eta + Cm_alpha3 eta^3"),
    ("known.gravity", 9.8066352, "m/s^2", NONNEGATIVE, "32.174 ft/s^2, flight form with gravity: attitude"),
    (
        "estimator.form",
        "flight",
        "",
        choice("flight", "paper"),
        "'flight': gravity, accelerometers as sensors, "
        "process noise, consistency-checked convergence (core/flight_models.py); 'paper': Eqs. 2-7 / 14-19 exactly, "
        "as in Tables 2 and 3",
        FIXED,
    ),
    ("estimator.model", "ratio", "", choice(*MODELS), "'ratio' (Eqs. 14-19) or 'kelsey' (K-model, Eqs. 2-7)", FIXED),
    (
        "estimator.parameters",
        ["cx", "cl", "cm_alpha", "cm_q", "bias_ax", "bias_ay", "bias_az"],
        "",
        Rule.of("subset", choices=PARAMETERS),
        "flight form: what the filter estimates, of cx cl cm_alpha cm_q cm_0 "
        "cm_alpha3 (ratios over CN_alpha in the ratio model) and the accelerometer biases bias_ax bias_ay bias_az; "
        "the rest are known.* (cm_alpha is always estimated). The paper form is Eq. 21",
    ),
    (
        "estimator.measurements",
        "velocity",
        "",
        choice(*MEASUREMENTS),
        "flight form: 'velocity' (u v w and the IMU, "
        "Eq. 20's h) or 'imu' (the IMU alone, h = [a_x a_y a_z p q r]: the paper's closing model; u v w start from "
        "the entry state initial.* with initial_sigma.u/v/w, as tracked before the flight)",
        FIXED,
    ),
    ("estimator.atmosphere", "kelsey", "", choice(*ATMOSPHERES), "the K-model's density law: 'kelsey' is Eq. 7"),
    (
        "estimator.gravity",
        "attitude",
        "",
        choice("attitude", "neglect"),
        "flight form: 'attitude' (roll and pitch carried by the filter, or measured by Imu.orientation) or 'neglect'",
    ),
    (
        "estimator.initial_estimate.state",
        "case",
        "",
        choice("case", "first_sample"),
        "u v w p q r phi theta: 'case' "
        "(initial.* of the case file, the true initial state) or 'first_sample' (measured)",
    ),
    ("estimator.initial_estimate.phi", 0.0, "rad", FINITE, "roll with 'first_sample' and no IMU orientation"),
    ("estimator.initial_estimate.theta", -0.5, "rad", FINITE, "pitch with 'first_sample' and no IMU orientation"),
    ("estimator.initial_estimate.cl", 0.1, "", FINITE, "Cl"),
    ("estimator.initial_estimate.cm_alpha", -0.435, "per rad", FINITE, "Cm_alpha"),
    ("estimator.initial_sigma.u", 4.309872, "m/s", POSITIVE, "14.14 ft/s"),
    ("estimator.initial_sigma.v", 3.048, "m/s", POSITIVE, "10.0 ft/s"),
    ("estimator.initial_sigma.w", 3.048, "m/s", POSITIVE, "10.0 ft/s"),
    ("estimator.initial_sigma.p", 0.707, "rad/s", POSITIVE, "p"),
    ("estimator.initial_sigma.q", 0.707, "rad/s", POSITIVE, "q"),
    ("estimator.initial_sigma.r", 0.707, "rad/s", POSITIVE, "r"),
    ("estimator.initial_sigma.cl", 0.1, "", POSITIVE, "Cl"),
    ("estimator.initial_sigma.cm_alpha", 0.265, "per rad", POSITIVE, "Cm_alpha"),
    ("estimator.initial_sigma.cx", 0.012, "", POSITIVE, "20% of known.cx: a prediction's typical error"),
    ("estimator.initial_sigma.cm_q", 5.0, "per rad", POSITIVE, "25%, damping derivatives are the least certain"),
    ("estimator.initial_sigma.cm_0", 0.002, "", POSITIVE, "a 1 mm CG offset on this body gives ~2e-4"),
    ("estimator.initial_sigma.cm_alpha3", 20.0, "per rad^3", POSITIVE, "1% of Cm_alpha at 1 deg of incidence"),
    ("estimator.initial_sigma.bias", 0.1, "m/s^2", POSITIVE, "10 mg per accelerometer axis, turn-on bias"),
    ("estimator.initial_sigma.phi", 0.0174533, "rad", POSITIVE, "1 deg; flight form with gravity: attitude"),
    ("estimator.initial_sigma.theta", 0.0174533, "rad", POSITIVE, "1 deg, as phi"),
    (
        "estimator.initial_sigma.ln_g",
        0.0,
        "",
        NONNEGATIVE,
        "ln G, G = qbar S CN_alpha / m, beyond what the first "
        "sample's accelerations and velocity leave (added to it): Eq. 10 is exact within the model, so nothing; a real "
        "vehicle's departures from it (a normal force not linear in incidence) belong here",
    ),
    ("estimator.initial_sigma.ln_g_rate", 1.0, "1/s", POSITIVE, "d ln G / dt"),
    ("estimator.measurement_sigma.velocity", 0.963168, "m/s", POSITIVE, "3.16 ft/s"),
    ("estimator.measurement_sigma.rate", 0.1, "rad/s", POSITIVE, "p q r"),
    (
        "estimator.measurement_sigma.specific_force",
        0.05,
        "m/s^2",
        POSITIVE,
        "per accelerometer axis (flight-form ratio model)",
    ),
    (
        "estimator.measurement_sigma.attitude",
        0.0174533,
        "rad",
        POSITIVE,
        "an Imu.orientation that carries no covariance",
    ),
    ("estimator.process_noise.velocity", 1.4e-6, "m^2/s^3", NONNEGATIVE, "u v w"),
    ("estimator.process_noise.rate", 1.0e-10, "rad^2/s^3", NONNEGATIVE, "p q r"),
    ("estimator.process_noise.attitude", 1.0e-10, "rad^2/s", NONNEGATIVE, "phi theta"),
    ("estimator.process_noise.ln_g", 0.0, "1/s", NONNEGATIVE, "ln G"),
    ("estimator.process_noise.ln_g_rate", 5.0e-3, "1/s^3", NONNEGATIVE, "d ln G / dt"),
    ("estimator.process_noise.cl", 1.0e-13, "1/s", NONNEGATIVE, "Cl"),
    ("estimator.process_noise.cm_alpha", 1.0e-9, "1/(rad^2 s)", NONNEGATIVE, "Cm_alpha"),
    ("estimator.process_noise.cx", 7.5e-12, "1/s", NONNEGATIVE, "the same 4.6e-5 relative per sqrt(s) as cm_alpha"),
    ("estimator.process_noise.cm_q", 8.4e-7, "1/(rad^2 s)", NONNEGATIVE, "the same"),
    ("estimator.process_noise.cm_0", 0.0, "1/s", NONNEGATIVE, "a trim offset does not drift"),
    ("estimator.process_noise.cm_alpha3", 0.0, "1/(rad^6 s)", NONNEGATIVE, "Cm_alpha3"),
    ("estimator.bias_instability.value", 1.0e-3, "m/s^2", NONNEGATIVE, "0.1 mg, tactical grade, reached ..."),
    ("estimator.bias_instability.time", 100.0, "s", POSITIVE, "... over this time: q = value^2 / time"),
    (
        "estimator.identified_fraction",
        0.5,
        "",
        PROBABILITY,
        "a parameter is 'identified' once its sigma is below "
        "this fraction of its prior: the data then hold at least three times the prior's information",
    ),
    (
        "estimator.output_error_prior",
        True,
        "",
        FLAG,
        "identify and --method output-error: the initial estimate and sigma of the parameters "
        "are a priori information in the fit (the filter's prior), its bounds the posterior's; false: "
        "the likelihood alone",
    ),
    ("estimator.eta_floor", 0.0002, "rad", POSITIVE, "paper form: regularises A/eta where eta -> 0 (core/models.py)"),
    (
        "estimator.substeps",
        4,
        "",
        integer(1),
        "RK4 steps per sample interval (one leaves a +0.05% bias in Cm_alpha on "
        "the 10 rad/s coning; the paper form uses 1)",
    ),
    (
        "estimator.excitation_quantile",
        0.99,
        "",
        PROBABILITY,
        "flight form: Cm_alpha is held while the incidence is not resolved from zero at this chi-square(2) level",
    ),
    (
        "estimator.jump_false_alarm",
        1.0e-9,
        "",
        PROBABILITY,
        "flight form: an update whose NIS a consistent filter "
        "exceeds with this probability is an outlier (rejected, counted); twice in a row the state jumped (a looped "
        "replay, a gap): the states restart, the parameters stay",
    ),
    ("estimator.consistency.window", 20, "samples", integer(1), "of the windowed mean NIS and mean innovation"),
    (
        "estimator.consistency.quantile",
        0.999,
        "",
        PROBABILITY,
        "of the windowed NIS's chi-square (summed dof): above, inconsistent (ERROR), never 'converged'",
    ),
    (
        "estimator.consistency.mean_quantile",
        0.999,
        "",
        PROBABILITY,
        "of the windowed mean whitened innovation's chi-square (a dof per channel): above, inconsistent "
        "(ERROR), never 'converged'; each test's false alarm per window 1 - its quantile",
    ),
    ("estimator.convergence.window", 10, "samples", integer(1), "of the running mean of |eps_k|"),
    ("estimator.convergence.threshold", 0.007, "", POSITIVE, "chosen on group 1 of Table 2, then fixed"),
    (
        "estimator.convergence.relative_sigma",
        0.01,
        "",
        POSITIVE,
        "flight form: converged once sigma(Cm_alpha) <= 1% "
        "of |Cm_alpha| while the filter is consistent (a precision requirement)",
    ),
    ("estimator.input.tolerance", 0.0001, "s", NONNEGATIVE, "stamps this close belong to one sample"),
    ("estimator.input.reorder", 0.1, "s", NONNEGATIVE, "how far a topic's messages may arrive out of order"),
    (
        "estimator.input.timeout",
        60.0,
        "s",
        POSITIVE,
        "of data time a sample may wait for a silent input topic: the "
        "bound on what waits, far beyond any delay in transit",
    ),
    (
        "estimator.input.backward_jump",
        0.5,
        "s",
        POSITIVE,
        "(25 samples at Dt = 0.02 s; several Dt of any stream): an "
        "input this far from its topic's newest is one outlier (dropped, counted 'stamp') unless the topic's next "
        "input continues it; then, this much older than the last sample, time went back: a new run",
    ),
    (
        "estimator_node.timer_period",
        0.02,
        "s",
        POSITIVE,
        "of wall time between filter ticks (steady clock, under use_sim_time too: a tick takes all that has arrived)",
    ),
    ("estimator_node.frame_id", "base_link_frd", "", TEXT, "body FRD axes of the published state (REP 147)"),
    ("estimator_node.qos_depth", 1000, "", integer(1), "input and output history depth (reliable)", FIXED),
    (
        "estimator_node.qos_reliability",
        "reliable",
        "",
        choice("reliable", "best_effort"),
        "input reliability: 'reliable' or 'best_effort'",
        FIXED,
    ),
    (
        "estimator_node.measurement_sigma_source",
        "parameters",
        "",
        choice("parameters", "messages"),
        "R from 'parameters' or from the 'messages' covariances",
    ),
    (
        "estimator_node.reset_keeps_parameters",
        True,
        "",
        FLAG,
        "~/reset restarts the states from the next sample and "
        "keeps the parameters' estimates (flight form); false: all anew",
    ),
    (
        "estimator_node.velocity_type",
        "TwistWithCovarianceStamped",
        "",
        choice(*VELOCITY_TYPES),
        "the 'velocity' topic's type: that, TwistStamped or Odometry (its body-frame twist, REP 105)",
        FIXED,
    ),
    ("estimator_node.diagnostics.period", 1.0, "s", POSITIVE, "of wall time between /diagnostics messages"),
    (
        "estimator_node.diagnostics.stale_timeout",
        0.5,
        "s",
        POSITIVE,
        "of wall time without a new sample: inputs "
        "stale; with no input at all over two timer ticks, what waits is given up",
    ),
)

SIMULATOR = _rows(
    ("simulator.rate_factor", 1.0, "", NONNEGATIVE, "1: real time; 10: ten times faster; 0: as fast as it goes"),
    ("simulator.loop", False, "", FLAG, "start the flight again at the end (stamps go back)"),
    ("simulator.start_time", 0.0, "s", NONNEGATIVE, "stamp of the first sample"),
    ("simulator.frame_id", "base_link_frd", "", TEXT, "body FRD axes (REP 147)"),
    ("simulator.world_frame_id", "map_ned", "", TEXT, "the flat-earth NED frame of the truth pose"),
    ("simulator.publish_orientation", False, "", FLAG, "IMU orientation: true attitude, or unknown (REP 145)"),
    (
        "simulator.velocity_type",
        "TwistWithCovarianceStamped",
        "",
        choice(*VELOCITY_TYPES),
        "the 'velocity' topic's type: that, TwistStamped or Odometry (a navigation solution's layout)",
    ),
    ("simulator.publish_clock", True, "", FLAG, "publish /clock at every sample (the sim-time source)"),
    ("simulator.qos_depth", 1000, "", integer(1), "history depth of every publisher (reliable)"),
    (
        "simulator.wait_for_subscribers",
        2,
        "",
        integer(0),
        "hold the flight until this many subscriptions on the "
        "sensor topics, of nodes that read the IMU (2: one flight-form estimator's imu and velocity; 1: one reading "
        "the IMU alone; 0: fly at once, whoever listens)",
    ),
    ("simulator.start_delay", 0.5, "s", NONNEGATIVE, "of wall time after that, for the readers' side to match too"),
    (
        "simulator.unpaced_burst",
        1,
        "",
        integer(1),
        "samples per timer tick when unpaced, /clock after the last: more "
        "keeps an executor's wait cost off every sample, but a subscriber that takes one message a wait (not the "
        "estimator: it drains its inputs) then falls behind",
    ),
)

PLAYER = _rows(
    ("player.bag", "", "", TEXT, "a .mcap file, a bag folder, or a folder of split .mcap files"),
    ("player.rate", 1.0, "", NONNEGATIVE, "1: recorded pace; 10: ten times faster; 0: as fast as it goes"),
    ("player.start_offset", 0.0, "s", NONNEGATIVE, "after the bag's first message"),
    ("player.loop", False, "", FLAG, "play again from the start offset at the end (time goes back)"),
    ("player.topics", [""], "", TEXTS, 'topics to play ("" or none: all)'),
    ("player.remap", [""], "", TEXTS, "FROM:=TO, e.g. /imu/data:=/imu"),
    ("player.clock", True, "", FLAG, "publish /clock at every message (the sim-time source)"),
    (
        "player.qos_depth",
        1000,
        "",
        integer(1),
        "history depth of every publisher (reliable): at most this many messages of a topic go out unacknowledged",
    ),
    ("player.wait_for_subscribers", 0, "", integer(0), "hold playback until this many subscriptions are matched"),
    (
        "player.wait_for_topics",
        ["/imu", "/velocity"],
        "",
        TEXTS,
        'hold playback until each of these that it plays (as published, after remap) has a subscriber ("": none)',
    ),
    ("player.wait_timeout", 60.0, "s", POSITIVE, "to hold it before giving up (an error naming what it waited for)"),
    (
        "player.ack_timeout",
        10.0,
        "s",
        POSITIVE,
        "to wait for acknowledgements before stopping. A KEEP_LAST "
        "subscriber's DDS layer acknowledges on receipt, whatever its callbacks do, and asks for a lost sample again "
        "at the writer's next heartbeat (Fast DDS: every 3 s); more means its process is not running. Under Fast "
        "DDS's 20 s lease, after which it would be unmatched, missing messages with nothing said: the player gives "
        "up first, and says so",
    ),
    ("player.salvage", False, "", FLAG, "play what a damaged bag still holds, warning what was lost"),
    (
        "player.unpaced_burst",
        1,
        "",
        integer(1),
        "messages per timer tick when unpaced, /clock after the last: more "
        "keeps an executor's wait cost off every message, but a subscriber that takes one message a wait (not the "
        "estimator: it drains its inputs) then falls behind",
    ),
)

# Table 2's groups: (label, dt, noise_variance, p0) each.
GROUPS = (
    ("Dt = 0.02", 0.02, 1.0, 1.0),
    ("Dt = 0.01", 0.01, 1.0, 1.0),
    ("Dt = 0.03", 0.03, 1.0, 1.0),
    ("0.5 R", 0.02, 0.5, 1.0),
    ("2.0 R", 0.02, 2.0, 1.0),
    ("0.5 P0", 0.02, 1.0, 0.5),
    ("2.0 P0", 0.02, 1.0, 2.0),
)
PAPER = _rows(
    *[
        row
        for n, (label, dt, r, p0) in enumerate(GROUPS, 1)
        for row in (
            (f"table2.group{n}.case", label, "", TEXT, f"group {n}'s label"),
            (f"table2.group{n}.dt", dt, "s", POSITIVE, f"group {n}'s sample interval"),
            (f"table2.group{n}.noise_variance", r, "", POSITIVE, f"group {n}'s factor on R, data and filter"),
            (f"table2.group{n}.p0", p0, "", POSITIVE, f"group {n}'s factor on P0"),
        )
    ],
    ("table3.cn_alpha", [4.0, 4.4, 6.4], "per rad", numbers(), "CN_alpha in the filter; the truth keeps aero.cn_alpha"),
)

TABLE: dict[str, Spec] = {**CASE, **ESTIMATOR, **SIMULATOR, **PLAYER, **PAPER}

# The comment of a namespace, on its line in the params file and the description of a parameter without one.
SECTIONS = {
    "aero": "the truth's coefficients (dimensionless, per rad)",
    "initial": "body FRD velocity and rates, 3-2-1 Euler angles",
    "noise": "1-sigma, Gaussian, from the seeded generator",
    "known": "a priori coefficients: taken as known (Eq. 2 / Eq. 14) unless estimator.parameters lists them, "
    "then the initial estimate",
    "estimator.initial_estimate": "one initial sigma off the truth (coefficient form)",
    "estimator.initial_sigma": "Table 1, nominal standard deviations",
    "estimator.measurement_sigma": "R: Table 1 measurement noise",
    "estimator.bias_instability": "each accelerometer bias is a random walk of density",
    "estimator.consistency": "windowed NIS and mean whitened innovation, each against a chi-square quantile",
    "estimator.convergence": "paper form: running mean of |eps_k| / initial sigma of Cm_alpha",
    "estimator.input": "joining the input topics into samples (core/assembler.py)",
    "estimator_node": "ROS-only settings of the estimator node",
}

# Comment lines written above a namespace in its params file.
NOTES = {
    "estimator.process_noise": (
        "Flight form: white-noise spectral densities of what each state's model leaves out. Against a flat-earth "
        "rigid-body truth that is only the discretisation: RK4 at Dt = 0.02 s on a 10 rad/s coning leaves "
        "~(p Dt)^5/120 of the 64 m/s lateral velocity per step, 1.7e-4 m/s, i.e. (1.7e-4)^2 / Dt = 1.4e-6 "
        "m^2/s^3; of the ~0.5 rad/s q, r swing, 1.3e-6 rad/s, 1e-10 rad^2/s^3; the Euler kinematics are exact. "
        "ln G is carried at constant rate: what that leaves out is d2 ln G/dt2, -0.07 to -0.05 /s^2 measured on "
        "this descent (Eq. 7's curvature d2 ln rho/dh2 h'^2, h' = -1.76 km/s), held over ~1 s: 0.07^2 * 1 s = "
        "5e-3 /s^3. The coefficients are constant over the 2 s arc, not over a descent: Mach, Reynolds and "
        "rarefaction move them by ~1% in a few minutes, a random walk of 3.2e-5 /rad/sqrt(s) for Cm_alpha "
        "(0.045% in 100 s, 1% in 1.5 h at most) and 3.2e-7 /sqrt(s) for Cl. That also gives the filter a finite "
        "memory: over a long run its sigma levels off instead of shrinking below the model errors. A real flight "
        "leaves out more (Earth rotation, wind): raise these to what yours leaves out."
    ),
}


@dataclass(frozen=True)
class File:
    """A params file of config/: its header, the namespaces whose defaults it holds, and, for an
    experiment file, values it sets over other files' defaults (with the comment above them)."""

    header: str
    namespaces: tuple
    overrides: dict = field(default_factory=dict)
    overrides_note: str = ""
    flow: tuple = ()  # namespaces written as one-line mappings


FILES = {
    "table1.yaml": File(
        "The paper's Table 1 case (6-DOF re-entry, with gravity), in SI units.\n\n"
        "Conversions use exact factors (reentry_estimator/core/units.py): 1 ft = 0.3048 m, "
        "1 lbf = 4.4482216152605 N, 1 slug = 1 lbf s^2/ft = 14.593902937206364 kg. Values that are not exact "
        "decimals are given to 17 significant digits (exact to the double); test/test_core_case.py recomputes "
        "every one of them from the imperial table.",
        ("vehicle", "aero", "environment", "initial", "sampling", "noise"),
    ),
    "estimator.yaml": File(
        "Estimator defaults: the paper's filter for Table 1, in SI units. The vehicle constants (vehicle.*) come "
        "from the case file (config/table1.yaml); pass both.",
        ("known", "estimator", "estimator_node"),
    ),
    "simulator.yaml": File(
        "Simulator node settings (ROS only); the flight itself is config/table1.yaml.", ("simulator",)
    ),
    "player.yaml": File(
        "Bag player node settings (ROS only). The bag itself is given as 'player BAG' or player.bag.\n\n"
        "QoS: every played topic (and /clock) is published reliable, volatile, KEEP_LAST qos_depth, whatever the "
        "bag recorded as offered. A KEEP_LAST writer makes room by dropping its oldest sample, acknowledged or not "
        "(a subscriber that fell behind loses what its transport dropped and the writer no longer holds), so no "
        "topic ever has more than qos_depth messages that its reliable subscribers have not all acknowledged: at "
        "that count, and after the last message, playback waits for their acknowledgements (best-effort "
        "subscribers and /clock are not waited for), logging a wait over 0.1 s; a wait over ack_timeout stops the "
        "player (exit 1) naming, per topic, how many are unconfirmed and from where. The executable's writers "
        "heartbeat every 50 ms, not Fast DDS's 3 s (player_fastdds.xml, beside this).",
        ("player",),
    ),
    "paper.yaml": File(
        "The paper's numerical experiments: Table 2's seven groups and Table 3's filter CN_alpha values. Each group "
        "changes one thing of the Table 1 case (config/table1.yaml) and of the estimator defaults "
        "(config/estimator.yaml): the sample interval, the measurement noise variance R (both in the simulated "
        "data and in the filter), or the initial covariance P0.",
        ("table2", "table3"),
        overrides={"estimator.form": "paper", "estimator.substeps": 1, "noise.specific_force": 0.0},
        overrides_note="The paper's form of the filter and of the data: its models exactly (no gravity, A as an "
        "exact input, one RK4 step per sample, the eps rule) and its noise-free A (Fig. 3).",
        flow=tuple(f"table2.group{n}" for n in range(1, len(GROUPS) + 1)),
    ),
}
