"""The rosbag2-compatible MCAP writer (bag/writer.py, schemas.py, qos.py).

Bags of six standard types, as a folder and as a bare .mcap, uncompressed and zstd (lz4 once),
are read back by two readers that share no code with the writer or each other: rosbags
(AnyReader: on a folder it also requires metadata.yaml's QoS to equal the channels' and the
type hash to match the schema text) and mcap-ros2-support (decodes from the schema alone).
Decoded messages are compared field by field with what was written, never as bytes: Fast-CDR
leaves the alignment padding uninitialised. The rest pins what rosbag2 Jazzy writes: schema
layout, type hash, v9 QoS YAML, metadata.yaml and the ``rosbag2`` metadata records.
"""

import array
import warnings
from pathlib import Path

import pytest
import yaml
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped, TwistWithCovarianceStamped, Vector3Stamped
from mcap.reader import make_reader
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu

with warnings.catch_warnings():  # 0.6.0 warns on import (a copy of mcap_ros1's deprecation)
    warnings.simplefilter("ignore", DeprecationWarning)
    from mcap_ros2.reader import read_ros2_messages

from reentry_estimator.bag.errors import UnknownTypeError
from reentry_estimator.bag.qos import INFINITE, OfferedQos, qos_yaml
from reentry_estimator.bag.schemas import message_definition, share_dir, type_hash
from reentry_estimator.bag.writer import BagWriter

T0 = 1_700_000_000_000_000_000
N = 4  # messages per topic
SEPARATOR = "=" * 80
IMU_HASH = "RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b"


def stamp(ns):
    return Time(sec=ns // 10**9, nanosec=ns % 10**9)


def imu(i, t):
    m = Imu()
    m.header.stamp, m.header.frame_id = stamp(t), "imu_link"
    m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = 0.1 * i, -0.2, 0.3, 0.9
    m.orientation_covariance = [float(i * 10 + k) for k in range(9)]
    m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = 1e-3 * i, 2.5, -3.25
    m.angular_velocity_covariance = [0.5 * k for k in range(9)]
    m.linear_acceleration.x, m.linear_acceleration.z = -9.80665, 1.0 / (i + 3)
    m.linear_acceleration_covariance[4] = -1.0
    return m


def twist(i, t):
    m = TwistWithCovarianceStamped()
    m.header.stamp, m.header.frame_id = stamp(t), "base_link"
    m.twist.twist.linear.x, m.twist.twist.angular.z = 7000.0 + i, -0.125 * i
    m.twist.covariance = [float(k * k) + i for k in range(36)]
    return m


def vector(i, t):
    m = Vector3Stamped()
    m.header.stamp, m.header.frame_id = stamp(t), ""
    m.vector.x, m.vector.y, m.vector.z = 1e300, -1e-300, float(i)
    return m


def point(i, t):
    m = PointStamped()
    m.header.stamp, m.header.frame_id = stamp(t), "earth"
    m.point.x, m.point.y, m.point.z = 6.371e6 + i, -12.5, 120_000.0 - 1000 * i
    return m


def odometry(i, t):
    m = Odometry()
    m.header.stamp, m.header.frame_id, m.child_frame_id = stamp(t), "odom", "vehicle_Ä"
    m.pose.pose.position.x, m.pose.pose.orientation.w = 3.5 * i, 1.0
    m.pose.covariance[0], m.pose.covariance[35] = 0.01, 0.02 * (i + 1)
    m.twist.twist.linear.y, m.twist.covariance[7] = -i - 0.5, 4.0
    return m


def clock(i, t):
    return Clock(clock=stamp(t + 17 * i))


TOPICS = [  # topic, type, builder
    ("/imu/data", "sensor_msgs/msg/Imu", imu),
    ("/velocity", "geometry_msgs/msg/TwistWithCovarianceStamped", twist),
    ("/accel", "geometry_msgs/msg/Vector3Stamped", vector),
    ("/position", "geometry_msgs/msg/PointStamped", point),
    ("/odom", "nav_msgs/msg/Odometry", odometry),
    ("/clock", "rosgraph_msgs/msg/Clock", clock),
]
QOS = {
    "/clock": [
        OfferedQos(durability="transient_local", depth=1),
        OfferedQos(
            history="unknown",
            depth=0,
            reliability="best_effort",
            deadline=INFINITE,
            lifespan=INFINITE,
            liveliness="automatic",
            liveliness_lease_duration=INFINITE,
        ),
    ],
    "/imu/data": OfferedQos(reliability="best_effort"),
}

VARIANTS = [("folder", "none"), ("folder", "zstd"), ("bare", "none"), ("bare", "zstd"), ("folder", "lz4")]


def expected_messages():
    """(topic, log_time, publish_time, message) in log-time order, as the bags hold them."""
    out = []
    for i in range(N):
        for k, (topic, _, build) in enumerate(TOPICS):
            t = T0 + i * 20_000_000 + k * 1_000_000
            out.append((topic, t, t - 500 if topic == "/odom" else t, build(i, t)))
    return out


EXPECTED = expected_messages()


def write_bag(path, compression):
    with BagWriter(path, compression=compression, chunk_size=4096) as bag:  # several chunks
        for topic, type_name, _ in TOPICS:
            bag.add_topic(topic, type_name, QOS.get(topic))
        bag.add_topic("/never", "sensor_msgs/msg/Imu")  # a channel without messages
        for topic, t, pub, message in EXPECTED:
            if topic == "/clock":  # already-serialised CDR
                bag.write(topic, serialize_message(message), t)
            elif topic == "/odom":
                bag.write(topic, message, t, publish_time=pub)
            else:
                bag.write(topic, message, t)
    return path


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """{(form, compression): (path given to BagWriter, the .mcap file)}."""
    root = tmp_path_factory.mktemp("bags")
    out = {}
    for form, compression in VARIANTS:
        if form == "folder":
            path = write_bag(root / f"run_{compression}", compression)
            out[form, compression] = (path, path / f"run_{compression}_0.mcap")
        else:
            path = write_bag(root / f"run_{compression}.mcap", compression)
            out[form, compression] = (path, path)
    return out


def assert_same(written, decoded, where="msg"):
    """Every field of the rclpy message ``written`` equals the decoded one's, recursively."""
    for field in written.get_fields_and_field_types():
        w, d = getattr(written, field), getattr(decoded, field)
        if hasattr(w, "get_fields_and_field_types"):
            assert_same(w, d, f"{where}.{field}")
        elif isinstance(w, (str, bool, int, float)):
            assert d == w, f"{where}.{field}: {d!r} != {w!r}"
        else:  # numpy / array.array / list sequences
            assert [*d] == [*w], f"{where}.{field}: {[*d]} != {[*w]}"


# ---------------------------------------------------------------------- schema, hash, QoS


def test_imu_schema_has_the_rosbag2_layout():
    text = message_definition("sensor_msgs/msg/Imu")
    share = Path(share_dir("sensor_msgs"))
    root = (share / "msg" / "Imu.msg").read_text(encoding="utf-8")
    assert text.startswith(root + "\n" + SEPARATOR + "\nMSG: ")  # root verbatim, first
    sections = text.split("\n" + SEPARATOR + "\n")
    names = [s.split("\n", 1)[0] for s in sections[1:]]
    # Each dependency once, depth-first, each message's dependencies sorted (std::set).
    assert names == [
        "MSG: geometry_msgs/Quaternion",
        "MSG: geometry_msgs/Vector3",
        "MSG: std_msgs/Header",
        "MSG: builtin_interfaces/Time",
    ]
    header = (Path(share_dir("std_msgs")) / "msg" / "Header.msg").read_text(encoding="utf-8")
    assert sections[3] == "MSG: std_msgs/Header\n" + header  # then '\n' before the next ===
    assert "# This is a message to hold data from an IMU" in text  # comments kept


def test_odometry_schema_emits_shared_dependencies_once_in_depth_first_order():
    names = [line for line in message_definition("nav_msgs/msg/Odometry").splitlines() if line.startswith("MSG: ")]
    assert names == [
        "MSG: " + n
        for n in (
            "geometry_msgs/PoseWithCovariance",
            "geometry_msgs/Pose",
            "geometry_msgs/Point",
            "geometry_msgs/Quaternion",
            "geometry_msgs/TwistWithCovariance",
            "geometry_msgs/Twist",
            "geometry_msgs/Vector3",
            "std_msgs/Header",
            "builtin_interfaces/Time",
        )
    ]


def test_type_hash_is_the_installed_rihs01():
    assert type_hash("sensor_msgs/msg/Imu") == IMU_HASH
    assert type_hash("sensor_msgs/Imu") == IMU_HASH


def test_unknown_and_malformed_type_names_are_refused_clearly():
    with pytest.raises(UnknownTypeError, match="sensor_msgs/msg/NoSuchThing"):
        message_definition("sensor_msgs/msg/NoSuchThing")
    with pytest.raises(UnknownTypeError, match="no_such_msgs"):
        type_hash("no_such_msgs/msg/Thing")
    with pytest.raises(ValueError, match="not a ROS type name"):
        message_definition("Imu")


def test_qos_yaml_is_rosbag2_v9():
    discovered = OfferedQos(
        history="unknown",
        depth=0,
        deadline=INFINITE,
        lifespan=INFINITE,
        liveliness="automatic",
        liveliness_lease_duration=INFINITE,
    )
    assert qos_yaml([discovered]) == "\n".join(
        [
            "- history: unknown",
            "  depth: 0",
            "  reliability: reliable",
            "  durability: volatile",
            "  deadline:",
            "    sec: 9223372036",
            "    nsec: 854775807",
            "  lifespan:",
            "    sec: 9223372036",
            "    nsec: 854775807",
            "  liveliness: automatic",
            "  liveliness_lease_duration:",
            "    sec: 9223372036",
            "    nsec: 854775807",
            "  avoid_ros_namespace_conventions: false",
        ]
    )
    assert qos_yaml([]) == "[]"
    two = yaml.safe_load(qos_yaml([OfferedQos(), OfferedQos(depth=1)]))
    assert [p["depth"] for p in two] == [1000, 1] and two[0]["deadline"] == {"sec": 0, "nsec": 0}
    with pytest.raises(ValueError, match="reliability"):
        OfferedQos(reliability="RELIABLE")
    with pytest.raises(ValueError, match="deadline"):
        OfferedQos(deadline=(1, -1))


# ---------------------------------------------------------------------- reading back


@pytest.mark.parametrize("variant", VARIANTS, ids=["-".join(v) for v in VARIANTS])
def test_rosbags_reads_back_every_message(bags, variant):
    path, _ = bags[variant]
    with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        got = [(c.topic, t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()]
    assert counts == {**{topic: N for topic, _, _ in TOPICS}, "/never": 0}
    assert [(topic, t) for topic, t, _ in got] == [(topic, t) for topic, t, _, _ in EXPECTED]
    for (topic, t, _, written), (_, _, decoded) in zip(EXPECTED, got):
        assert_same(written, decoded, f"{topic}@{t}")


@pytest.mark.parametrize("variant", VARIANTS, ids=["-".join(v) for v in VARIANTS])
def test_mcap_ros2_reads_back_every_message(bags, variant):
    _, mcap_file = bags[variant]
    got = list(read_ros2_messages(str(mcap_file)))
    assert [(m.channel.topic, m.log_time_ns, m.publish_time_ns) for m in got] == [
        (topic, t, pub) for topic, t, pub, _ in EXPECTED
    ]
    for (topic, t, _, written), m in zip(EXPECTED, got):
        assert m.sequence_count == 0
        assert_same(written, m.ros_msg, f"{topic}@{t}")


def test_known_values_survive(bags):
    """A few values spelled out, so the comparison above cannot pass on two empty sides."""
    _, mcap_file = bags["bare", "zstd"]
    first = {}
    for m in read_ros2_messages(str(mcap_file)):
        first.setdefault(m.channel.topic, m.ros_msg)
    assert first["/imu/data"].linear_acceleration.x == -9.80665
    assert list(first["/imu/data"].orientation_covariance) == [float(k) for k in range(9)]
    assert first["/odom"].child_frame_id == "vehicle_Ä"
    assert first["/accel"].vector.x == 1e300
    assert first["/clock"].clock.sec == T0 // 10**9
    assert first["/imu/data"].header.stamp.nanosec == 0


# ---------------------------------------------------------------------- what is in the files


def read_summary(mcap_file):
    with open(mcap_file, "rb") as f:
        reader = make_reader(f)
        header, summary = reader.get_header(), reader.get_summary()
        records = list(reader.iter_metadata())
    return header, summary, records


@pytest.mark.parametrize("variant", [("folder", "none"), ("bare", "zstd")], ids=["folder-none", "bare-zstd"])
def test_header_schemas_channels_and_chunks(bags, variant):
    _, mcap_file = bags[variant]
    header, summary, _ = read_summary(mcap_file)
    assert header.profile == "ros2"
    assert header.library.startswith("reentry_estimator ") and "mcap-python " in header.library
    schemas = {s.name: s for s in summary.schemas.values()}
    assert sorted(schemas) == sorted(t for _, t, _ in TOPICS)  # one per type
    assert {s.encoding for s in schemas.values()} == {"ros2msg"}
    for type_name, schema in schemas.items():
        assert schema.data.decode() == message_definition(type_name)
    channels = {c.topic: c for c in summary.channels.values()}
    assert list(channels) == [t for t, _, _ in TOPICS] + ["/never"]
    for topic, type_name, _ in TOPICS:
        c = channels[topic]
        assert c.message_encoding == "cdr" and summary.schemas[c.schema_id].name == type_name
        assert set(c.metadata) == {"offered_qos_profiles", "topic_type_hash"}
        assert c.metadata["topic_type_hash"] == type_hash(type_name)
    qos = QOS["/clock"]
    assert channels["/clock"].metadata["offered_qos_profiles"] == qos_yaml(qos)
    assert channels["/velocity"].metadata["offered_qos_profiles"] == qos_yaml([OfferedQos()])
    assert channels["/never"].schema_id == channels["/imu/data"].schema_id
    compression = "" if variant[1] == "none" else variant[1]
    assert len(summary.chunk_indexes) > 1
    assert {c.compression for c in summary.chunk_indexes} == {compression}


def test_metadata_yaml_and_rosbag2_records(bags):
    folder, mcap_file = bags["folder", "zstd"]
    info = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["ros_distro"] == "jazzy" and info["custom_data"] is None
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    assert info["message_count"] == N * len(TOPICS)
    first, last = EXPECTED[0][1], EXPECTED[-1][1]
    assert info["starting_time"] == {"nanoseconds_since_epoch": first}
    assert info["duration"] == {"nanoseconds": last - first}
    assert info["relative_file_paths"] == [mcap_file.name]
    assert info["files"] == [
        {
            "path": mcap_file.name,
            "starting_time": {"nanoseconds_since_epoch": first},
            "duration": {"nanoseconds": last - first},
            "message_count": N * len(TOPICS),
        }
    ]
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert {name: t["message_count"] for name, t in topics.items()} == {
        **{topic: N for topic, _, _ in TOPICS},
        "/never": 0,
    }
    odom = topics["/odom"]["topic_metadata"]
    assert odom["type"] == "nav_msgs/msg/Odometry" and odom["serialization_format"] == "cdr"
    assert odom["type_description_hash"] == type_hash("nav_msgs/msg/Odometry")
    assert odom["offered_qos_profiles"] == yaml.safe_load(qos_yaml([OfferedQos()]))
    assert topics["/clock"]["topic_metadata"]["offered_qos_profiles"] == yaml.safe_load(qos_yaml(QOS["/clock"]))

    _, _, records = read_summary(mcap_file)
    assert [r.name for r in records] == ["rosbag2", "rosbag2"]  # at open and at close
    opened, closed = (yaml.safe_load(r.metadata["serialized_metadata"]) for r in records)
    assert opened["version"] == 9 and opened["message_count"] == 0
    assert opened["topics_with_message_count"] == []
    assert opened["starting_time"]["nanoseconds_since_epoch"] == 2**63 - 1
    assert closed == info  # last one wins


def test_bare_file_has_no_sidecar_and_names_itself(bags):
    path, mcap_file = bags["bare", "none"]
    assert path == mcap_file and sorted(p.name for p in path.parent.glob("run_none*")) == [
        "run_none",
        "run_none.mcap",
    ]  # the folder variant's run_none/, nothing else
    _, _, records = read_summary(mcap_file)
    closed = yaml.safe_load(records[-1].metadata["serialized_metadata"])
    assert closed["relative_file_paths"] == ["run_none.mcap"]
    assert closed["message_count"] == N * len(TOPICS)


# ---------------------------------------------------------------------- errors


def test_existing_targets_are_never_overwritten(tmp_path):
    (tmp_path / "bag").mkdir()
    with pytest.raises(FileExistsError, match="already exists"):
        BagWriter(tmp_path / "bag")
    (tmp_path / "x.mcap").write_bytes(b"keep me")
    with pytest.raises(FileExistsError, match="already exists"):
        BagWriter(tmp_path / "x.mcap")
    assert (tmp_path / "x.mcap").read_bytes() == b"keep me"


def test_misuse_raises_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="compression"):
        BagWriter(tmp_path / "a", compression="gzip")
    assert not (tmp_path / "a").exists()
    with BagWriter(tmp_path / "b.mcap") as bag:
        with pytest.raises(UnknownTypeError, match="sensor_msgs/msg/Imuu"):
            bag.add_topic("/imu", "sensor_msgs/msg/Imuu")
        with pytest.raises(UnknownTypeError, match="nosuch_msgs"):
            bag.add_topic("/imu", "nosuch_msgs/msg/Imu")
        with pytest.raises(ValueError, match="not a ROS type name"):
            bag.add_topic("/imu", "Imu")
        with pytest.raises(ValueError, match="not registered"):
            bag.write("/imu", Imu(), T0)
        bag.add_topic("/imu", "sensor_msgs/msg/Imu")
        bag.add_topic("/imu", "sensor_msgs/Imu")  # same again: no-op
        with pytest.raises(ValueError, match="already registered"):
            bag.add_topic("/imu", "nav_msgs/msg/Odometry")
        with pytest.raises(TypeError, match="Imu, not nav_msgs/msg/Odometry"):
            bag.write("/imu", Odometry(), T0)
        with pytest.raises(TypeError, match="nanoseconds"):
            bag.write("/imu", Imu(), 1.7e18)
        with pytest.raises(ValueError, match="outside"):
            bag.write("/imu", Imu(), -1)
        with pytest.raises(ValueError, match="not CDR"):
            bag.write("/imu", b"\x00\x01", T0)
        bag.write("/imu", Imu(), T0)
    with pytest.raises(ValueError, match="closed"):
        bag.write("/imu", Imu(), T0)
    bag.close()  # idempotent
    assert [m.channel.topic for m in read_ros2_messages(str(tmp_path / "b.mcap"))] == ["/imu"]


def test_message_sequences_compare_as_values():
    """assert_same compares sequence fields element-wise whatever their container."""
    a, b = Imu(), Imu()
    b.orientation_covariance = array.array("d", [0.0] * 8 + [1.0]).tolist()
    with pytest.raises(AssertionError, match="orientation_covariance"):
        assert_same(a, b)
