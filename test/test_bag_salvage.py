"""Salvage (issue 15): a damaged chunk is framed record by record and every message that frames
is kept; a truncated file or a damaged summary is read as `mcap recover` does; an undecodable
message is skipped and counted by `estimate --salvage`; salvage that recovers nothing is an error.
The strict reader refuses each of these bags (read whole or not at all)."""

import struct
from collections import Counter

import pytest
from test_bag_integrity import (
    GROUP1,
    REPO,
    chunk_indexes,
    estimate,
    message_records,
    rosbag2_layout,
    with_an_undecodable_imu,
)
from test_player import player_executable, run_player  # noqa: F401 - the fixture
from test_processes import ros_env  # noqa: F401 - the fixture

from reentry_estimator import cli
from reentry_estimator.bag.errors import BagError
from reentry_estimator.bag.reader import BagReader

pytestmark = pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning")
ONE_CHUNK = 768 * 1024  # rosbag2's default chunk size: group 1 (606 messages) is one chunk
COMPRESSION_AT = 1 + 8 + 8 + 8 + 8 + 4  # a chunk's compression string: its length field


@pytest.fixture(scope="module")
def original():
    with BagReader(GROUP1) as reader:
        return [(m.topic, m.log_time, m.data) for m in reader.messages()]


@pytest.fixture
def one_chunk(tmp_path):
    path = rosbag2_layout(tmp_path / "flight", chunk_size=ONE_CHUNK)
    assert len(chunk_indexes(path)) == 1
    return path


def salvaged(folder):
    reports = []
    with BagReader(folder, salvage=reports.append) as reader:
        got = [(m.topic, m.log_time, m.data) for m in reader.messages()]
    return got, reports


def records_start(data, chunk):
    (length,) = struct.unpack_from("<I", data, chunk.chunk_start_offset + COMPRESSION_AT)
    return chunk.chunk_start_offset + COMPRESSION_AT + 4 + length + 8


def damage(path, edit):
    data = bytearray(path.read_bytes())
    edit(data, chunk_indexes(path)[0])
    path.write_bytes(bytes(data))


def schema_name_length(data, chunk):
    at = records_start(data, chunk)
    assert data[at] == 0x03  # the chunk begins with a Schema record
    struct.pack_into("<I", data, at + 9 + 2, 1 << 30)


def schema_name(data, chunk):
    at = records_start(data, chunk)
    data[at + 9 + 2 + 4] ^= 0x20  # frames, but differs from the summary's


def chunk_start_time(data, chunk):
    struct.pack_into("<Q", data, chunk.chunk_start_offset + 9, 12345)


def chunk_uncompressed_size(data, chunk):
    struct.pack_into("<Q", data, chunk.chunk_start_offset + 9 + 16, 99)


def chunk_compression_length(data, chunk):
    struct.pack_into("<I", data, chunk.chunk_start_offset + COMPRESSION_AT, 1 << 20)


def chunk_records_length(data, chunk):
    at = records_start(data, chunk) - 8
    struct.pack_into("<Q", data, at, struct.unpack_from("<Q", data, at)[0] + 5)


def message_index_length(data, chunk):
    at = chunk.chunk_start_offset + chunk.chunk_length
    assert data[at] == 0x07
    struct.pack_into("<Q", data, at + 1, 1 << 40)


def message_index_entries(data, chunk):
    at = chunk.chunk_start_offset + chunk.chunk_length
    struct.pack_into("<I", data, at + 9 + 2, 1 << 30)


@pytest.mark.parametrize(
    "edit",
    [
        schema_name_length,
        schema_name,
        chunk_start_time,
        chunk_uncompressed_size,
        chunk_compression_length,
        chunk_records_length,
        message_index_length,
        message_index_entries,
    ],
    ids=lambda f: f.__name__,
)
def test_one_damaged_field_of_a_one_chunk_bag_costs_no_message_when_salvaging(one_chunk, original, edit):
    damage(one_chunk, edit)
    with pytest.raises(BagError, match=rf"^{one_chunk}: corrupt MCAP file"), BagReader(one_chunk.parent) as reader:
        list(reader.messages())
    got, reports = salvaged(one_chunk.parent)
    assert got == original
    assert len(reports) == 1 and reports[0].startswith(f"{one_chunk}: damaged the chunk at byte "), reports
    assert reports[0].endswith("; 606 of its messages kept"), reports


def test_a_damaged_message_length_in_a_one_chunk_bag_costs_that_message_only(one_chunk, original):
    data = bytearray(one_chunk.read_bytes())
    at, length = message_records(data, chunk_indexes(one_chunk)[0])[10]
    struct.pack_into("<Q", data, at + 1, length + 1000)
    one_chunk.write_bytes(bytes(data))
    got, reports = salvaged(one_chunk.parent)
    lost = Counter(t for t, _, _ in original) - Counter(t for t, _, _ in got)
    assert sum(lost.values()) == 1 and set(got) <= set(original)
    topic = next(iter(lost))
    assert f"{one_chunk}: topic '{topic}': recovered 100 of its 101 messages (1 lost)" in reports


@pytest.mark.parametrize("keep", [0.35, 0.7, 0.999])
def test_a_truncated_file_is_recovered_from_its_data_section(tmp_path, original, keep):
    path = rosbag2_layout(tmp_path / "flight")
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(BagError, match="truncated"):
        BagReader(path.parent)
    got, reports = salvaged(path.parent)
    assert 0 < len(got) <= 606 and set(got) <= set(original)
    assert got == sorted(got, key=lambda m: m[1])
    if keep > 0.99:
        assert len(got) == 606  # only the summary was cut
    assert "truncated" in reports[0] and "recovering: its data section read record by record" in reports[0]
    assert "mcap recover" not in reports[0]


def test_a_damaged_summary_is_ignored_and_the_data_section_read(tmp_path, original):
    path = rosbag2_layout(tmp_path / "flight")
    data = bytearray(path.read_bytes())
    data[-40] ^= 0xFF  # in the summary, under its CRC
    path.write_bytes(bytes(data))
    with pytest.raises(BagError, match="summary CRC"):
        BagReader(path.parent)
    got, reports = salvaged(path.parent)
    assert got == original and "summary CRC" in reports[0] and "its summary ignored" in reports[0]


def wipe(data, chunk):
    """Every record of the chunk zeroed: nothing in it frames."""
    start = records_start(data, chunk)
    data[start : chunk.chunk_start_offset + chunk.chunk_length] = bytes(
        chunk.chunk_start_offset + chunk.chunk_length - start
    )


def test_salvage_that_recovers_nothing_is_an_error(one_chunk):
    damage(one_chunk, wipe)
    reports = []
    with (
        BagReader(one_chunk.parent, salvage=reports.append) as reader,
        pytest.raises(BagError, match=rf"^{one_chunk.parent}: nothing could be salvaged: none of its 606"),
    ):
        list(reader.messages())
    assert reports and reports[0].startswith(f"{one_chunk}: damaged the chunk")


def test_estimate_salvage_skips_and_counts_an_undecodable_message(tmp_path, capsys):
    path = with_an_undecodable_imu(tmp_path / "bad_imu.mcap")
    with pytest.raises(BagError, match="cannot decode"):
        estimate(path)
    warnings = []
    result = estimate(path, salvage=True, warn=warnings.append)
    whole = estimate(GROUP1)
    assert result.runs and result.runs[-1].last is not None  # the run went on past it
    assert result.counts["samples"] == whole.counts["samples"] - 1 and result.counts["incomplete"] == 1
    assert any(w.startswith(f"{path}: topic '/imu': 1 message that could not be decoded skipped") for w in warnings), (
        warnings
    )
    group = ["--params-file", str(REPO / "bags" / "table2_group1.yaml")]
    assert cli.main(["estimate", str(path), "--salvage", *group]) == 0
    assert "1 message that could not be decoded skipped" in capsys.readouterr().err


def test_player_salvage_that_plays_nothing_exits_with_an_error(one_chunk, player_executable, ros_env):
    damage(one_chunk, wipe)
    run, _ = run_player(player_executable, ros_env, one_chunk.parent, "--rate", "0", "--salvage")
    assert run.returncode != 0 and "Traceback" not in run.stderr, run.stdout + run.stderr
    assert f"{one_chunk.parent}: nothing could be salvaged: none of its 606 messages" in run.stderr, run.stderr
    assert f"{one_chunk}: damaged the chunk at byte " in run.stderr
