"""The estimator's input messages decoded from their CDR by a few struct reads, without rclpy.

rclpy's deserialize builds the whole generated message (an object per nested message, numpy
arrays for the covariances), far more than the estimator takes from it. These types are
fixed fields but for their strings (``header.frame_id``, Odometry's ``child_frame_id``), so
every field is read at an offset computed from those lengths, into light named tuples that
have the generated message's attributes, with the same Python values (floats, ints, str; the
fixed arrays as tuples): messages/convert's to_values functions read them as they read the
generated messages, and stay the one conversion.

Only the common case is taken: little-endian plain CDR (encapsulation 0x0001, options 0), strings
that are NUL-terminated UTF-8 with no NUL inside, and exactly as many bytes as the fields fill
(alignment counted from the end of the 4-byte encapsulation header). For anything else, and
for any other type, :func:`decode` returns None, and the caller decodes with rclpy, which gives
the message or says what is wrong with it: so a corrupt message gets rclpy's verdict, never a
different one from here.
"""

from __future__ import annotations

import functools
import struct
from collections import namedtuple

_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR_LE, no options
_ORIGIN = len(_ENCAPSULATION)  # CDR aligns relative to the end of the encapsulation header
_HEADER = struct.Struct("<4siII")  # encapsulation, header.stamp.sec, .nanosec, frame_id length (NUL included)
_LENGTH = struct.Struct("<I")

Time = namedtuple("Time", "sec nanosec")
Header = namedtuple("Header", "stamp frame_id")
Vector3 = namedtuple("Vector3", "x y z")
Point = namedtuple("Point", "x y z")
Quaternion = namedtuple("Quaternion", "x y z w")
Pose = namedtuple("Pose", "position orientation")
PoseWithCovariance = namedtuple("PoseWithCovariance", "pose covariance")
Twist = namedtuple("Twist", "linear angular")
TwistWithCovariance = namedtuple("TwistWithCovariance", "twist covariance")
Imu = namedtuple(
    "Imu",
    "header orientation orientation_covariance angular_velocity angular_velocity_covariance "
    "linear_acceleration linear_acceleration_covariance",
)
TwistWithCovarianceStamped = namedtuple("TwistWithCovarianceStamped", "header twist")
TwistStamped = namedtuple("TwistStamped", "header twist")
Odometry = namedtuple("Odometry", "header child_frame_id pose twist")
Vector3Stamped = namedtuple("Vector3Stamped", "header vector")
PointStamped = namedtuple("PointStamped", "header point")
_new = tuple.__new__  # a named tuple made from its fields' tuple: what _make does, without its call


def _text(data, start, end):
    """The string of the bytes start..end (its NUL last), or None unless it is UTF-8 without another NUL."""
    return _string(bytes(data[start:end])) if start < end <= len(data) else None


@functools.lru_cache(maxsize=64)
def _string(raw):
    """_text of these bytes, cached: a bag's frame ids are a few strings, met in every message."""
    if raw.find(b"\x00") != len(raw) - 1:
        return None
    try:
        return raw[:-1].decode("utf-8")
    except UnicodeDecodeError:
        return None


def _header(data):
    """(the std_msgs/Header that every one of these types begins with, where its frame_id ends), or None."""
    if len(data) < _HEADER.size:
        return None
    encapsulation, sec, nanosec, length = _HEADER.unpack_from(data)
    frame_id = _text(data, _HEADER.size, _HEADER.size + length) if encapsulation == _ENCAPSULATION else None
    return None if frame_id is None else (_new(Header, (_new(Time, (sec, nanosec)), frame_id)), _HEADER.size + length)


def _floats(count):
    """A reader of ``count`` float64 at ``at`` (8-aligned from there), all that is left of the data,
    else None."""
    body = struct.Struct(f"<{count}d")

    def read(data, at):
        at += -(at - _ORIGIN) % 8
        return body.unpack_from(data, at) if len(data) == at + body.size else None

    return read


# After the strings: Imu's quaternion, vectors and covariances; a twist and its covariance; a twist;
# Odometry's pose, covariance, twist and covariance; a vector or a point.
_IMU, _TWIST_COV, _TWIST, _ODOMETRY, _VECTOR = _floats(37), _floats(42), _floats(6), _floats(85), _floats(3)


def _imu(data):
    header = _header(data)
    d = header and _IMU(data, header[1])
    if not d:
        return None
    return _new(
        Imu,
        (
            header[0],
            _new(Quaternion, d[0:4]),
            d[4:13],
            _new(Vector3, d[13:16]),
            d[16:25],
            _new(Vector3, d[25:28]),
            d[28:37],
        ),
    )


def _twist(d):
    return _new(Twist, (_new(Vector3, d[0:3]), _new(Vector3, d[3:6])))


def _twist_with_covariance_stamped(data):
    header = _header(data)
    d = header and _TWIST_COV(data, header[1])
    if not d:
        return None
    return _new(TwistWithCovarianceStamped, (header[0], _new(TwistWithCovariance, (_twist(d), d[6:42]))))


def _twist_stamped(data):
    header = _header(data)
    d = header and _TWIST(data, header[1])
    return _new(TwistStamped, (header[0], _twist(d))) if d else None


def _odometry(data):
    header = _header(data)
    if header is None:
        return None
    at = header[1] + (-(header[1] - _ORIGIN) % 4)
    if len(data) < at + _LENGTH.size:
        return None
    (length,) = _LENGTH.unpack_from(data, at)
    child = _text(data, at + _LENGTH.size, at + _LENGTH.size + length)
    d = child is not None and _ODOMETRY(data, at + _LENGTH.size + length)
    if not d:
        return None
    pose = PoseWithCovariance(Pose(_new(Point, d[0:3]), _new(Quaternion, d[3:7])), d[7:43])
    return Odometry(header[0], child, pose, TwistWithCovariance(_twist(d[43:49]), d[49:85]))


def _vector3_stamped(data):
    header = _header(data)
    d = header and _VECTOR(data, header[1])
    return _new(Vector3Stamped, (header[0], _new(Vector3, d))) if d else None


def _point_stamped(data):
    header = _header(data)
    d = header and _VECTOR(data, header[1])
    return _new(PointStamped, (header[0], _new(Point, d))) if d else None


DECODERS = {
    "sensor_msgs/msg/Imu": _imu,
    "geometry_msgs/msg/TwistWithCovarianceStamped": _twist_with_covariance_stamped,
    "geometry_msgs/msg/TwistStamped": _twist_stamped,
    "nav_msgs/msg/Odometry": _odometry,
    "geometry_msgs/msg/Vector3Stamped": _vector3_stamped,
    "geometry_msgs/msg/PointStamped": _point_stamped,
}


def decode(type_name: str, data: bytes) -> tuple | None:
    """The light message of CDR ``data`` of ``type_name``; None when this module does not take it
    (another type, another encoding, anything unexpected), for rclpy to decode."""
    decoder = DECODERS.get(type_name)
    return None if decoder is None else decoder(data)
