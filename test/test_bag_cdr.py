"""bag/cdr.py, the light decoder of the estimator's inputs, against rclpy's deserialize.

Every value of every message of the input types, in the recorded bags, the fixtures written by
other tools and bags of every layout the inputs come in (frame ids of every length, so every
alignment padding occurs), must be what rclpy gives, of the same Python type; what the decoder
does not take must be left to rclpy (None), so that a corrupt message gets rclpy's verdict; and
estimation must give the same numbers bit for bit with the decoder and without it.
"""

import math
import struct
from pathlib import Path

import pytest
from conftest import CASE_FILE, ESTIMATOR_FILE
from rclpy.serialization import serialize_message
from ros_fixtures import flight_messages, table1_case

from reentry_estimator import offline
from reentry_estimator.bag import cdr
from reentry_estimator.bag.errors import BagError
from reentry_estimator.bag.messages import decode
from reentry_estimator.bag.reader import BagMessage, BagReader
from reentry_estimator.bag.writer import BagWriter
from reentry_estimator.core.assembler import read_assembler
from reentry_estimator.core.case import read_estimator
from reentry_estimator.core.params import load_params
from reentry_estimator.core.truth import quaternion_from_euler
from reentry_estimator.messages import convert

REPO = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).resolve().parent / "fixtures"  # copies of ../shared/fixtures (README there)
FRAMES = ["", "a", "ab", "abc", "abcd", "abcde", "abcdef", "abcdefg", "base_link_frd", "bäse"]


def assert_same(light, full, where):
    """Every field of the light message equal to the generated message's, and of its Python type."""
    if hasattr(light, "_fields"):
        for name in light._fields:
            assert_same(getattr(light, name), getattr(full, name), f"{where}.{name}")
    elif isinstance(light, tuple):  # a fixed array: rclpy gives a numpy array of float64
        assert len(light) == len(full), where
        for i, (a, b) in enumerate(zip(light, full)):
            assert type(a) is float and (a == b or (math.isnan(a) and math.isnan(b))), f"{where}[{i}]: {a!r} {b!r}"
    else:
        assert type(light) is type(full), f"{where}: {type(light)} vs {type(full)}"
        assert light == full or (isinstance(light, float) and math.isnan(light) and math.isnan(full)), (
            f"{where}: {light!r} vs {full!r}"
        )


def compare_bag(bag):
    """Compares every message of a type cdr takes; returns how many, per type."""
    counts = {}
    with BagReader(bag) as reader:
        for m in reader.messages():
            if m.type not in cdr.DECODERS:
                continue
            light = cdr.decode(m.type, m.data)
            assert light is not None, f"{bag}: {m.topic} at {m.log_time} ns left to rclpy"
            assert_same(light, decode(m.type, m.data), f"{bag}: {m.topic} at {m.log_time} ns")
            counts[m.type] = counts.get(m.type, 0) + 1
    return counts


@pytest.fixture(scope="module")
def layouts(tmp_path_factory):
    """A bag of 41 samples with every input type and layout: the IMU with and without its
    orientation, the velocity as each of its three types, frame ids of lengths 0 to 13 and UTF-8."""
    bag = tmp_path_factory.mktemp("cdr") / "layouts"
    types = {
        "/imu": convert.Imu,
        "/velocity": convert.TwistWithCovarianceStamped,
        "/twist": convert.TwistStamped,
        "/odom": convert.Odometry,
        "/lateral_acceleration": convert.Vector3Stamped,
        "/altitude": convert.PointStamped,
    }
    with BagWriter(bag) as out:
        for topic, cls in types.items():
            out.add_topic(topic, convert.type_name(cls))
        for k, m in enumerate(flight_messages(table1_case(duration=0.8))):
            frame, child = FRAMES[k % len(FRAMES)], FRAMES[(3 * k + 1) % len(FRAMES)]
            stamp = convert.from_time(m["imu"].header.stamp)
            for msg in m.values():
                msg.header.frame_id = frame
            if k % 2:
                m["imu"].orientation_covariance = [0.01] + [0.0] * 8
                o = m["imu"].orientation
                o.x, o.y, o.z, o.w = quaternion_from_euler(0.01 * k, -0.02, 0.3)
            odom = convert.velocity_as(convert.Odometry, m["velocity"], world_frame_id=child)
            for topic, msg in (
                ("/imu", m["imu"]),
                ("/velocity", m["velocity"]),
                ("/twist", convert.velocity_as(convert.TwistStamped, m["velocity"])),
                ("/odom", odom),
                ("/lateral_acceleration", m["lateral_acceleration"]),
                ("/altitude", m["altitude"]),
            ):
                out.write(topic, msg, stamp)
    return bag


def test_every_layout_decodes_as_rclpy_does(layouts):
    counts = compare_bag(layouts)
    assert set(counts) == set(cdr.DECODERS) and set(counts.values()) == {41}, counts


def test_the_recorded_bags_decode_as_rclpy_does():
    for group in range(1, 8):
        assert compare_bag(REPO / "bags" / f"table2_group{group}")


def test_a_real_recording_by_another_tool_decodes_as_rclpy_does():
    """Imu and Odometry of a robot, written by rosbags-convert: another serializer, real frame ids."""
    counts = compare_bag(FIXTURES / "imu" / "jackal_rl_test2")
    assert counts == {"sensor_msgs/msg/Imu": 3061, "nav_msgs/msg/Odometry": 3060}, counts


def imu_data(frame_id="base_link_frd"):
    msg = convert.imu_message(20_000_000, frame_id, (10.0, 0.1, -0.2), (-7.2, 0.5, -3.9), 0.01, 0.0025)
    return serialize_message(msg)


def with_frame_bytes(data, raw):
    """``data`` (an Imu of frame id 'base_link_frd') with the frame id's bytes replaced by ``raw``,
    its length field unchanged."""
    return data[:16] + raw + data[16 + len(raw) :]


@pytest.mark.parametrize(
    "why, data",
    [
        ("big-endian encapsulation", b"\x00\x00" + imu_data()[2:]),
        ("encapsulation options", imu_data()[:3] + b"\x01" + imu_data()[4:]),
        ("XCDR2 encapsulation", b"\x00\x07" + imu_data()[2:]),
        ("a byte short", imu_data()[:-1]),
        ("a byte over", imu_data() + b"\x00"),
        ("the header only", imu_data()[:16]),
        ("no NUL after the frame id", with_frame_bytes(imu_data(), b"base_link_frdX")),
        ("a NUL inside the frame id", with_frame_bytes(imu_data(), b"base\x00link_frd\x00")),
        ("not UTF-8", with_frame_bytes(imu_data(), b"base_link_fr\xff\x00")),
        ("a frame id past the end", imu_data()[:12] + struct.pack("<I", 1 << 20) + imu_data()[16:]),
        ("an empty string without its NUL", imu_data()[:12] + struct.pack("<I", 0) + imu_data()[16:]),
    ],
)
def test_what_it_does_not_take_is_left_to_rclpy(why, data):
    """None from cdr; offline's decoding then gives rclpy's message, or its error naming the place."""
    assert cdr.decode("sensor_msgs/msg/Imu", data) is None, why
    msg = BagMessage("/imu", "sensor_msgs/msg/Imu", 5, 5, data, Path("x.mcap"))
    try:
        expected = decode(msg.type, data)
    except BagError as error:
        with pytest.raises(BagError, match=r"^x.mcap: topic '/imu' at log time 5 ns: ") as raised:
            offline._decoded(msg)
        assert str(raised.value).endswith(str(error))
    else:
        assert offline._decoded(msg) == expected


def test_other_types_are_left_to_rclpy():
    assert cdr.decode("std_msgs/msg/String", b"\x00\x01\x00\x00\x01\x00\x00\x00\x00") is None


def estimates(bag, cfg, inputs, remaps):
    result = offline.estimate_bag(bag, cfg, inputs, remaps=remaps, keep=True)
    return (
        [
            (e.stamp, e.x, e.P.tobytes(), e.nis, e.coefficients, e.coefficient_sigmas, e.converged)
            for run in result.runs
            for e in run.estimates
        ],
        result.counts,
        result.truth,
    )


@pytest.mark.parametrize("velocity", ["/velocity", "/twist", "/odom"])
def test_estimates_are_the_same_bit_for_bit_with_rclpy_decoding(layouts, velocity, monkeypatch):
    params = load_params(CASE_FILE, ESTIMATOR_FILE)
    cfg, inputs = read_estimator(params), read_assembler(params)
    remaps = [] if velocity == "/velocity" else [f"{velocity}:=/velocity", "/velocity:=/unused"]
    light = estimates(layouts, cfg, inputs, remaps)
    monkeypatch.setattr(cdr, "decode", lambda type_name, data: None)
    # Every other IMU carries an orientation no flight has (pitch -0.02 rad against the flight's
    # -0.5): the filter rejects those 20 samples as outliers, the same with either decoding.
    assert len(light[0]) == 20 and light[1]["samples"] == 41
    assert light == estimates(layouts, cfg, inputs, remaps)
