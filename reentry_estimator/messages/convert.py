"""Messages <-> core values, in one place. SI units (REP 103), body axes FRD (REP 147).

Topic table (the names: topics.py; relative ones move with a namespace or a remapping):

| topic                        | type                                   | content                                      |
|------------------------------|----------------------------------------|----------------------------------------------|
| imu                          | sensor_msgs/Imu                        | p q r (rad/s), specific force (m/s^2)        |
| velocity                     | geometry_msgs/TwistWithCovarianceStamped | measured u v w (m/s), p q r (rad/s)        |
| lateral_acceleration         | geometry_msgs/Vector3Stamped           | lateral specific force (0, a_y, a_z) (m/s^2) |
| altitude                     | geometry_msgs/PointStamped             | z = altitude (m), frame ENU ``map``          |
| truth/state                  | nav_msgs/Odometry                      | true NED pose, body twist                    |
| truth/coefficients           | geometry_msgs/Vector3Stamped           | true (Cl, Cm_alpha, CN_alpha)                |
| estimate/state               | geometry_msgs/TwistWithCovarianceStamped | estimated u v w p q r and covariance       |
| estimate/coefficients        | geometry_msgs/Vector3Stamped           | (Cl, Cm_alpha, CN_alpha of the filter)       |
| estimate/coefficient_sigmas  | geometry_msgs/Vector3Stamped           | 1-sigma of (Cl, Cm_alpha), z = 0             |
| estimate/ratios              | geometry_msgs/Vector3Stamped           | (Cx, Cl, Cm_alpha) / CN_alpha, NaN if known  |
| estimate/ratio_sigmas        | geometry_msgs/Vector3Stamped           | their 1-sigma, NaN likewise                  |
| estimate/converged           | std_msgs/Bool (transient local)        | the convergence flag                         |
| /diagnostics                 | diagnostic_msgs/DiagnosticArray        | level, counters, eps, Tf, every parameter    |

TwistWithCovarianceStamped is the standard stamped type for a body velocity with its
covariance; the velocity "twist" carries the measured rates as well, so it is a complete
body-rate-and-velocity measurement on its own. Vector3Stamped carries the pair of
coefficients, the third component holding CN_alpha, and the ratios over CN_alpha of Eq. 20's
Cx, Cl and Cm_alpha: the ratio model's own states, which need no CN_alpha (with Cx estimated
it assumes no coefficient at all; only the coefficients take CN_alpha). A coefficient the
filter takes as known has NaN there: its value is a parameter, not an estimate. The whole
estimated vector (biases, Cm_q, ...) with prior sigmas, identification and correlations goes in
/diagnostics, as named values: a Float64MultiArray would have no stamp to join it to the
estimates and no names for its elements, and every topic is one more publish in each sample the
node handles.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from typing import TYPE_CHECKING, Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, TwistStamped, TwistWithCovarianceStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool

from ..core.flight_models import BIASES
from ..core.truth import quaternion_from_euler
from . import topics

if TYPE_CHECKING:
    from ..core.estimator import Estimate, Sample
    from ..core.truth import Flight

Vector = Sequence[float]
# A converter's (stamp ns, values, variances or None, keyword arguments of SampleAssembler.add).
Values = tuple[int, tuple[float, ...], tuple[float, ...] | None, dict[str, Any]]
Converter = Callable[[Any], Values]

__all__ = [
    "Bool",
    "Clock",
    "DiagnosticArray",
    "Imu",
    "Odometry",
    "PointStamped",
    "TwistStamped",
    "TwistWithCovarianceStamped",
    "Vector3Stamped",
]


def to_time(stamp: int) -> Time:
    """Integer nanoseconds to builtin_interfaces/Time."""
    sec, nanosec = divmod(int(stamp), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def from_time(time: Time) -> int:
    """builtin_interfaces/Time to integer nanoseconds."""
    return time.sec * 1_000_000_000 + time.nanosec


def _diag3(values: Vector) -> list[float]:
    a, b, c = values
    return [float(a), 0.0, 0.0, 0.0, float(b), 0.0, 0.0, 0.0, float(c)]


def _diag6(values: Vector) -> list[float]:
    cov = [0.0] * 36
    for i, v in enumerate(values):
        cov[7 * i] = float(v)
    return cov


def _header(msg: Any, stamp: int, frame_id: str) -> Any:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp), 1_000_000_000)
    msg.header.frame_id = frame_id
    return msg


# Simulator side: core values to messages.


def imu_message(
    stamp: int,
    frame_id: str,
    rates: Vector,
    specific_force: Vector,
    rate_variance: float,
    force_variance: float,
    orientation: Vector | None = None,
    msg: Imu | None = None,
) -> Imu:
    """REP 145: orientation covariance element 0 = -1 marks the orientation as not provided.

    ``msg`` to refill one, here and in every builder below: a publisher's hot path (publish copies
    it out), where a kept message is refilled rather than made each sample. A refilled message gets every
    field a new one would, so what is published never depends on what was published before.
    """
    msg = _header(msg or Imu(), stamp, frame_id)
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = map(float, rates)
    msg.angular_velocity_covariance = _diag3([rate_variance] * 3)
    a = msg.linear_acceleration
    a.x, a.y, a.z = map(float, specific_force)
    msg.linear_acceleration_covariance = _diag3([force_variance] * 3)
    o = msg.orientation
    if orientation is None:
        o.x, o.y, o.z, o.w = 0.0, 0.0, 0.0, 1.0
        msg.orientation_covariance = [-1.0] + [0.0] * 8
    else:
        o.x, o.y, o.z, o.w = map(float, orientation)
        msg.orientation_covariance = [0.0] * 9
    return msg


def velocity_message(
    stamp: int,
    frame_id: str,
    velocity: Vector,
    rates: Vector,
    velocity_variance: float,
    rate_variance: float,
    msg: TwistWithCovarianceStamped | None = None,
) -> TwistWithCovarianceStamped:
    msg = _header(msg or TwistWithCovarianceStamped(), stamp, frame_id)
    t = msg.twist.twist
    t.linear.x, t.linear.y, t.linear.z = map(float, velocity)
    t.angular.x, t.angular.y, t.angular.z = map(float, rates)
    msg.twist.covariance = _diag6([velocity_variance] * 3 + [rate_variance] * 3)
    return msg


def lateral_message(
    stamp: int, frame_id: str, a_y: float, a_z: float, msg: Vector3Stamped | None = None
) -> Vector3Stamped:
    return vector_message(stamp, frame_id, 0.0, a_y, a_z, msg)


def altitude_message(
    stamp: int, altitude: float, frame_id: str = "map", msg: PointStamped | None = None
) -> PointStamped:
    msg = _header(msg or PointStamped(), stamp, frame_id)
    msg.point.x, msg.point.y, msg.point.z = 0.0, 0.0, float(altitude)
    return msg


def truth_state_message(
    stamp: int, world_frame: str, body_frame: str, truth_row: Vector, quaternion: Vector, msg: Odometry | None = None
) -> Odometry:
    """truth_row: TRUTH_STATES (u v w p q r phi theta psi north east down)."""
    msg = _header(msg or Odometry(), stamp, world_frame)
    msg.child_frame_id = body_frame
    p = msg.pose.pose.position
    p.x, p.y, p.z = map(float, truth_row[9:12])
    o = msg.pose.pose.orientation
    o.x, o.y, o.z, o.w = map(float, quaternion)
    t = msg.twist.twist
    t.linear.x, t.linear.y, t.linear.z = map(float, truth_row[0:3])
    t.angular.x, t.angular.y, t.angular.z = map(float, truth_row[3:6])
    return msg


def vector_message(
    stamp: int, frame_id: str, x: float, y: float, z: float, msg: Vector3Stamped | None = None
) -> Vector3Stamped:
    msg = _header(msg or Vector3Stamped(), stamp, frame_id)
    msg.vector.x, msg.vector.y, msg.vector.z = float(x), float(y), float(z)
    return msg


def clock_message(stamp: int, msg: Clock | None = None) -> Clock:
    msg = msg or Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(int(stamp), 1_000_000_000)
    return msg


FLIGHT_TOPICS = {  # what a simulated flight publishes (and records), by relative topic name
    topics.IMU: Imu,
    topics.VELOCITY: TwistWithCovarianceStamped,
    topics.LATERAL_ACCELERATION: Vector3Stamped,
    topics.ALTITUDE: PointStamped,
    topics.TRUTH_STATE: Odometry,
    topics.TRUTH_COEFFICIENTS: Vector3Stamped,
}


def type_name(cls: type) -> str:
    """'sensor_msgs/msg/Imu' for the class sensor_msgs.msg.Imu."""
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


def flight_messages(
    flight: Flight,
    samples: Sequence[Sample],
    k: int,
    frame_id: str = "base_link_frd",
    world_frame_id: str = "map_ned",
    publish_orientation: bool = False,
    out: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Sample k of a simulated flight as {topic: message}, for FLIGHT_TOPICS; ``out``: the
    messages of an earlier call, to refill (the simulator's hot path).

    ``samples`` are the flight's core samples (their stamps and measured values), so the
    simulator node and a recorded bag carry exactly what the offline core sees.
    """
    c, f, sample, out = flight.case, flight, samples[k], out or {}
    stamp = sample.stamp
    truth = f.truth[k]
    quaternion = quaternion_from_euler(*truth[6:9])
    a_y, a_z = f.measured_lateral[k]
    return {
        topics.IMU: imu_message(
            stamp,
            frame_id,
            sample.measured[3:],
            f.measured_specific_force[k],
            c.sigma_rate**2,
            c.sigma_specific_force**2,
            quaternion if publish_orientation else None,
            out.get(topics.IMU),
        ),
        topics.VELOCITY: velocity_message(
            stamp,
            frame_id,
            sample.measured[:3],
            sample.measured[3:],
            c.sigma_velocity**2,
            c.sigma_rate**2,
            out.get(topics.VELOCITY),
        ),
        topics.LATERAL_ACCELERATION: lateral_message(stamp, frame_id, a_y, a_z, out.get(topics.LATERAL_ACCELERATION)),
        topics.ALTITUDE: altitude_message(stamp, sample.altitude, msg=out.get(topics.ALTITUDE)),
        topics.TRUTH_STATE: truth_state_message(
            stamp, world_frame_id, frame_id, truth, quaternion, out.get(topics.TRUTH_STATE)
        ),
        topics.TRUTH_COEFFICIENTS: vector_message(
            stamp, frame_id, c.aero.cl, c.aero.cm_alpha, c.aero.cn_alpha, out.get(topics.TRUTH_COEFFICIENTS)
        ),
    }


# Estimator side: messages to core values. Each returns (stamp, values, variances, extras), the
# extras being keyword arguments of SampleAssembler.add.


def euler_from_quaternion(x: float, y: float, z: float, w: float) -> tuple[float, float]:
    """3-2-1 roll phi and pitch theta of a body FRD attitude relative to NED (quaternion_from_euler's inverse)."""
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    return phi, theta


def rates_from_imu(msg: Imu) -> Values:
    """Rates, and the IMU's specific force and (REP 145: unless covariance[0] is -1) its attitude.

    The variances are those of p q r, then of a_x a_y a_z (the flight form measures them too).
    """
    w = msg.angular_velocity
    c = msg.angular_velocity_covariance
    a = msg.linear_acceleration
    ca = msg.linear_acceleration_covariance
    o = msg.orientation
    attitude = None if msg.orientation_covariance[0] == -1.0 else euler_from_quaternion(o.x, o.y, o.z, o.w)
    return (
        from_time(msg.header.stamp),
        (w.x, w.y, w.z),
        (c[0], c[4], c[8], ca[0], ca[4], ca[8]),
        {"specific_force": (a.x, a.y, a.z), "attitude": attitude},
    )


def velocity_from_twist(msg: TwistWithCovarianceStamped | Odometry) -> Values:
    """A TwistWithCovarianceStamped, or an Odometry: REP 105 puts its twist in the child (body)
    frame, as the filter's u v w are, and both hold it as ``msg.twist`` with its covariance."""
    v = msg.twist.twist.linear
    c = msg.twist.covariance
    return from_time(msg.header.stamp), (v.x, v.y, v.z), (c[0], c[7], c[14]), {}


def velocity_from_twist_stamped(msg: TwistStamped) -> Values:
    """No covariance in the message: the variances are 'unknown' (0), so the parameters' hold."""
    v = msg.twist.linear
    return from_time(msg.header.stamp), (v.x, v.y, v.z), (0.0, 0.0, 0.0), {}


def velocity_as(kind: type, msg: TwistWithCovarianceStamped, world_frame_id: str = "map_ned", out: Any = None) -> Any:
    """The simulator's TwistWithCovarianceStamped ``msg`` as a message of class ``kind``; ``out``
    to refill one. Its header is its own (the Odometry's frame is the world's, not ``msg``'s);
    its twist is ``msg``'s, shared, not copied."""
    if kind is TwistWithCovarianceStamped:
        return msg
    out = out or kind()
    stamp = msg.header.stamp
    out.header.stamp.sec, out.header.stamp.nanosec = stamp.sec, stamp.nanosec
    if kind is TwistStamped:
        out.header.frame_id = msg.header.frame_id
        out.twist = msg.twist.twist
    else:
        out.header.frame_id, out.child_frame_id = world_frame_id, msg.header.frame_id
        out.twist = msg.twist
    return out


def lateral_from_vector(msg: Vector3Stamped) -> Values:
    """A = sqrt(a_y^2 + a_z^2), Eq. 12."""
    return from_time(msg.header.stamp), (math.hypot(msg.vector.y, msg.vector.z),), None, {}


def altitude_from_point(msg: PointStamped) -> Values:
    return from_time(msg.header.stamp), (msg.point.z,), None, {}


# The message types a velocity may come in (a navigation solution's, a recording's), by name.
VELOCITY_TYPES: dict[str, tuple[type, Converter]] = {
    "TwistWithCovarianceStamped": (TwistWithCovarianceStamped, velocity_from_twist),
    "TwistStamped": (TwistStamped, velocity_from_twist_stamped),
    "Odometry": (Odometry, velocity_from_twist),
}


def accepted(name: str) -> dict[str, tuple[type, Converter]]:
    """{ROS type name: (class, converter)} an input may be given as."""
    if name == "velocity":
        return {type_name(cls): (cls, fn) for cls, fn in VELOCITY_TYPES.values()}
    _, cls, fn = INPUTS[name]
    return {type_name(cls): (cls, fn)}


# Input name (core/assembler.py) -> (topic relative to the node, message class, converter).
INPUTS: dict[str, tuple[str, type, Converter]] = {
    "rates": (topics.IMU, Imu, rates_from_imu),
    "velocity": (topics.VELOCITY, TwistWithCovarianceStamped, velocity_from_twist),
    "lateral_acceleration": (topics.LATERAL_ACCELERATION, Vector3Stamped, lateral_from_vector),
    "altitude": (topics.ALTITUDE, PointStamped, altitude_from_point),
}


# Estimator outputs.


def state_message(
    stamp: int,
    frame_id: str,
    state: Vector,
    covariance6: Sequence[float],
    msg: TwistWithCovarianceStamped | None = None,
) -> TwistWithCovarianceStamped:
    """Estimated u v w p q r with their 6x6 covariance (36 floats, row-major); ``msg`` to refill."""
    msg = _header(msg or TwistWithCovarianceStamped(), stamp, frame_id)
    t = msg.twist.twist
    t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z = map(float, state)
    msg.twist.covariance = covariance6
    return msg


RATIO_AXES = ("cx", "cl", "cm_alpha")  # estimate/ratios' x y z


def ratio_vectors(e: Estimate) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(ratios, sigmas) of estimate/ratios and estimate/ratio_sigmas from an Estimate: RATIO_AXES
    over the filter's CN_alpha, NaN for one the filter does not estimate."""
    where = dict(zip(e.names, zip(e.ratios, e.ratio_sigmas)))
    pairs = [where.get(n, (math.nan, math.nan)) for n in RATIO_AXES]
    return tuple(r for r, _ in pairs), tuple(s for _, s in pairs)


def identification(identified: bool) -> str:
    """The word a parameter is reported with: a sigma still near its prior's is no estimate."""
    return "identified" if identified else "not identified"


def parameter_fields(names: Sequence[str]) -> list[tuple[str, ...]]:
    """What is reported of the estimated parameters ``names``, in order, each as a tuple of words
    (a key: joined by spaces in /diagnostics, by '_' in the CSVs): per parameter P its value (P),
    sigma, prior sigma, for a coefficient its ratio over CN_alpha and that sigma, and whether it
    is identified; then the correlation of every pair (corr A B)."""
    fields = []
    for name in names:
        ratio = () if name in BIASES else ((name, "ratio"), (name, "ratio", "sigma"))
        fields += [(name,), (name, "sigma"), (name, "prior", "sigma"), *ratio, (name, "identified")]
    return fields + [("corr", a, b) for i, a in enumerate(names) for b in names[i + 1 :]]


def parameter_values(e: Estimate) -> list[Any]:
    """The values of ``parameter_fields(e.names)`` of an Estimate, in that order (identified: a bool)."""
    values = []
    for name, v, s, s0, r, rs, ok in zip(
        e.names, e.values, e.sigmas, e.prior_sigmas, e.ratios, e.ratio_sigmas, e.identified
    ):
        values += [v, s, s0, *(() if name in BIASES else (r, rs)), ok]
    n, corr = len(e.names), e.correlation.tolist()
    return values + [corr[i][j] for i in range(n) for j in range(i + 1, n)]


def parameter_items(e: Estimate) -> list[tuple[str, Any]]:
    """/diagnostics (key, value) of every estimated parameter of an Estimate (parameter_fields),
    after their names; identification in words."""
    return [("parameters", ", ".join(e.names))] + [
        (" ".join(f), identification(v) if f[-1] == "identified" else v)
        for f, v in zip(parameter_fields(e.names), parameter_values(e))
    ]


def consistency_items(e: Estimate) -> list[tuple[str, Any]]:
    """/diagnostics (key, value) of an Estimate's consistency tests and flags, then its time and
    stamp: what the estimator node and the estimates bag both publish after the convergence items."""
    return [
        ("nis mean", e.nis_mean),
        ("nis limit", e.nis_limit),
        ("innovation mean chi2", e.mean_chi2),
        ("innovation mean limit", e.mean_limit),
        ("consistent", e.consistent),
        ("cm_alpha updated", e.excited),
        ("t s", e.t),
        ("stamp ns", e.stamp),
    ]


INPUTS_STATUS = ": inputs"  # the name's end of an estimator's inputs status (beside its filter's)


def diagnostics_message(
    stamp: int,
    name: str,
    hardware_id: str,
    level: int,
    message: str,
    values: Iterable[tuple[str, Any]],
    more: Iterable[tuple[str, int, str, Iterable[tuple[str, Any]]]] = (),
) -> DiagnosticArray:
    """A DiagnosticArray of one status, and of ``more`` (name, level, message, values) of the same hardware."""
    statuses = [
        DiagnosticStatus(
            level=bytes([lv]),
            name=n,
            message=m,
            hardware_id=hardware_id,
            values=[KeyValue(key=k, value=str(v)) for k, v in vals],
        )
        for n, lv, m, vals in [(name, level, message, values), *more]
    ]
    msg = DiagnosticArray(status=statuses)
    msg.header.stamp = to_time(stamp)
    return msg
