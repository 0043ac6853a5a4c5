"""A bag is read whole or the user is told exactly what was not: damage, names and odd channels.

The damaged bags are copies of the Table 1 flight (bags/table2_group1) laid out as ``ros2 bag
record`` writes them: uncompressed chunks whose CRC is 0, so nothing but the file's structure
covers a damaged byte. ``rosbag2_layout`` makes one; the fuzz test (test_bag_fuzz.py) uses it too.
"""

import os
import re
import shutil
import struct
from collections import Counter
from pathlib import Path

import pytest
import yaml
from conftest import CASE_FILE, ESTIMATOR_FILE
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from reentry_estimator import cli
from reentry_estimator.bag import framing
from reentry_estimator.bag.errors import BagError
from reentry_estimator.bag.reader import BagReader
from reentry_estimator.bag.writer import BagWriter
from reentry_estimator.core.assembler import read_assembler
from reentry_estimator.core.case import read_estimator
from reentry_estimator.core.estimator import Estimator, flight_samples
from reentry_estimator.core.params import load_params
from reentry_estimator.core.truth import simulate
from reentry_estimator.offline import estimate_bag

REPO = Path(__file__).resolve().parents[1]
GROUP1 = REPO / "bags" / "table2_group1"
FIXTURES = REPO / "test" / "fixtures"  # copies of ../shared/fixtures (README there)
CHUNK_CRC = 1 + 8 + 8 + 8 + 8  # opcode, length, start, end, uncompressed size: then the CRC
# rosbags imports lark, which imports the deprecated sre_parse: noise, not ours.
pytestmark = pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning")


def rosbag2_layout(folder, chunk_size=8192):
    """Group 1 as a bag folder of one MCAP file with ``ros2 bag record``'s layout: uncompressed
    chunks with CRC 0 (and a summary CRC, as libmcap writes); returns the .mcap path."""
    with BagReader(GROUP1) as source, BagWriter(folder, compression="none", chunk_size=chunk_size) as bag:
        for topic in source.topics.values():
            bag.add_topic(topic.name, topic.type)
        for m in source.messages():
            bag.write(m.topic, m.data, m.log_time)
    path = bag.mcap_path
    data = bytearray(path.read_bytes())
    for chunk in chunk_indexes(path):
        data[chunk.chunk_start_offset + CHUNK_CRC : chunk.chunk_start_offset + CHUNK_CRC + 4] = bytes(4)
    path.write_bytes(bytes(data))
    return path


def chunk_indexes(path):
    with open(path, "rb") as handle:
        return make_reader(handle).get_summary().chunk_indexes


def message_records(data, chunk):
    """[(file offset, length)] of the Message records of an uncompressed chunk."""
    at = chunk.chunk_start_offset + CHUNK_CRC + 4 + 4 + len(chunk.compression) + 8
    end = chunk.chunk_start_offset + chunk.chunk_length
    found = []
    while at < end:
        opcode, length = struct.unpack_from("<BQ", data, at)
        if opcode == 0x05:
            found.append((at, length))
        at += 9 + length
    return found


def params():
    return load_params(CASE_FILE, ESTIMATOR_FILE, REPO / "bags" / "table2_group1.yaml")


def estimate(bag, **options):
    p = params()
    return estimate_bag(bag, read_estimator(p), read_assembler(p), **options)


def per_topic(path, **options):
    with BagReader(path, **options) as reader:
        return Counter(m.topic for m in reader.messages())


@pytest.fixture(scope="module")
def final_cm_alpha(case):
    """Group 1's final Cm_alpha from the core alone, no bag in between: the flight the bag was
    recorded from (bags/make_fixtures.py: the simulator on the paper's case) simulated again and
    filtered with the bag's params file. A bag read whole gives it bit for bit."""
    est = Estimator(read_estimator(params()))
    return [e for e in est.run(flight_samples(simulate(case))) if e is not None][-1].coefficients[1]


@pytest.fixture
def layout(tmp_path):
    return rosbag2_layout(tmp_path / "flight")


# ----------------------------------------------------------------------------- damage


def test_the_layout_has_crc_less_chunks_and_reads_as_the_original(layout, final_cm_alpha):
    chunks = chunk_indexes(layout)
    assert len(chunks) > 10 and {c.compression for c in chunks} == {""}
    data = layout.read_bytes()
    assert all(
        data[c.chunk_start_offset + CHUNK_CRC : c.chunk_start_offset + CHUNK_CRC + 4] == bytes(4) for c in chunks
    )
    with BagReader(GROUP1) as a, BagReader(layout.parent) as b:
        assert list(a.messages()) == list(b.messages()) and b.message_count == 606
    assert estimate(layout.parent).runs[0].last.coefficients[1] == final_cm_alpha


@pytest.mark.parametrize("grow", [1, 200, 1 << 16, -1])
def test_a_record_length_wrong_in_a_crc_less_chunk_is_refused_or_salvaged_with_the_count_lost(layout, grow):
    """The silent truncation of issue 9: one record length in the third chunk, longer or shorter."""
    data = bytearray(layout.read_bytes())
    chunk = chunk_indexes(layout)[2]
    at, length = message_records(data, chunk)[3]
    struct.pack_into("<Q", data, at + 1, length + grow)
    layout.write_bytes(bytes(data))
    with pytest.raises(
        BagError,
        match=rf"^{layout}: corrupt MCAP file \(reading messages\): the chunk at byte "
        rf"{chunk.chunk_start_offset}: ",
    ):
        per_topic(layout.parent)
    reports = []
    got = per_topic(layout.parent, salvage=reports.append)
    lost = 606 - sum(got.values())
    assert 0 < lost < 40, got
    assert reports[0].startswith(f"{layout}: damaged the chunk at byte {chunk.chunk_start_offset}: ")
    short = {topic: n for topic, n in got.items() if n < 101}
    assert len(reports) == 1 + len(short)
    for topic, n in short.items():  # the exact count, per topic
        assert f"{layout}: topic '{topic}': recovered {n} of its 101 messages ({101 - n} lost)" in reports


def test_estimate_refuses_a_damaged_bag_in_one_line_and_salvage_says_what_was_lost(layout, capsys):
    data = bytearray(layout.read_bytes())
    at, length = message_records(data, chunk_indexes(layout)[5])[0]
    struct.pack_into("<Q", data, at + 1, length + 7)
    layout.write_bytes(bytes(data))
    group = ["--params-file", str(REPO / "bags" / "table2_group1.yaml")]
    assert cli.main(["estimate", str(layout.parent), *group]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"reentry-estimator: error: {layout}: corrupt MCAP file"), err
    assert cli.main(["estimate", str(layout.parent), "--salvage", *group]) == 0
    captured = capsys.readouterr()
    warnings = captured.err.splitlines()
    assert warnings[0].startswith(f"warning: {layout}: damaged the chunk at byte ")
    lost = {line.split("'")[1]: int(line.split("(")[-1].split()[0]) for line in warnings[1:]}
    assert lost and all(0 < n < 10 for n in lost.values()), warnings
    used = int(captured.out.split("samples used ")[1].split(",")[0])
    # What was recovered, no more: framing resumes after the damaged record (issue 15), so the
    # samples lost are those of the input messages lost, if any.
    inputs_lost = max((n for topic, n in lost.items() if not topic.startswith("/truth/")), default=0)
    assert 101 - inputs_lost - 2 <= used <= 101 - inputs_lost


def test_a_message_index_that_disagrees_with_its_chunk_is_refused(layout):
    """A log time changed by 1 ns stays inside every range: only the message index tells."""
    data = bytearray(layout.read_bytes())
    at, _ = message_records(data, chunk_indexes(layout)[4])[2]
    data[at + 9 + 2 + 4] ^= 0x01  # the lowest byte of its log time
    layout.write_bytes(bytes(data))
    with pytest.raises(BagError, match="its messages do not match its message index"):
        per_topic(layout.parent)


def test_chunk_and_summary_crcs_are_checked_where_set(tmp_path):
    path = tmp_path / "crc.mcap"
    with BagReader(GROUP1) as source, BagWriter(path, compression="none", chunk_size=8192) as bag:
        for topic in source.topics.values():
            bag.add_topic(topic.name, topic.type)
        for m in source.messages():
            bag.write(m.topic, m.data, m.log_time)
    data = bytearray(path.read_bytes())
    at, length = message_records(data, chunk_indexes(path)[1])[0]
    payload = bytearray(data)
    payload[at + 9 + length - 1] ^= 0xFF  # a payload byte: the chunk CRC covers it
    (tmp_path / "payload.mcap").write_bytes(bytes(payload))
    with pytest.raises(BagError, match=r"the chunk at byte \d+: CRC 0x[0-9a-f]{8}, the chunk says"):
        per_topic(tmp_path / "payload.mcap")
    with open(path, "rb") as handle:
        handle.seek(-8 - 29, 2)
        summary_start = struct.unpack("<BQQQI", handle.read(29))[2]
    summary = bytearray(data)
    summary[summary_start + 20] ^= 0x01
    (tmp_path / "summary.mcap").write_bytes(bytes(summary))
    with pytest.raises(BagError, match=r"summary.mcap: corrupt MCAP file: summary CRC 0x[0-9a-f]{8}, the footer"):
        BagReader(tmp_path / "summary.mcap")


def chunk_index_records(data):
    """(summary start, [offset of each ChunkIndex record's body]) of an MCAP file's bytes."""
    footer = len(data) - 8 - 29  # opcode, length, summary start, offset start, CRC; magic
    summary_start = struct.unpack_from("<Q", data, footer + 9)[0]
    at, found = summary_start, []
    while at < footer:
        opcode, length = struct.unpack_from("<BQ", data, at)
        if opcode == 0x08:
            found.append(at + 9)
        at += 9 + length
    return summary_start, found


@pytest.mark.parametrize("fault", ["outside", "overlapping"])
def test_a_chunk_index_outside_the_data_section_or_overlapping_another_is_refused(layout, fault):
    """The last chunk's index one byte longer than the data section leaves (its message indexes
    then end past it), or the second chunk's start one byte into the first: the summary CRC
    cleared (0: not set), so that only the index check can tell."""
    data = bytearray(layout.read_bytes())
    summary_start, bodies = chunk_index_records(data)
    indexes = sorted(bodies, key=lambda b: struct.unpack_from("<Q", data, b + 16)[0])
    body = indexes[-1] if fault == "outside" else indexes[1]
    start, length = struct.unpack_from("<QQ", data, body + 16)
    offsets_size = struct.unpack_from("<I", data, body + 32)[0]  # the message index offsets map
    message_index_length = struct.unpack_from("<Q", data, body + 36 + offsets_size)[0]
    if fault == "outside":
        length = summary_start - start - message_index_length + 1
    else:
        start -= 1
    struct.pack_into("<QQ", data, body + 16, start, length)
    data[-8 - 4 : -8] = bytes(4)
    layout.write_bytes(bytes(data))
    with pytest.raises(
        BagError,
        match=rf"^{layout}: corrupt MCAP summary: a chunk index points at bytes {start}\.\."
        rf"{start + length}, overlapping another chunk or outside the data section "
        rf"\(8\.\.{summary_start}\)$",
    ):
        BagReader(layout)


@pytest.mark.parametrize(
    "edit, refusal",
    [
        (lambda d, f: struct.pack_into("<Q", d, f + 1, 30), "no Footer record before its closing magic bytes"),
        (lambda d, f: struct.pack_into("<B", d, f, 0x03), "no Footer record before its closing magic bytes"),
        (
            lambda d, f: struct.pack_into("<Q", d, f + 9, 8),
            "its footer puts the summary at byte 8, outside the file's 8..{f}",
        ),
        (
            lambda d, f: struct.pack_into("<Q", d, f + 9, f + 1),
            "its footer puts the summary at byte {f1}, outside the file's 8..{f}",
        ),
    ],
    ids=["length", "opcode", "at 8", "past"],
)
def test_a_footer_that_is_not_one_or_puts_the_summary_outside_the_file_is_refused(layout, edit, refusal):
    """The Footer record's own opcode and length, and where it says the summary starts (the CRC
    cleared, so that only these checks can tell)."""
    data = bytearray(layout.read_bytes())
    footer = len(data) - 8 - 29
    edit(data, footer)
    data[-8 - 4 : -8] = bytes(4)
    layout.write_bytes(bytes(data))
    with pytest.raises(
        BagError,
        match=re.escape(f"{layout}: corrupt MCAP file")
        + ".*: "
        + re.escape(refusal.format(f=footer, f1=footer + 1))
        + "$",
    ):
        BagReader(layout)


@pytest.mark.parametrize("grow", [1 << 20, -1], ids=["past the footer", "cut"])
def test_a_summary_record_of_the_wrong_length_is_refused_naming_it_and_the_summary(layout, grow):
    """The first record of the summary claiming more than the summary holds, or a byte less than its
    own fields need (the CRC cleared): refused, naming the record, its byte and the summary."""
    data = bytearray(layout.read_bytes())
    footer = len(data) - 8 - 29
    summary_start = struct.unpack_from("<Q", data, footer + 9)[0]
    opcode, length = struct.unpack_from("<BQ", data, summary_start)
    struct.pack_into("<Q", data, summary_start + 1, length + grow)
    data[-8 - 4 : -8] = bytes(4)
    layout.write_bytes(bytes(data))
    name = {0x03: "Schema", 0x04: "Channel"}[opcode]
    refusal = (
        (
            rf"the {name} record at byte {summary_start} claims {length + grow} bytes, past the end of the "
            rf"summary at byte {footer}$"
        )
        if grow > 0
        else rf"the {name} record at byte {summary_start} is malformed"
    )
    with pytest.raises(BagError, match=rf"^{layout}: corrupt MCAP file \(reading the header and summary\): {refusal}"):
        BagReader(layout)


def test_a_summary_starting_at_the_footer_is_an_empty_one(layout):
    """The last place a summary may start: none is there, so the file is scanned and read whole."""
    data = bytearray(layout.read_bytes())
    footer = len(data) - 8 - 29
    struct.pack_into("<Q", data, footer + 9, footer)
    data[-8 - 4 : -8] = bytes(4)
    layout.write_bytes(bytes(data))
    assert per_topic(layout) == per_topic(GROUP1)


def test_the_shortest_file_that_can_be_mcap_is_not_called_truncated(tmp_path):
    """Magic, Footer, magic (45 bytes) is framed as MCAP, and refused for its missing Header; a
    byte less is too short to be one."""
    whole = tmp_path / "framed.mcap"
    whole.write_bytes(b"\x89MCAP0\r\n" + struct.pack("<BQQQI", 0x02, 20, 0, 0, 0) + b"\x89MCAP0\r\n")
    with pytest.raises(BagError, match="it does not begin with a Header record"):
        BagReader(whole)
    short = tmp_path / "short.mcap"
    short.write_bytes(whole.read_bytes()[:8] + whole.read_bytes()[9:])
    with pytest.raises(BagError, match=rf"^{short}: truncated: 44 bytes is too short for an MCAP file"):
        BagReader(short)


def with_an_undecodable_imu(path):
    """Group 1's bag at ``path`` with its IMU message at log time 0.2 s five bytes of no Imu."""
    with BagReader(GROUP1) as source, BagWriter(path) as bag:
        for topic in source.topics.values():
            bag.add_topic(topic.name, topic.type)
        for m in source.messages():
            bad = m.topic == "/imu" and m.log_time == 200_000_000
            bag.write(m.topic, b"\x00\x01\x00\x00\x07" if bad else m.data, m.log_time)
    return path


def test_a_decoding_error_names_the_file_topic_and_log_time(tmp_path):
    path = with_an_undecodable_imu(tmp_path / "bad_imu.mcap")
    with pytest.raises(
        BagError,
        match=rf"^{path}: topic '/imu' at log time 200000000 ns: cannot decode 5 bytes "
        "as sensor_msgs/msg/Imu",
    ):
        estimate(path)


# ----------------------------------------------------------------------------- names and odd channels


def write_raw(path, channels, messages, miscount=None, total=None):
    """An MCAP file: ``channels`` topic -> (message encoding, schema name or None, schema text);
    ``messages`` [(topic, log time, data)], a topic that is an int being a channel id the file
    does not define (and its statistics do not count); ``miscount`` topic -> what its statistics
    add to its true count, and ``total`` what they add to the total (by default the same, so that
    the summary still describes the file)."""
    with open(path, "wb") as handle:
        writer = Writer(handle, compression=CompressionType.NONE)
        writer.start(profile="ros2", library="test_bag_integrity")
        ids = {}
        for topic, (encoding, schema_name, text) in channels.items():
            schema = writer.register_schema(schema_name, "ros2msg", text) if schema_name else 0
            ids[topic] = writer.register_channel(topic, encoding, schema, {"offered_qos_profiles": ""})
        for topic, log_time, data in messages:
            writer.add_message(ids.get(topic, topic), log_time, data, log_time)  # an int: that channel id
        statistics = writer._Writer__statistics  # what finish() writes, summary CRC included
        for channel in set(statistics.channel_message_counts) - set(ids.values()):
            statistics.message_count -= statistics.channel_message_counts.pop(channel)  # no channel, no count
        for topic, delta in (miscount or {}).items():
            statistics.channel_message_counts[ids[topic]] += delta
        statistics.message_count += sum((miscount or {}).values()) if total is None else total
        writer.finish()
    return path


def group1_as(path, rename=lambda t: t, legacy=False, extra=None, encoding=None, miscount=None, total=None, stray=()):
    """Group 1 rewritten: topics renamed, types in the legacy 'pkg/Type' form, channels added
    (``extra``: topic -> (encoding, schema name, text, [(log time, data)])), some re-encoded, some
    miscounted (``miscount`` and ``total``, as write_raw's), messages added on channels it does not define
    (``stray``: [(channel id, log time, data)])."""
    with BagReader(GROUP1) as source, open(source.files[0], "rb") as handle:
        schemas = {s.name: s.data for s in make_reader(handle).get_summary().schemas.values()}
        channels, messages = {}, []
        for topic in source.topics.values():
            name = topic.type.replace("/msg/", "/") if legacy else topic.type
            channels[rename(topic.name)] = ((encoding or {}).get(topic.name, "cdr"), name, schemas[topic.type])
        messages = [(rename(m.topic), m.log_time, m.data) for m in source.messages()]
    for topic, (enc, schema_name, text, items) in (extra or {}).items():
        channels[topic] = (enc, schema_name, text)
        messages += [(topic, t, d) for t, d in items]
    return write_raw(path, channels, sorted(messages + list(stray), key=lambda m: m[1]), miscount, total)


def test_statistics_whose_channel_counts_do_not_add_up_to_their_total_are_not_believed(tmp_path):
    """Such a summary does not describe the file (the channels' counts add up to 607, /imu's one
    too many, the total says 606): the file is scanned instead and read whole, strictly."""
    bag = group1_as(tmp_path / "inconsistent.mcap", miscount={"/imu": 1}, total=0)
    assert per_topic(bag) == per_topic(GROUP1)


def test_a_message_on_a_channel_the_file_does_not_define_is_refused_or_dropped_under_salvage(tmp_path):
    """Refused naming where it is and its channel id; salvaging, dropped with a note, the rest kept."""
    bag = group1_as(tmp_path / "stray.mcap", stray=[(c, 1_000_000_000, b"\x00\x01\x00\x00") for c in (99, 98)])
    with pytest.raises(
        BagError,
        match=rf"^{bag}: corrupt MCAP file \(reading messages\): a message at byte \d+ of "
        r"the chunk at byte \d+ is on channel id 99, which the file does not define$",
    ):
        per_topic(bag)
    reports = []
    assert per_topic(bag, salvage=reports.append) == per_topic(GROUP1)
    assert len(reports) == 1 and re.fullmatch(
        rf"{bag}: damaged the chunk at byte \d+: 2 message\(s\) on channel ids the file does not define \(98, 99\) "
        r"dropped; 606 of its messages kept",
        reports[0],
    ), reports


@pytest.mark.parametrize("delta", [1, -1])
def test_statistics_that_miscount_one_topic_are_refused_and_a_loss_is_counted_under_salvage(tmp_path, delta):
    """The count per channel at the end of a file: /imu's statistics one above its 101 messages
    (one lost: refused, salvage reports it and keeps the rest) or one below (more read than
    recorded: refused either way)."""
    bag = group1_as(tmp_path / "miscounted.mcap", miscount={"/imu": delta})
    refusal = rf"^{bag}: topic '/imu': 101 messages read, the file's statistics count {101 + delta}$"
    with pytest.raises(BagError, match=refusal):
        per_topic(bag)
    reports = []
    if delta < 0:
        with pytest.raises(BagError, match=refusal):
            per_topic(bag, salvage=reports.append)
    else:
        assert per_topic(bag, salvage=reports.append) == per_topic(GROUP1)
    assert reports == ([f"{bag}: topic '/imu': recovered 101 of its 102 messages (1 lost)"] if delta > 0 else [])


def test_relative_topic_names_and_legacy_type_names_estimate_as_the_original(tmp_path):
    bag = group1_as(tmp_path / "relative.mcap", rename=lambda t: t.lstrip("/"), legacy=True)
    with open(bag, "rb") as handle:
        summary = make_reader(handle).get_summary()
    assert {c.topic for c in summary.channels.values()} >= {"imu", "velocity"}
    assert "sensor_msgs/Imu" in {s.name for s in summary.schemas.values()}
    with BagReader(bag) as reader:
        assert reader.topics["/imu"].type == "sensor_msgs/msg/Imu"
        assert [m.log_time for m in reader.messages(topics=["imu"])] == [
            m.log_time for m in reader.messages(topics=["/imu"])
        ] and reader.topics["/imu"].message_count == 101
    ours, original = estimate(bag), estimate(GROUP1)
    assert ours.topics == original.topics and ours.topics["rates"] == "/imu"
    assert ours.runs[0].last.coefficients == original.runs[0].last.coefficients
    moved = group1_as(tmp_path / "moved.mcap", rename=lambda t: "sensors/imu0" if t == "/imu" else t)
    assert estimate(moved, remaps=["sensors/imu0:=imu"]).runs[0].last.coefficients == original.runs[0].last.coefficients


def test_a_json_and_a_schemaless_channel_are_skipped_with_one_warning_each(tmp_path, final_cm_alpha):
    extra = {
        "/debug": ("json", None, b"", [(0, b'{"a": 1}')]),
        "/raw\x1b[2J": ("cdr", None, b"", [(0, b"\x00\x01\x00\x00")]),
    }
    bag = group1_as(tmp_path / "odd.mcap", extra=extra)
    warnings = []
    result = estimate(bag, warn=warnings.append)
    assert result.runs[0].last.coefficients[1] == final_cm_alpha
    assert sorted(warnings) == [
        f"{bag}: topic '/debug' skipped: message encoding 'json' (only 'cdr', the ROS 2 serialization, can be read)",
        f"{bag}: topic '/raw\\x1b[2J' skipped: no schema, so its message type is unknown",
    ]


def test_an_input_on_a_channel_that_cannot_be_read_is_refused_naming_topic_and_encoding(tmp_path):
    bag = group1_as(tmp_path / "json_imu.mcap", encoding={"/imu": "json"})
    with pytest.raises(
        BagError,
        match=rf"^{bag}: topic '/imu', the 'rates' input, cannot be read: message "
        "encoding 'json'",
    ):
        estimate(bag)


def test_the_no_topic_error_of_a_split_bag_names_the_bag(capsys):
    folder = FIXTURES / "rosbag2" / "multiple_files"
    assert cli.main(["estimate", str(folder)]) == 2
    assert capsys.readouterr().err.startswith(f"reentry-estimator: error: {folder}: no topic for '/imu'")


def test_the_converted_imu_bag_is_read_whole():
    with BagReader(FIXTURES / "imu" / "jackal_rl_test2") as reader:
        assert reader.message_count == 6121
        assert per_topic(reader.path) == {"/imu/data": 3061, "/jackal_velocity_controller/odom": 3060}


# ----------------------------------------------------------------------------- the two framing paths


def interleaved(path):
    """One chunk in which Schema and Channel records lie between the messages (a topic registered
    while recording): what the fast path must frame strictly between the places it checks."""
    with open(path, "wb") as handle:
        writer = Writer(handle, compression=CompressionType.NONE, chunk_size=1 << 20)
        writer.start(profile="ros2", library="test_bag_integrity")
        for n, topic in enumerate(["/a", "/b", "/c"]):
            schema = writer.register_schema("std_msgs/msg/String", "ros2msg", b"string data\n")
            channel = writer.register_channel(topic, "cdr", schema, {"offered_qos_profiles": ""})
            for k in range(3):
                writer.add_message(channel, 10 * n + k, b"\x00\x01\x00\x00\x02\x00\x00\x00x\x00", 1000 + 10 * n + k)
        writer.finish()
    return path


@pytest.mark.parametrize("salvage", [False, True], ids=["strict", "salvaging"])
def test_the_fast_framing_path_gives_what_the_strict_one_gives(tmp_path, layout, monkeypatch, salvage):
    """framing.py's contract: where message indexes place a chunk's messages, the fast path
    (FilePass._listed) answers without framing each one, and gives what framing every record
    gives: the same messages in the same order, whole or of one topic, counted alike (the
    counts are checked against the statistics at the end of each file). Each bag is read with the
    fast path, then with it always declining, so that every chunk is framed record by record."""
    bags = [
        layout.parent,
        GROUP1,
        interleaved(tmp_path / "interleaved.mcap"),
        *(FIXTURES / p for p in ("rosbag2/talker", "rosbag2/multiple_files", "imu/jackal_rl_test2")),
    ]

    def read(bag):
        reports = []
        with BagReader(bag, salvage=reports.append if salvage else None) as reader:
            whole, first = (
                [(m.topic, m.type, m.log_time, m.publish_time, m.data, m.path) for m in reader.messages(t)]
                for t in (None, sorted(reader.topics)[-1])
            )
        return whole, first, reports

    fast, answered = framing.FilePass._listed, Counter()

    def counted(self, *args):
        kept = fast(self, *args)
        answered[self.info.path] += kept is not None
        return kept

    monkeypatch.setattr(framing.FilePass, "_listed", counted)
    with_fast = [read(bag) for bag in bags]
    assert all(answered[path] for bag in bags for path in BagReader(bag).files), answered  # it did answer
    monkeypatch.setattr(framing.FilePass, "_listed", lambda self, *args: None)
    for bag, (whole, first, reports) in zip(bags, with_fast):
        assert 0 < len(first) <= len(whole) and reports == []
        assert read(bag) == (whole, first, reports), bag


# ----------------------------------------------------------------------------- metadata.yaml


def edit_metadata(folder, edit):
    meta = folder / "metadata.yaml"
    document = yaml.safe_load(meta.read_text())
    edit(document["rosbag2_bagfile_information"])
    meta.write_text(yaml.safe_dump(document))


@pytest.mark.parametrize("name", ["../../../../etc/passwd", "../flight_0.mcap", "/etc/passwd"])
def test_metadata_paths_outside_the_bag_folder_are_refused_naming_them(layout, name):
    folder = layout.parent
    edit_metadata(folder, lambda info: info.update(relative_file_paths=[layout.name, name]))
    with pytest.raises(BagError, match=rf"metadata.yaml: lists '{name}', a path outside the bag folder"):
        BagReader(folder)


def test_a_file_listed_twice_is_read_once_and_a_missing_one_is_named(layout):
    folder = layout.parent
    edit_metadata(
        folder,
        lambda info: info.update(relative_file_paths=[layout.name, f"./{layout.name}", f"{folder.name}/{layout.name}"]),
    )
    with BagReader(folder) as reader:
        assert reader.files == [layout] and reader.message_count == 606
        assert sum(per_topic(folder).values()) == 606
    edit_metadata(folder, lambda info: info.update(relative_file_paths=[layout.name, "flight_1.mcap"]))
    with pytest.raises(BagError, match=r"metadata.yaml: lists 'flight_1.mcap', which is not in"):
        BagReader(folder)


def test_a_split_copy_reads_as_one_bag(tmp_path, layout):
    """Two files of the same flight, the second a copy under another name: twice the messages."""
    folder = layout.parent
    shutil.copy(layout, folder / "flight_1.mcap")
    edit_metadata(folder, lambda info: info.update(relative_file_paths=[layout.name, "flight_1.mcap"]))
    assert per_topic(folder) == dict.fromkeys(per_topic(layout), 202)


# ----------------------------------------------------------------------------- confinement by real path


def other_flight(tmp_path):
    """A second flight outside the bag folder: a file that must not be merged in."""
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    source = next((tmp_path / "flight").glob("*.mcap"))
    shutil.copy(source, elsewhere / "other.mcap")
    return elsewhere / "other.mcap"


@pytest.mark.parametrize("how", ["link to a file", "link to /etc/passwd", "through a linked subfolder"])
def test_a_listed_symlink_leading_outside_the_bag_folder_is_refused(tmp_path, layout, how):
    folder = layout.parent
    other = other_flight(tmp_path)
    if how == "link to a file":
        (folder / "flight_1.mcap").symlink_to(other)
        name = "flight_1.mcap"
    elif how == "link to /etc/passwd":
        (folder / "flight_1.mcap").symlink_to("/etc/passwd")
        name = "flight_1.mcap"
    else:
        (folder / "sub").symlink_to(other.parent, target_is_directory=True)
        name = "sub/other.mcap"
    edit_metadata(folder, lambda info: info.update(relative_file_paths=[layout.name, name]))
    with pytest.raises(
        BagError,
        match=rf"metadata.yaml: lists '{name}', a path outside the bag folder {folder} "
        rf"\(it leads to {os.path.realpath(folder / name)}\)",
    ):
        BagReader(folder)


def test_a_symlinked_mcap_leading_outside_a_folder_without_metadata_is_refused(tmp_path, layout):
    folder = layout.parent
    (folder / "metadata.yaml").unlink()
    other = other_flight(tmp_path)
    (folder / "flight_1.mcap").symlink_to(other)
    with pytest.raises(BagError, match=rf"^{folder / 'flight_1.mcap'}: a link to {other}, outside the bag folder"):
        BagReader(folder)


def test_a_metadata_yaml_linked_from_outside_is_refused(tmp_path, layout):
    folder = layout.parent
    (tmp_path / "metadata.yaml").write_bytes((folder / "metadata.yaml").read_bytes())
    (folder / "metadata.yaml").unlink()
    (folder / "metadata.yaml").symlink_to(tmp_path / "metadata.yaml")
    with pytest.raises(BagError, match=r"metadata.yaml: a link to .*, outside the bag folder"):
        BagReader(folder)


def test_symlinks_that_stay_inside_the_bag_folder_are_read(tmp_path, layout):
    """A link within the folder, and a bag folder that is itself a link, read as the original."""
    folder = layout.parent
    (folder / "sub").mkdir()
    (folder / "sub" / "copy.mcap").symlink_to(layout)
    edit_metadata(folder, lambda info: info.update(relative_file_paths=["sub/copy.mcap"]))
    assert sum(per_topic(folder).values()) == 606
    (tmp_path / "alias").symlink_to(folder, target_is_directory=True)
    assert sum(per_topic(tmp_path / "alias").values()) == 606


@pytest.mark.parametrize("name", ["sub/../flight_0.mcap", "../flight/flight_0.mcap", "./sub/./../flight_0.mcap"])
def test_a_path_spelled_with_dot_dot_that_stays_inside_the_bag_folder_is_read(layout, name):
    folder = layout.parent
    (folder / "sub").mkdir()
    edit_metadata(folder, lambda info: info.update(relative_file_paths=[name]))
    with BagReader(folder) as reader:
        assert len(reader.files) == 1 and os.path.samefile(reader.files[0], layout)
    assert sum(per_topic(folder).values()) == 606
