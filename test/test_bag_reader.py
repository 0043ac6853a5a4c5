"""The bag reader on real bags written by other tools (test/fixtures, copies of ../shared/fixtures),
on damaged copies of them, and on small MCAP files written here to reach what the fixtures do not (unindexed files,
overlapping split files, ties, a large bag).

Payloads are checked against rosbags, an independent reader, by comparing decoded fields (NaN
aware), never bytes: CDR padding bytes are uninitialised, so equal messages may differ there.
Every loop here is over a finite file or list, so nothing can hang.
"""

import array
import math
import os
import shutil
import tracemalloc
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from reentry_estimator.bag import reader as reader_module
from reentry_estimator.bag.errors import BagError
from reentry_estimator.bag.messages import decode, message_class
from reentry_estimator.bag.reader import BagMessage, BagReader, BagTopic

FIXTURES = Path(__file__).resolve().parent / "fixtures"  # copies of ../shared/fixtures (README there)
SPLIT = ["multiple_files_0.mcap", "multiple_files_1.mcap", "multiple_files_2.mcap"]
# bag -> (the path BagReader opens, the paths rosbags reads: it yields nothing for the talker
# folder, whose metadata.yaml QoS differs from its channel's, and needs metadata.yaml for folders)
BAGS = {
    "only_topics": ("rosbag2/only_topics.mcap", ["rosbag2/only_topics.mcap"]),
    "talker": ("rosbag2/talker", ["rosbag2/talker/talker.mcap"]),
    "multiple_files": ("rosbag2/multiple_files", [f"rosbag2/multiple_files/{n}" for n in SPLIT]),
    "imu": ("imu/jackal_rl_test2", ["imu/jackal_rl_test2"]),
}
STRING_SCHEMA = ("std_msgs/msg/String", b"string data\n")
# rosbags imports lark, which imports the deprecated sre_parse: noise, not ours.
pytestmark = pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning")


@pytest.fixture(scope="module")
def fixtures():
    assert FIXTURES.is_dir(), f"the real bags are not here: {FIXTURES} (test/fixtures, in the repository)"
    return FIXTURES


# ----------------------------------------------------------------------------- helpers


def own_counts(fixtures, bag):
    """topic -> message count as the bag itself states it, read without our reader."""
    if bag == "only_topics":  # the last rosbag2 metadata record in the file wins
        with open(fixtures / BAGS[bag][0], "rb") as handle:
            records = [m for m in make_reader(handle).iter_metadata() if m.name == "rosbag2"]
        info = yaml.safe_load(records[-1].metadata["serialized_metadata"])
    elif bag == "multiple_files":  # no metadata.yaml: the files' own statistics, summed
        counts = Counter()
        for name in SPLIT:
            with open(fixtures / "rosbag2/multiple_files" / name, "rb") as handle:
                summary = make_reader(handle).get_summary()
            for channel in summary.channels.values():
                counts[channel.topic] += summary.statistics.channel_message_counts.get(channel.id, 0)
        assert counts == {"/chatter": 1324 + 1324 + 529}  # as the fixtures README states
        return dict(counts)
    else:
        text = (fixtures / BAGS[bag][0] / "metadata.yaml").read_text()
        info = yaml.safe_load(text)["rosbag2_bagfile_information"]
    return {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}


def assert_same(ours, theirs, where):
    """rclpy message vs rosbags message, field by field, recursively; NaN equals NaN."""
    if hasattr(type(ours), "get_fields_and_field_types"):
        for name in ours.get_fields_and_field_types():
            assert hasattr(theirs, name), f"{where}: rosbags has no field {name}"
            assert_same(getattr(ours, name), getattr(theirs, name), f"{where}.{name}")
    elif isinstance(ours, float):
        assert (math.isnan(ours) and math.isnan(theirs)) or ours == theirs, f"{where}: {ours} != {theirs}"
    elif isinstance(ours, (list, tuple, array.array, np.ndarray, bytes, bytearray)):
        ours, theirs = list(ours), list(theirs)
        assert len(ours) == len(theirs), f"{where}: {len(ours)} items != {len(theirs)}"
        for i, (a, b) in enumerate(zip(ours, theirs)):
            assert_same(a, b, f"{where}[{i}]")
    else:
        assert ours == theirs, f"{where}: {ours!r} != {theirs!r}"


def write_mcap(path, messages, channels=None, **options):
    """An MCAP file of (topic, log_time, data) in file order; topics are std_msgs/String unless
    ``channels`` maps topic -> (type name, schema text). ``options`` go to mcap's Writer."""
    channels = channels or {}
    options.setdefault("compression", CompressionType.NONE)
    with open(path, "wb") as handle:
        writer = Writer(handle, **options)
        writer.start(profile="ros2", library="test_bag_reader")
        ids = {}
        for topic, _, _ in messages:
            if topic not in ids:
                type_name, text = channels.get(topic, STRING_SCHEMA)
                schema = writer.register_schema(type_name, "ros2msg", text)
                ids[topic] = writer.register_channel(topic, "cdr", schema, {"offered_qos_profiles": ""})
        for topic, log_time, data in messages:
            writer.add_message(ids[topic], log_time, data, log_time)
        writer.finish()
    return path


def text(value):
    return serialize_message(String(data=value))


def delivered(reader, **query):
    return [(m.log_time, decode(m.type, m.data).data) for m in reader.messages(**query)]


# ----------------------------------------------------------------------------- the real bags


@pytest.mark.parametrize("bag", BAGS)
def test_counts_and_log_time_order_match_the_bags_own_statistics(fixtures, bag):
    expected = own_counts(fixtures, bag)
    with BagReader(fixtures / BAGS[bag][0]) as reader:
        messages = list(reader.messages())
        assert {name: t.message_count for name, t in reader.topics.items()} == expected
        assert reader.message_count == sum(expected.values()) == len(messages)
    assert Counter(m.topic for m in messages) == {t: n for t, n in expected.items() if n}
    times = [m.log_time for m in messages]
    assert times == sorted(times)
    assert (reader.start_time, reader.end_time) == (times[0], times[-1])
    assert all(isinstance(m, BagMessage) and isinstance(m.data, bytes) for m in messages)
    assert all(m.type == reader.topics[m.topic].type for m in messages)


@pytest.mark.parametrize("bag", BAGS)
def test_decoded_payloads_equal_what_rosbags_reads(fixtures, bag):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    theirs = defaultdict(list)
    sources = [fixtures / p for p in BAGS[bag][1]]
    with AnyReader(sources, default_typestore=get_typestore(Stores.ROS2_JAZZY)) as other:
        for connection, log_time, raw in other.messages():
            theirs[connection.topic].append((log_time, other.deserialize(raw, connection.msgtype)))
    ours = defaultdict(list)
    with BagReader(fixtures / BAGS[bag][0]) as reader:
        for message in reader.messages():
            ours[message.topic].append(message)
    assert sorted(ours) == sorted(theirs) and ours
    for topic, messages in ours.items():
        assert len(messages) == len(theirs[topic]), topic
        for i, (message, (log_time, other_message)) in enumerate(zip(messages, theirs[topic])):
            assert message.log_time == log_time
            assert message.publish_time == log_time  # true of every fixture (facts file, §5)
            assert_same(decode(message.type, message.data), other_message, f"{topic}#{i}")


def test_topics_come_from_the_summaries_with_qos_and_type_hash(fixtures):
    with BagReader(fixtures / "rosbag2/only_topics.mcap") as reader:
        assert list(reader.topics) == ["/rosout", "/parameter_events", "/events/write_split"]
        rosout = reader.topics["/rosout"]
        assert isinstance(rosout, BagTopic) and rosout.message_count == 0  # only in the summary
        assert rosout.type == "rcl_interfaces/msg/Log" and rosout.serialization_format == "cdr"
        assert rosout.offered_qos_profiles.startswith("- history: 3\n")
        assert reader.topics["/parameter_events"].type_hash.startswith("RIHS01_043e6277")
    with BagReader(fixtures / "imu/jackal_rl_test2") as reader:  # the channels have no hash:
        imu = reader.topics["/imu/data"]  # metadata.yaml's fills it
        assert imu.type_hash == "RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b"
        assert imu.offered_qos_profiles == "[]"
    with BagReader(fixtures / "rosbag2/talker") as reader:
        assert reader.files == [fixtures / "rosbag2/talker/talker.mcap"]
        assert reader.topics["/parameter_events"].message_count == 0
        # The channel's QoS (Fast-DDS "infinite" durations), not metadata.yaml's (zeros).
        assert "sec: 2147483647\n    nsec: 4294967295" in reader.topics["/topic"].offered_qos_profiles
    with BagReader(fixtures / "rosbag2/multiple_files") as reader:
        assert [f.name for f in reader.files] == SPLIT


def test_a_type_not_installed_is_listed_but_not_decoded(fixtures):
    with BagReader(fixtures / "rosbag2/only_topics.mcap") as reader:
        topic = reader.topics["/events/write_split"]
    assert topic.type == "rosbag2_interfaces/msg/WriteSplitEvent"
    assert message_class(topic.type) is None
    with pytest.raises(BagError, match=r"WriteSplitEvent.*not installed"):
        decode(topic.type, b"\x00\x01\x00\x00")


def test_messages_of_a_type_not_installed_are_still_iterated_raw(fixtures, tmp_path):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    type_name = "rosbag2_interfaces/msg/WriteSplitEvent"
    with open(fixtures / "rosbag2/only_topics.mcap", "rb") as handle:  # the real schema
        schema = next(s for s in make_reader(handle).get_summary().schemas.values() if s.name == type_name)
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(schema.data.decode(), type_name))
    event = store.types[type_name](closed_file="bag_0.mcap", opened_file="bag_1.mcap")
    raw = bytes(store.serialize_cdr(event, type_name))
    path = write_mcap(
        tmp_path / "split_event.mcap",
        [("/chatter", 1, text("a")), ("/events/write_split", 2, raw), ("/chatter", 3, text("b"))],
        channels={"/events/write_split": (type_name, schema.data)},
    )
    with BagReader(path) as reader:
        messages = list(reader.messages())
        assert [m.topic for m in messages] == ["/chatter", "/events/write_split", "/chatter"]
        event_message = messages[1]
        assert event_message.type == type_name and event_message.data == raw
        assert store.deserialize_cdr(event_message.data, type_name).opened_file == "bag_1.mcap"
        with pytest.raises(BagError, match="not installed"):
            decode(event_message.type, event_message.data)
        assert [m.topic for m in reader.messages(topics="/events/write_split")] == ["/events/write_split"]


@pytest.mark.parametrize("where", ["rosbag2/wrong_rmw_test", "rosbag2/wrong_rmw_test/wrong_rmw_test_0.mcap"])
def test_a_channel_not_in_cdr_is_listed_as_skipped_with_its_encoding(fixtures, where):
    with BagReader(fixtures / where) as reader:
        assert reader.topics == {} and reader.message_count == 0 and list(reader.messages()) == []
        assert sorted(reader.skipped) == ["/array_topic", "/test_topic"]
        assert all("message encoding 'wrong_format'" in r and "'cdr'" in r for r in reader.skipped.values())
        with pytest.raises(
            BagError,
            match=r"no topic /test_topic .*cannot read /test_topic \(message encoding "
            r"'wrong_format'",
        ):
            reader.messages(topics="test_topic")


def test_filters_by_topic_and_start_time(fixtures):
    with BagReader(fixtures / "imu/jackal_rl_test2") as reader:
        everything = list(reader.messages())
        odom = list(reader.messages(topics=["/jackal_velocity_controller/odom"]))
        assert len(odom) == 3060 and {m.topic for m in odom} == {"/jackal_velocity_controller/odom"}
        assert odom == [m for m in everything if m.topic == "/jackal_velocity_controller/odom"]
        assert len(list(reader.messages(topics="/imu/data"))) == 3061
        middle = everything[4000].log_time  # inside the third of four chunks
        later = list(reader.messages(start_time=middle))
        assert later == [m for m in everything if m.log_time >= middle]
        assert list(reader.messages(start_time=reader.end_time + 1)) == []
        assert list(reader.messages(topics="/imu/data", start_time=middle)) == [
            m for m in later if m.topic == "/imu/data"
        ]
        with pytest.raises(BagError, match=r"no topic /imu/dat .*it has /imu/data"):
            reader.messages(topics=["/imu/dat"])


def test_a_split_bag_is_read_one_file_at_a_time(fixtures):
    folder = (fixtures / "rosbag2/multiple_files").resolve()

    def open_split_files():
        names = []
        for fd in os.listdir("/proc/self/fd"):
            try:
                names.append(os.readlink(f"/proc/self/fd/{fd}"))
            except OSError:
                pass
        return sum(name.startswith(str(folder)) for name in names)

    if not Path("/proc/self/fd").is_dir():
        pytest.skip("no /proc/self/fd to count open files with")
    with BagReader(folder) as reader:
        assert open_split_files() == 0  # opening reads the summaries and closes the files
        iterator = reader.messages()
        next(iterator)
        assert open_split_files() == 1  # the files do not overlap in time: chained, not merged
        assert sum(1 for _ in iterator) == 3176
        assert open_split_files() == 0


# ----------------------------------------------------------------------------- broken input


def test_a_missing_path_is_a_bag_error(tmp_path):
    with pytest.raises(BagError, match="no_such_bag: no such file or folder"):
        BagReader(tmp_path / "no_such_bag")


def test_a_bag_error_is_a_value_error_so_every_tool_catches_it_as_bad_input(tmp_path):
    """The tools catch one failure set for bad input, ValueError among it; a bag that cannot be read is bad input."""
    with pytest.raises(ValueError, match="no_such_bag: no such file or folder"):
        BagReader(tmp_path / "no_such_bag")


def test_an_empty_folder_is_a_bag_error(tmp_path):
    with pytest.raises(BagError, match=r"no metadata.yaml and no .mcap files"):
        BagReader(tmp_path)


@pytest.mark.parametrize("content", [b"", b"hello", os.urandom(4096)], ids=["empty", "short", "random"])
def test_a_file_that_is_not_mcap_is_a_bag_error(tmp_path, content):
    path = tmp_path / "noise.mcap"
    path.write_bytes(content)
    with pytest.raises(BagError, match=r"noise.mcap: not an MCAP file"):
        BagReader(path)


def test_random_bytes_between_mcap_magic_are_a_bag_error(tmp_path):
    magic = b"\x89MCAP0\r\n"
    path = tmp_path / "framed.mcap"
    path.write_bytes(magic + os.urandom(4096) + magic)
    with pytest.raises(BagError, match=r"framed.mcap: corrupt MCAP file"):
        BagReader(path)


@pytest.mark.parametrize(
    "source, keep",
    [
        ("imu/jackal_rl_test2/rl_test2.mcap", 0.5),
        ("rosbag2/talker/talker.mcap", -1),
        ("rosbag2/only_topics.mcap", -37),
        ("rosbag2/only_topics.mcap", 100),
        ("rosbag2/only_topics.mcap", 20),
    ],
)
def test_a_truncated_file_is_a_bag_error_naming_it(fixtures, tmp_path, source, keep):
    data = (fixtures / source).read_bytes()
    cut = int(len(data) * keep) if isinstance(keep, float) else keep
    path = tmp_path / "cut.mcap"
    path.write_bytes(data[:cut])
    with pytest.raises(BagError, match=rf"{path}: truncated"):
        BagReader(path)


def test_a_truncated_file_in_a_split_folder_is_named(fixtures, tmp_path):
    folder = tmp_path / "split"
    shutil.copytree(fixtures / "rosbag2/multiple_files", folder)
    (folder / SPLIT[1]).chmod(0o644)
    data = (folder / SPLIT[1]).read_bytes()
    (folder / SPLIT[1]).write_bytes(data[: len(data) // 3])
    with pytest.raises(BagError, match=rf"{folder / SPLIT[1]}: truncated"):
        BagReader(folder)


def test_a_corrupt_chunk_met_while_iterating_is_a_bag_error_naming_the_file(fixtures, tmp_path):
    source = fixtures / "imu/jackal_rl_test2/rl_test2.mcap"
    with open(source, "rb") as handle:
        chunks = make_reader(handle).get_summary().chunk_indexes
    data = bytearray(source.read_bytes())
    # A chunk record: opcode, length, start, end, uncompressed size, crc, "zstd", data length,
    # then the zstd frame, whose magic number is overwritten here (in the second chunk).
    frame = chunks[1].chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4 + (4 + 4) + 8
    assert data[frame : frame + 4] == b"\x28\xb5\x2f\xfd"
    data[frame : frame + 4] = b"\x00\x00\x00\x00"
    path = tmp_path / "bad_chunk.mcap"
    path.write_bytes(bytes(data))
    with BagReader(path) as reader:  # the summary is intact: opening works
        assert reader.message_count == 6121
        got = 0
        with pytest.raises(BagError, match=rf"{path}: corrupt MCAP file \(reading messages\)"):
            for message in reader.messages():
                assert message.log_time <= chunks[1].message_end_time
                got += 1
    assert got > 0  # the first chunk's messages came through before the error


def test_metadata_yaml_listing_a_missing_file_is_a_bag_error(fixtures, tmp_path):
    shutil.copy(fixtures / "rosbag2/talker/metadata.yaml", tmp_path / "metadata.yaml")
    with pytest.raises(BagError, match=r"metadata.yaml: lists 'talker.mcap', which is not in"):
        BagReader(tmp_path)
    (tmp_path / "metadata.yaml").chmod(0o644)
    (tmp_path / "metadata.yaml").write_text("rosbag2_bagfile_information: [\n")
    with pytest.raises(BagError, match=r"metadata.yaml: not valid YAML"):
        BagReader(tmp_path)


def test_a_file_changed_since_opening_is_a_bag_error(tmp_path):
    path = write_mcap(tmp_path / "bag.mcap", [("/chatter", 1, text("a"))])
    reader = BagReader(path)
    with open(path, "ab") as handle:
        handle.write(b"more")
    with pytest.raises(BagError, match="changed since the bag was opened"):
        list(reader.messages())


def test_decode_refuses_bad_names_and_bad_data():
    with pytest.raises(BagError, match="cannot decode 7 bytes as std_msgs/msg/String"):
        decode("std_msgs/msg/String", b"garbage")
    imu = message_class("sensor_msgs/msg/Imu")
    with pytest.raises(BagError, match="sensor_msgs/msg/Imu"):
        decode("sensor_msgs/msg/Imu", serialize_message(imu())[:40])
    for bad in ["", "Imu", "sensor_msgs/msg/", "a/b/c/d", "std_msgs/msg/Str ing", "std_msgs/cfg/String", None]:
        with pytest.raises(BagError, match="not a ROS message type name"):
            message_class(bad)


def test_message_class_finds_installed_types_and_nothing_else():
    from sensor_msgs.msg import Imu

    assert message_class("sensor_msgs/msg/Imu") is Imu
    assert message_class("sensor_msgs/Imu") is Imu  # the 'MSG: pkg/Type' form of schemas
    assert message_class("std_msgs/msg/NoSuchType") is None
    assert message_class("no_such_package/msg/Thing") is None
    assert message_class("os/msg/path") is None  # a package, but no ROS interfaces
    assert decode("std_msgs/msg/String", text("hi")).data == "hi"


# ----------------------------------------------------------------------------- written here


def test_split_files_natural_order_and_ties_keep_file_then_record_order(tmp_path):
    folder = tmp_path / "x"
    folder.mkdir()
    # Overlapping in time, so merged; x_10 comes after x_2 (natural order, not 'x_10' < 'x_2').
    write_mcap(
        folder / "x_1.mcap",
        [("/a", 0, text("1a")), ("/a", 10, text("1b")), ("/b", 10, text("1c")), ("/a", 20, text("1d"))],
    )
    write_mcap(folder / "x_2.mcap", [("/a", 5, text("2a")), ("/b", 10, text("2b")), ("/a", 30, text("2c"))])
    write_mcap(folder / "x_10.mcap", [("/a", 10, text("10a")), ("/b", 40, text("10b"))])
    with BagReader(folder) as reader:
        assert [f.name for f in reader.files] == ["x_1.mcap", "x_2.mcap", "x_10.mcap"]
        assert delivered(reader) == [
            (0, "1a"),
            (5, "2a"),
            (10, "1b"),
            (10, "1c"),
            (10, "2b"),
            (10, "10a"),
            (20, "1d"),
            (30, "2c"),
            (40, "10b"),
        ]
        assert delivered(reader, topics=["/b"]) == [(10, "1c"), (10, "2b"), (40, "10b")]
        assert reader.topics["/a"].message_count == 6 and reader.message_count == 9
    chained = tmp_path / "y"
    chained.mkdir()
    write_mcap(chained / "y_0.mcap", [("/a", 0, text("0a")), ("/a", 10, text("0b"))])
    write_mcap(chained / "y_1.mcap", [("/a", 10, text("1a")), ("/a", 20, text("1b"))])
    with BagReader(chained) as reader:
        assert delivered(reader) == [(0, "0a"), (10, "0b"), (10, "1a"), (20, "1b")]
        assert delivered(reader, start_time=10) == [(10, "0b"), (10, "1a"), (20, "1b")]


NO_SUMMARY = dict(
    use_chunking=False,
    repeat_channels=False,
    repeat_schemas=False,
    use_statistics=False,
    index_types=IndexType.NONE,
    use_summary_offsets=False,
)


@pytest.mark.parametrize("options", [NO_SUMMARY, dict(use_chunking=False)], ids=["no_summary", "unchunked"])
def test_unindexed_files_are_read_in_order_through_a_window(tmp_path, options):
    order = [3, 1, 2, 5, 4, 6, 6, 9, 7, 8]  # a little behind, as arrival order can be
    path = write_mcap(
        tmp_path / "linear.mcap",
        [("/a" if i % 2 else "/b", t, text(f"{t}.{i}")) for i, t in enumerate(order)],
        **options,
    )
    with open(path, "rb") as handle:
        summary = make_reader(handle).get_summary()
    assert (summary is None) == (options is NO_SUMMARY) and (summary is None or not summary.chunk_indexes)
    with BagReader(path) as reader:
        assert reader.message_count == 10 and (reader.start_time, reader.end_time) == (1, 9)
        assert reader.topics["/a"].message_count == 5
        assert delivered(reader) == [
            (1, "1.1"),
            (2, "2.2"),
            (3, "3.0"),
            (4, "4.4"),
            (5, "5.3"),
            (6, "6.5"),
            (6, "6.6"),
            (7, "7.8"),
            (8, "8.9"),
            (9, "9.7"),
        ]
        assert delivered(reader, topics="/a", start_time=5) == [(5, "5.3"), (6, "6.5"), (8, "8.9"), (9, "9.7")]


def test_an_unindexed_file_out_of_order_beyond_the_window_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(reader_module, "_WINDOW_MESSAGES", 2)
    path = write_mcap(tmp_path / "shuffled.mcap", [("/a", t, text(str(t))) for t in [5, 6, 7, 8, 1]], **NO_SUMMARY)
    with BagReader(path) as reader, pytest.raises(BagError, match=rf"{path}: messages are out of log-time order"):
        list(reader.messages())


def test_memory_stays_flat_on_a_large_bag(tmp_path):
    payload = b"\x00\x01\x00\x00" + bytes(10_000)
    count = 1200  # 12 MB in 48 chunks of 256 KiB
    path = write_mcap(tmp_path / "large.mcap", [("/big", i, payload) for i in range(count)], chunk_size=256 * 1024)
    reader = BagReader(path)
    tracemalloc.start()
    try:
        seen = sum(len(m.data) for m in reader.messages())
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert seen == count * len(payload)
    assert peak < seen / 8, f"peak {peak} bytes while reading {seen}"


def test_close_ends_iterators_and_the_reader(tmp_path):
    path = write_mcap(tmp_path / "bag.mcap", [("/chatter", t, text(str(t))) for t in range(5)])
    with BagReader(path) as reader:
        iterator = reader.messages()
        assert next(iterator).log_time == 0
    assert list(iterator) == []
    with pytest.raises(ValueError, match="closed"):
        reader.messages()
