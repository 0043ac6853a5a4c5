"""MCAP framing and integrity: a file's header, footer and summary checked when it is opened, its
records framed strictly as they are read, and what salvage makes of a damaged one.

rosbag2 writes chunks without CRCs, so one damaged byte is covered by nothing but the file's own
structure; the ``mcap`` library's readers trust that structure (an over-long record length inside
a chunk is taken as "the rest of the chunk"), so records are framed here, strictly: every length
is checked against its chunk and the file, every field against its record. Each chunk is checked
against its chunk index and its message indexes (channel, log time and place of every message),
chunk and summary CRCs where set, the data section CRC on linear reads, and at the end of a file
the messages read per channel against its statistics. So a file is read whole, or a ``BagError``
names the file and what is wrong; with ``salvage``, damage is reported instead (each damaged
chunk, then each channel's count recovered) and reading goes on: a damaged chunk is framed record
by record (taken as its chunk index describes it where its own fields are damaged, without its
message indexes where they are; a damaged Schema or Channel record skipped, framing resumed where
the message indexes place the next message after a damaged length), and every message that frames
is kept; a file that is truncated or whose footer or summary is damaged is read as ``mcap recover``
does, its data section record by record, the summary ignored. A payload byte that no CRC covers
cannot be checked by anyone, and is not.

A chunk's records are framed on one of two paths, and what comes out does not depend on which ran.

- The strict path (``FilePass._chunk_records``) frames every record from the chunk's first byte
  to its last: each record header and length within the chunk, each Message record at least its
  fields long and within the chunk's times, each Schema and Channel record parsed and equal to the
  summary's, any other record a fault. Where the chunk has message indexes, the messages it framed
  are then checked against them (the same set of channel, place and log time). This is the path
  that finds damage and says where it is.
- The fast path (``FilePass._listed``) is tried first where the chunk has message indexes,
  reading strictly and salvaging alike: it checks every place they list at once (a Message
  record there, of the listed channel and log time, within the chunk's times, ending at or before
  the next listed place or the chunk's end) and frames strictly only what lies between them,
  which must be whole Schema and Channel records and nothing else. Together that frames every
  byte of the chunk, as the strict path does.

The fast path answers only when all it checks holds. At the first thing that does not (no message
indexes, a listed place outside the chunk or holding something else, two records that overlap, a
Message record or damage between the listed ones, a channel the file does not define) it returns
None, and the chunk is framed from its start on the strict path (salvaging, on its lenient twin,
``FilePass._salvage_records``), which reports the damage or keeps what frames. So the two must
agree on every sound chunk: the same messages of the wanted channels (channel, log time, publish
time, data) in record order, the same counts per channel in ``FilePass.got``, the same Schema and
Channel records defined; and a chunk the fast path accepts is one the strict path accepts. A check
added to one is a check to add to the other; test_bag_integrity reads bags both ways to hold them
to it.
"""

from __future__ import annotations

import bisect
import heapq
import io
import itertools
import math
import operator
import struct
import zlib
from collections import Counter, namedtuple
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np
from mcap import stream_reader as mcap_compressors  # its optional zstandard and lz4.frame, None if absent
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, ChunkIndex, DataEnd, Header, Schema, Statistics

from .errors import BagError, Fault, printable
from .layout import readable_channels

_MAGIC = b"\x89MCAP0\r\n"
_RECORD = struct.Struct("<BQ")  # opcode, length of the body
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_INDEX = struct.Struct("<HI")  # a MessageIndex's channel id, length of its entries
_MESSAGE_OPCODE = int(Opcode.MESSAGE)  # a plain int, compared once a record
_first, _second = operator.itemgetter(0), operator.itemgetter(1)
# A Message record as it lies in a chunk: opcode, length, then _MESSAGE's fields; the data follows.
_MESSAGE_RECORD = np.dtype(
    [
        ("opcode", "u1"),
        ("length", "<u8"),
        ("channel", "<u2"),
        ("sequence", "<u4"),
        ("log_time", "<u8"),
        ("publish_time", "<u8"),
    ]
)
_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary_start, summary_offset_start, crc
_FOOTER_LENGTH = _FOOTER.size - _RECORD.size
_PARSED = {
    Opcode.HEADER: Header,
    Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel,
    Opcode.CHUNK: Chunk,
    Opcode.CHUNK_INDEX: ChunkIndex,
    Opcode.STATISTICS: Statistics,
    Opcode.DATA_END: DataEnd,
}
# A chunk is decompressed whole; a size beyond this is a damaged field, not a chunk to allocate.
_MAX_CHUNK = 1 << 32
_RECOVER_HINT = "was the recording interrupted? `mcap recover` can salvage what was written"

# Salvaging: called with a one-line report of each damage met, the reading going on.
Salvage = Callable[[str], None]
# A message as framed: channel id, log time, publish time (ns) and its CDR data.
RawMessage = tuple[int, int, int, bytes]


@dataclass(frozen=True)
class FileInfo:
    """What opening one file learnt: its channels, counts, time range and how to read it."""

    path: Path
    size: int
    mtime_ns: int
    channels: dict  # channel id -> _Channel, the readable ones
    skipped: dict  # resolved topic -> why it cannot be read
    records: tuple  # (schema id -> Schema, channel id -> Channel) as the summary has them
    counts: dict  # channel id -> message count
    start: int
    end: int
    chunks: tuple  # ChunkIndex records in log-time order, if they cover every chunk
    data_end: int  # where the data section ends: the summary, or the footer
    recovered: bool = False  # salvaged without its summary: the counts are what could be read

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())


def _describe(error):
    text = str(error)
    if isinstance(error, EndOfFile) or (isinstance(error, struct.error) and "unpack requires" in text):
        return "unexpected end of data"
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


@contextmanager
def parsing(path: Path, doing: str) -> Iterator[None]:
    """Turns damage, and whatever a decompressor raises on bad bytes, into a BagError naming the file."""
    try:
        yield
    except BagError:
        raise
    except Fault as fault:
        raise BagError(f"{path}: corrupt MCAP file ({doing}): {fault}") from None
    except OSError as error:
        raise BagError(f"{path}: {doing}: {error.strerror or error}") from error
    except Exception as error:  # a corrupt file fails a decompressor in arbitrary ways
        raise BagError(f"{path}: corrupt MCAP file ({doing}): {_describe(error)}") from error


class _Exact(ReadDataStream):
    """mcap's field reader, refusing a field that runs past its record (its own returns what is there)."""

    def read(self, length):
        data = super().read(length)
        if len(data) != length:
            raise EndOfFile()
        return data


def _opcode_name(opcode):
    try:
        return Opcode(opcode).name.replace("_", " ").title().replace(" ", "")
    except ValueError:
        return f"opcode 0x{opcode:02x}"


def _parse(opcode, body, where):
    """The mcap record of ``body``, its fields read strictly within it; None for one not needed here
    (a MessageIndex is read by :func:`_message_index`)."""
    if opcode == Opcode.MESSAGE_INDEX:
        return _message_index(body, where)
    cls = _PARSED.get(opcode)
    if cls is None:
        return None
    try:
        return cls.read(_Exact(io.BytesIO(body)))
    except (EndOfFile, struct.error, UnicodeDecodeError) as error:
        raise Fault(f"the {_opcode_name(opcode)} record at {where} is malformed ({_describe(error)})") from None


# A MessageIndex record: its channel, and its entries' log times and offsets in the chunk (uint64 arrays).
_MessageIndex = namedtuple("_MessageIndex", "channel_id log_times offsets")


def _message_index(body, where):
    """The _MessageIndex of ``body``, with the entries mcap's MessageIndex.read would give (whole
    entries until the length is passed), unpacked at once, without a Python object per entry."""
    if len(body) >= _INDEX.size:
        channel_id, length = _INDEX.unpack_from(body)
        pairs = -(-length // 16)
        if _INDEX.size + 16 * pairs <= len(body):
            entries = np.frombuffer(body, "<u8", 2 * pairs, _INDEX.size)
            return _MessageIndex(channel_id, entries[0::2], entries[1::2])
    raise Fault(f"the {_opcode_name(Opcode.MESSAGE_INDEX)} record at {where} is malformed (unexpected end of data)")


def _message(view, at, length, where, wanted):
    """(channel id, log time, publish time, data) of the Message record body at ``at``; data is None
    for a channel not ``wanted`` (None: all are), which is framed and checked but not copied.
    ``where()`` names the place, made only for an error."""
    if length < _MESSAGE.size:
        raise Fault(
            f"the Message record at {where()} is {length} bytes, shorter than its {_MESSAGE.size} bytes of fields"
        )
    channel_id, _, log_time, publish_time = _MESSAGE.unpack_from(view, at)
    copy = wanted is None or channel_id in wanted
    return channel_id, log_time, publish_time, bytes(view[at + _MESSAGE.size : at + length]) if copy else None


def _records(handle, start, end, what):
    """(offset, opcode, body) of the records of a file from ``start`` up to ``end``, which the last
    must end at exactly; a length past ``end`` is damage, never read."""
    handle.seek(start)
    at = start
    while at < end:
        head = handle.read(_RECORD.size)
        if end - at < _RECORD.size or len(head) < _RECORD.size:
            raise Fault(f"a record header at byte {at} is cut by the end of {what} at byte {end}")
        opcode, length = _RECORD.unpack(head)
        if opcode == 0:
            raise Fault(f"a record at byte {at} has opcode 0x00, which the MCAP format reserves")
        if length > end - at - _RECORD.size:
            raise Fault(
                f"the {_opcode_name(opcode)} record at byte {at} claims {length} bytes, past the end "
                f"of {what} at byte {end}"
            )
        body = handle.read(length)
        if len(body) != length:
            raise Fault(f"the {_opcode_name(opcode)} record at byte {at} is cut short by the end of the file")
        yield at, opcode, body
        at += _RECORD.size + length


def _footer(path, handle, size):
    """(summary_start, footer offset) after checking the file's framing and its summary CRC."""
    if handle.read(len(_MAGIC)) != _MAGIC:
        raise BagError(f"{path}: not an MCAP file (it does not start with the MCAP magic bytes)")
    if size < 2 * len(_MAGIC) + _FOOTER.size:
        raise BagError(f"{path}: truncated: {size} bytes is too short for an MCAP file ({_RECOVER_HINT})")
    footer_at = size - len(_MAGIC) - _FOOTER.size
    handle.seek(footer_at)
    tail = handle.read(_FOOTER.size + len(_MAGIC))
    opcode, length, summary_start, _, crc = _FOOTER.unpack(tail[: _FOOTER.size])
    if tail[_FOOTER.size :] != _MAGIC:
        raise BagError(f"{path}: truncated: it does not end with an MCAP footer ({_RECOVER_HINT})")
    if opcode != Opcode.FOOTER or length != _FOOTER_LENGTH:
        raise BagError(
            f"{path}: corrupt MCAP file (reading the header and summary): no Footer record "
            "before its closing magic bytes"
        )
    if summary_start and not len(_MAGIC) < summary_start <= footer_at:
        raise BagError(
            f"{path}: corrupt MCAP file: its footer puts the summary at byte {summary_start}, "
            f"outside the file's {len(_MAGIC)}..{footer_at}"
        )
    if crc:
        covered = summary_start or footer_at
        handle.seek(covered)
        actual = zlib.crc32(handle.read(size - len(_MAGIC) - 4 - covered))
        if actual != crc:
            raise BagError(f"{path}: corrupt MCAP file: summary CRC {actual:#010x}, the footer says {crc:#010x}")
    return summary_start, footer_at


def _summary(handle, summary_start, footer_at):
    """(schemas, channels, statistics, chunk indexes) of the summary section, read strictly."""
    schemas, channels, statistics, chunks = {}, {}, None, []
    for at, opcode, body in _records(handle, summary_start, footer_at, "the summary"):
        record = _parse(opcode, body, f"byte {at}")
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Statistics):
            statistics = record
        elif isinstance(record, ChunkIndex):
            chunks.append(record)
    return schemas, channels, statistics, chunks


def _usable(schemas, channels, statistics):
    """Whether the summary alone describes the file: statistics, and every channel and schema.

    rosbag2's storage options can leave any of them out (noSummary, noStatistics,
    noRepeatedChannels, noRepeatedSchemas); the file is then scanned instead.
    """
    if statistics is None:
        return False
    counts = statistics.channel_message_counts
    return (
        set(counts) <= set(channels)
        and sum(counts.values()) == statistics.message_count
        and all(c.schema_id == 0 or c.schema_id in schemas for c in channels.values())
    )


def _check_chunk_indexes(path, chunks, data_end):
    """Chunk indexes that point inside the data section, at chunks that do not overlap."""
    last_end = len(_MAGIC)
    for index in sorted(chunks, key=lambda c: c.chunk_start_offset):
        start, end = index.chunk_start_offset, index.chunk_start_offset + index.chunk_length
        if start < last_end or end + index.message_index_length > data_end:
            raise BagError(
                f"{path}: corrupt MCAP summary: a chunk index points at bytes {start}..{end}, "
                f"overlapping another chunk or outside the data section ({len(_MAGIC)}..{data_end})"
            )
        last_end = end + index.message_index_length


def file_info(path: Path, salvage: Salvage | None) -> FileInfo:
    """Checks one file's framing and reads its summary, scanning it only if it has none usable."""
    try:
        stat = path.stat()
        handle = open(path, "rb")
    except OSError as error:
        raise BagError(f"{path}: cannot open: {error.strerror}") from None
    with handle:
        try:
            return _open_file(path, handle, stat, salvage)
        except BagError as error:
            if salvage is None:
                raise
            return _recover(path, handle, stat, salvage, str(error))


def _open_file(path, handle, stat, salvage):
    summary_start, footer_at = _footer(path, handle, stat.st_size)
    data_end = summary_start or footer_at
    with parsing(path, "reading the header and summary"):
        first = next(_records(handle, len(_MAGIC), data_end, "the data section"), None)
        if first is None or first[1] != Opcode.HEADER:
            raise Fault("it does not begin with a Header record")
        _parse(first[1], first[2], f"byte {first[0]}")
        schemas, channel_records, statistics, chunks = (
            _summary(handle, summary_start, footer_at) if summary_start else ({}, {}, None, [])
        )
    if not _usable(schemas, channel_records, statistics):
        return _scan(path, handle, stat, data_end, salvage)
    channels, skipped = readable_channels(channel_records, schemas)
    _check_chunk_indexes(path, chunks, data_end)
    indexed = statistics.chunk_count > 0 and len(chunks) == statistics.chunk_count
    order = tuple(sorted(chunks, key=lambda c: (c.message_start_time, c.chunk_start_offset))) if indexed else ()
    return FileInfo(
        path,
        stat.st_size,
        stat.st_mtime_ns,
        channels,
        skipped,
        (schemas, channel_records),
        dict(statistics.channel_message_counts),
        statistics.message_start_time,
        statistics.message_end_time,
        order,
        data_end,
    )


# Records that belong to the data section; any other ends it (the summary, or damage).
_DATA_RECORDS = {
    int(Opcode.HEADER),
    int(Opcode.SCHEMA),
    int(Opcode.CHANNEL),
    int(Opcode.MESSAGE),
    int(Opcode.CHUNK),
    int(Opcode.MESSAGE_INDEX),
    int(Opcode.ATTACHMENT),
    int(Opcode.METADATA),
}


def _recover(path, handle, stat, salvage, why):
    """Salvaging a file that cannot be opened (truncated, its footer or summary damaged): as
    ``mcap recover`` does, its data section is read record by record from the start, the summary
    ignored, up to the first record that does not frame or does not belong there."""
    handle.seek(0)
    if handle.read(len(_MAGIC)) != _MAGIC:
        raise BagError(why)
    at, size, stop = len(_MAGIC), stat.st_size, None
    while stop is None:
        handle.seek(at)
        head = handle.read(_RECORD.size)
        if len(head) < _RECORD.size:
            stop = "the end of the file" if not head else f"a record header cut by the end of the file at byte {at}"
            break
        opcode, length = _RECORD.unpack(head)
        if at == len(_MAGIC) and opcode != Opcode.HEADER:
            raise BagError(f"{why}; nothing to recover: it does not begin with a Header record")
        if opcode == Opcode.DATA_END or (opcode not in _DATA_RECORDS and opcode < 0x80):
            stop = f"its {_opcode_name(opcode)} record at byte {at}"
        elif length > size - at - _RECORD.size:
            stop = f"the {_opcode_name(opcode)} record at byte {at}, cut by the end of the file"
        else:
            at += _RECORD.size + length
    if at == len(_MAGIC):
        raise BagError(f"{why}; nothing to recover: {stop}")
    salvage(
        f"{why.replace(f' ({_RECOVER_HINT})', '')}; recovering: its data section read record by record up to "
        f"{stop} (byte {at}), its summary ignored"
    )
    info = _scan(path, handle, stat, at, salvage)
    return FileInfo(**{**info.__dict__, "recovered": True})


def _scan(path, handle, stat, data_end, salvage):
    """Counts a file without a summary by reading it through once; no message is kept."""
    bare = FileInfo(path, stat.st_size, stat.st_mtime_ns, {}, {}, ({}, {}), {}, 0, 0, (), data_end)
    scan = FilePass(bare, handle, None, salvage)
    counts, start, end = Counter(), None, None
    with parsing(path, "scanning a file without summary"):
        for channel_id, time, _, _ in scan.linear():
            counts[channel_id] += 1
            start = time if start is None else min(start, time)
            end = time if end is None else max(end, time)
    channels, skipped = readable_channels(scan.channel_records, scan.schemas)
    return FileInfo(
        path,
        stat.st_size,
        stat.st_mtime_ns,
        channels,
        skipped,
        (scan.schemas, scan.channel_records),
        dict(counts),
        start or 0,
        end or 0,
        (),
        data_end,
    )


class FilePass:
    """One read of one file: its records checked as they come, the messages counted per channel.

    ``wanted``: channel ids whose messages are yielded (None: every channel, for a scan).
    ``salvage``: None to raise on damage, else called with a one-line report of each damaged
    chunk, whose messages that check out are kept.
    """

    def __init__(
        self, info: FileInfo, handle: BinaryIO, wanted: frozenset[int] | None, salvage: Salvage | None
    ) -> None:
        self.info, self.handle, self.wanted, self.salvage = info, handle, wanted, salvage
        self.schemas, self.channel_records = (dict(r) for r in info.records)
        self.got: Counter[int] = Counter()

    def _define(self, record, where):
        """A Schema or Channel met in the data: a copy of the summary's must equal it."""
        table = self.schemas if isinstance(record, Schema) else self.channel_records
        known = table.setdefault(record.id, record)
        if known != record:
            raise Fault(
                f"the {type(record).__name__} record of id {record.id} at {where} differs from the one in the summary"
            )

    def _keep(self, offsets, messages, where, notes=None):
        """The wanted ones of ``messages`` (found at ``offsets``), counted per channel; each must be on
        a channel the file defines (``where(offset)`` names the place of one that is not)."""
        records = self.channel_records
        if not records.keys() >= set(map(_first, messages)):
            if self.salvage is not None and notes is not None:
                unknown = [m for m in messages if m[0] not in records]
                notes.append(
                    f"{len(unknown)} message(s) on channel ids the file does not define "
                    f"({', '.join(map(str, sorted({m[0] for m in unknown})))}) dropped"
                )
                messages = [m for m in messages if m[0] in records]
                return self._keep(offsets, messages, where)
            offset, message = next((o, m) for o, m in zip(offsets, messages) if m[0] not in records)
            raise Fault(f"a message at {where(offset)} is on channel id {message[0]}, which the file does not define")
        kept = [m for m in messages if m[3] is not None]  # _message copied only the wanted ones
        self.got.update(map(_first, kept))
        return kept

    def _damaged(self, where, fault, kept):
        if self.salvage is None:
            raise Fault(f"{where}: {fault}")
        self.salvage(f"{self.info.path}: damaged {where}: {fault}; {kept} of its messages kept")

    def chunk(
        self,
        at: int,
        chunk: Chunk,
        message_indexes: dict[int, _MessageIndex] | None,
        index: ChunkIndex | None = None,
        notes: list[str] | None = None,
    ) -> list[RawMessage]:
        """(channel id, log time, publish time, data) of one chunk's wanted messages, in record order,
        after checking it against its chunk index and message indexes (channel -> _MessageIndex) where given.

        Salvaging, damage already met in its record (``notes``, a list) and found here is reported
        once, with the number of messages kept: an uncompressed chunk is framed whatever its size or
        CRC says, and framing skips a damaged Schema or Channel record, a message outside the chunk's
        times, and (where its message indexes say where the next message lies) a damaged length."""
        where = f"the chunk at byte {at}"
        if self.salvage is not None:
            return self._salvage_chunk(at, chunk, message_indexes, [] if notes is None else notes)
        if index is not None:
            told = (
                index.message_start_time,
                index.message_end_time,
                index.compression,
                index.uncompressed_size,
                index.compressed_size,
            )
            found = (
                chunk.message_start_time,
                chunk.message_end_time,
                chunk.compression,
                chunk.uncompressed_size,
                len(chunk.data),
            )
            if told != found:
                self._damaged(where, "it does not match its chunk index (times, compression or sizes)", 0)
                return []
        try:
            data = _decompress(chunk)
        except Fault as error:
            self._damaged(where, str(error), 0)
            return []
        except Exception as error:  # a decompressor fails on bad bytes in arbitrary ways
            self._damaged(where, f"cannot decompress it ({_describe(error)})", 0)
            return []
        if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
            self._damaged(where, f"CRC {zlib.crc32(data):#010x}, the chunk says {chunk.uncompressed_crc:#010x}", 0)
            return []
        kept = self._listed(data, at, chunk, message_indexes) if message_indexes else None
        if kept is not None:
            return kept
        offsets, messages, fault = self._chunk_records(data, at, chunk)
        if message_indexes:
            # (channel id, offset, log time) of every message, by its index
            listed: set[tuple[int, int, int]] = set()
            for m in message_indexes.values():
                listed.update(zip(itertools.repeat(m.channel_id), m.offsets.tolist(), m.log_times.tolist()))
            # The messages' keys are distinct (each its own offset): they are the listed ones if as
            # many and all listed.
            if (
                fault is None
                and not (
                    len(listed) == len(offsets)
                    and listed.issuperset(zip(map(_first, messages), offsets, map(_second, messages)))
                )
            ) or any(m.channel_id != cid for cid, m in message_indexes.items()):
                fault = "its messages do not match its message index (channel, log time or place)"
            if fault is not None:
                listed_here = [key in listed for key in zip(map(_first, messages), offsets, map(_second, messages))]
                offsets, messages = (
                    list(itertools.compress(offsets, listed_here)),
                    list(itertools.compress(messages, listed_here)),
                )
        kept = self._keep(offsets, messages, lambda offset: f"byte {offset} of {where}")
        if fault is not None:
            self._damaged(where, fault, len(messages))
        return kept

    def _salvage_chunk(self, at, chunk, message_indexes, notes):
        where = f"the chunk at byte {at}"
        if chunk.compression == "":
            data = chunk.data
            if len(data) != chunk.uncompressed_size:
                notes.append(f"it holds {len(data)} bytes, it says {chunk.uncompressed_size}")
        else:
            try:
                data = _decompress(chunk)
            except Exception as error:  # a decompressor fails on bad bytes in arbitrary ways
                self._damaged(where, "; ".join(notes + [f"cannot decompress it ({_describe(error)})"]), 0)
                return []
        if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
            notes.append(f"CRC {zlib.crc32(data):#010x}, the chunk says {chunk.uncompressed_crc:#010x}")
        kept = self._listed(data, at, chunk, message_indexes) if message_indexes else None
        if kept is not None:
            if notes:
                self._damaged(where, "; ".join(notes), len(kept))
            return kept
        listed = set()  # (channel id, offset, log time) of every message, by its index
        for m in message_indexes.values():
            listed.update(zip(itertools.repeat(m.channel_id), m.offsets.tolist(), m.log_times.tolist()))
        resume = sorted({offset for _, offset, _ in listed})
        offsets, messages, fault = self._chunk_records(data, at, chunk, notes=notes, resume=resume)
        if message_indexes:
            keys = list(zip(map(_first, messages), offsets, map(_second, messages)))
            if not (len(listed) == len(keys) and listed.issuperset(keys)):
                if fault is None:  # framed whole: the framing is believed, not the index
                    notes.append("its messages do not match its message index (channel, log time or place)")
                else:  # past a damaged length only the places the index gives are believed
                    listed_here = [key in listed for key in keys]
                    offsets = list(itertools.compress(offsets, listed_here))
                    messages = list(itertools.compress(messages, listed_here))
        if fault is not None:
            notes.insert(0, fault)
        kept = self._keep(offsets, messages, lambda offset: f"byte {offset} of {where}", notes)
        if notes:
            self._damaged(where, "; ".join(notes), sum(1 for m in messages if m[0] in self.channel_records))
        return kept

    def _listed(self, data, at, chunk, message_indexes):
        """The chunk's wanted messages as the framing and the check against its message indexes would
        give them when both pass, found without framing each message in Python (most of a read's
        time, for messages mostly not wanted): every listed place is checked at once (a Message
        record of the listed channel and log time, within the chunk's times, ending at or before the
        next), and only what lies between them is framed, which must be Schema and Channel records.
        None at the first disagreement, for the full framing to find and report it."""
        size, end = _MESSAGE_RECORD.itemsize, len(data)
        indexes = [m for m in message_indexes.values() if len(m.offsets)]
        offsets = np.concatenate([m.offsets for m in indexes] or [np.empty(0, np.uint64)])
        if len(offsets) and not (end >= size and offsets.max() <= end - size):
            return None
        order = np.argsort(offsets, kind="stable")
        offsets = offsets[order].astype(np.int64)
        channels = np.repeat([m.channel_id for m in indexes], [len(m.offsets) for m in indexes])[order]
        times = np.concatenate([m.log_times for m in indexes] or [np.empty(0, np.uint64)])[order]
        records = np.frombuffer(data, np.uint8)[offsets[:, None] + np.arange(size)].view(_MESSAGE_RECORD)[:, 0]
        lengths = records["length"]
        if not (
            np.all(records["opcode"] == _MESSAGE_OPCODE)
            & np.all(lengths >= _MESSAGE.size)
            & np.all(lengths <= end)
            & np.all(records["channel"] == channels)
            & np.all(records["log_time"] == times)
            & np.all(times >= chunk.message_start_time)
            & np.all(times <= chunk.message_end_time)
        ):
            return None
        ends = offsets + _RECORD.size + lengths.astype(np.int64)
        starts, stops = np.concatenate(([0], ends)), np.concatenate((offsets, [end]))  # what lies between
        if np.any(stops < starts):
            return None
        between = stops > starts
        for start, stop in zip(starts[between].tolist(), stops[between].tolist()):
            if self._chunk_records(data, at, chunk, start, stop) != ([], [], None):
                return None
        if not self.channel_records.keys() >= {m.channel_id for m in indexes}:
            return None
        if self.wanted is not None:
            keep = np.isin(channels, list(self.wanted))
            channels, records, offsets, ends = channels[keep], records[keep], offsets[keep], ends[keep]
        for channel_id, count in zip(*np.unique(channels, return_counts=True)):
            self.got[int(channel_id)] += int(count)
        return list(
            zip(
                channels.tolist(),
                records["log_time"].tolist(),
                records["publish_time"].tolist(),
                map(data.__getitem__, map(slice, (offsets + size).tolist(), ends.tolist())),
            )
        )

    def _chunk_records(self, data, at, chunk, start=0, stop=None, notes=None, resume=()):
        """(offsets in the chunk, messages (channel id, log time, publish time, data), the fault that
        ended it or None) of the records from ``start`` up to ``stop`` (the chunk's end), framed
        strictly; data only of the wanted channels (None for the others).

        With ``notes`` (salvaging), a damaged Schema or Channel record and a message outside the
        chunk's times are noted and skipped, and after a record that does not frame, framing goes on
        at the next of the offsets ``resume`` (its message indexes' places), if any."""
        if notes is not None:
            return self._salvage_records(data, at, chunk, notes, resume)
        view, end, offset, offsets, messages = memoryview(data), len(data) if stop is None else stop, start, [], []
        wanted, first, last = self.wanted, chunk.message_start_time, chunk.message_end_time

        def place():
            return f"byte {offset} of the chunk at byte {at}"

        head, head_size = _RECORD.unpack_from, _RECORD.size
        try:
            while offset < end:
                if end - offset < head_size:
                    raise Fault(f"a record header at byte {offset} is cut by the end of the chunk")
                opcode, length = head(view, offset)
                body = offset + head_size
                if length > end - body:
                    raise Fault(
                        f"the {_opcode_name(opcode)} record at byte {offset} claims {length} bytes, "
                        f"{end - body} are left in the chunk"
                    )
                if opcode == _MESSAGE_OPCODE:
                    message = _message(view, body, length, place, wanted)
                    if not first <= message[1] <= last:
                        raise Fault(
                            f"a message at byte {offset} has log time {message[1]} ns, outside "
                            f"the chunk's {first}..{last} ns"
                        )
                    offsets.append(offset)
                    messages.append(message)
                elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                    self._define(_parse(opcode, bytes(view[body : body + length]), place()), place())
                else:  # the spec allows nothing else in a chunk; a payload cut short can look like one
                    raise Fault(
                        f"a {_opcode_name(opcode)} record at byte {offset}, where a chunk holds only "
                        "Schema, Channel and Message records"
                    )
                offset = body + length
        except Fault as fault:
            # The length that broke the framing may be the last record's own: its message is not kept.
            return offsets[:-1], messages[:-1], str(fault)
        return offsets, messages, None

    def _salvage_records(self, data, at, chunk, notes, resume):
        view, end, offset, offsets, messages = memoryview(data), len(data), 0, [], []
        wanted, first, last = self.wanted, chunk.message_start_time, chunk.message_end_time
        head, head_size = _RECORD.unpack_from, _RECORD.size
        fault, skipped, outside, after_message = None, 0, 0, False
        while offset < end:
            problem, was_message, after_message = None, after_message, False
            if end - offset < head_size:
                problem = f"a record header at byte {offset} is cut by the end of the chunk"
            else:
                opcode, length = head(view, offset)
                body = offset + head_size
                if length > end - body:
                    problem = (
                        f"the {_opcode_name(opcode)} record at byte {offset} claims {length} bytes, "
                        f"{end - body} are left in the chunk"
                    )
                elif opcode == _MESSAGE_OPCODE:
                    if length < _MESSAGE.size:
                        problem = f"the Message record at byte {offset} is {length} bytes, shorter than its fields"
                    else:
                        message = _message(view, body, length, None, wanted)
                        if first <= message[1] <= last:
                            offsets.append(offset)
                            messages.append(message)
                            after_message = True
                        else:
                            outside += 1
                elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                    place = f"byte {offset} of the chunk at byte {at}"
                    try:
                        self._define(_parse(opcode, bytes(view[body : body + length]), place), place)
                    except Fault as error:
                        notes.append(f"{error} (skipped)")
                else:
                    problem = (
                        f"a {_opcode_name(opcode)} record at byte {offset}, where a chunk holds only "
                        "Schema, Channel and Message records"
                    )
            if problem is None:
                offset = body + length
                continue
            fault = fault or problem
            if was_message:
                # The length that broke the framing may be the message's just before: not kept, and
                # framing resumes at the message its index places after that one's start.
                offset = offsets.pop()
                messages.pop()
            following = bisect.bisect_right(resume, offset)
            if following == len(resume):
                break
            skipped += 1
            offset = resume[following]
        if outside:
            notes.append(f"{outside} message(s) outside the chunk's {first}..{last} ns dropped")
        if skipped:
            fault += f" (framing resumed {skipped} time(s) where its message indexes place the next message)"
        return offsets, messages, fault

    def indexed(self) -> Iterator[RawMessage]:
        """(channel id, log time, publish time, data) in log-time order through the chunk indexes; ties
        in file order."""
        heap: list[tuple] = []  # (log time, chunk offset, rank in the chunk, message) held back
        chunks, i = self.info.chunks, 0
        while i < len(chunks) or heap:
            while i < len(chunks) and (not heap or chunks[i].message_start_time <= heap[0][0]):
                index = chunks[i]
                i += 1
                if (
                    self.wanted is not None
                    and index.message_index_offsets
                    and not self.wanted.intersection(index.message_index_offsets)
                ):
                    continue
                at = index.chunk_start_offset
                notes: list[str] | None = None if self.salvage is None else []
                try:
                    chunk, message_indexes = self._read_chunk(index, notes)
                except Fault as fault:
                    self._damaged(f"the chunk at byte {at}", "; ".join((notes or []) + [str(fault)]), 0)
                    continue
                # What is held and this chunk's, in order (a sorted list is a heap); what comes before
                # the next chunk's first message can meet no other chunk's, and goes out at once.
                # Sorted stably by log time, the chunk's messages are in the order their ranks give.
                messages = sorted(self.chunk(at, chunk, message_indexes, index, notes), key=_second)
                following = chunks[i].message_start_time if i < len(chunks) else math.inf
                if heap and heap[-1][0] < following and (not messages or heap[-1] < (messages[0][1], at)):
                    yield from (entry[3] for entry in heap)  # all held come before this chunk's
                    heap = []
                if not heap:
                    # The usual case (chunks one after another in time): no entry made for the
                    # messages that go out at once.
                    cut = bisect.bisect_left(messages, following, key=_second)
                    yield from messages[:cut]
                    heap = [(message[1], at, rank, message) for rank, message in enumerate(messages[cut:])]
                    continue
                heap += [(message[1], at, rank, message) for rank, message in enumerate(messages)]
                heap.sort()
                cut = bisect.bisect_left(heap, (following,))
                yield from (entry[3] for entry in heap[:cut])
                del heap[:cut]
            if heap:
                yield heapq.heappop(heap)[3]

    def _read_chunk(self, index, notes=None):
        """(Chunk, its message indexes) at ``index``, both framed where the index says.

        Salvaging (``notes``, a list the damage is noted in): a chunk record whose framing or fields
        are damaged is taken as its index describes it (times, compression, sizes; its records the
        last bytes of its body), and message indexes that do not frame or are not where the chunk
        index says are left out (the chunk is then framed without them)."""
        if notes is not None:
            return self._salvage_read_chunk(index, notes)
        at, end = index.chunk_start_offset, index.chunk_start_offset + index.chunk_length
        records = list(_records(self.handle, at, end, f"the chunk at byte {at} (as its index says)"))
        if len(records) != 1 or records[0][1] != Opcode.CHUNK:
            raise Fault(f"the chunk index points at byte {at}, where there is no chunk of {index.chunk_length} bytes")
        chunk = _parse(Opcode.CHUNK, records[0][2], f"byte {at}")
        return chunk, self._message_indexes(index, f"the message indexes of the chunk at byte {at} are")

    def _message_indexes(self, index, what):
        """{channel id: message index} of the chunk of ``index``; a Fault if they do not frame or
        are not where the chunk index says (``what`` names them in that message)."""
        at, end = index.chunk_start_offset, index.chunk_start_offset + index.chunk_length
        message_indexes, places = {}, {}
        for offset, opcode, body in _records(
            self.handle, end, end + index.message_index_length, f"the message indexes of the chunk at byte {at}"
        ):
            record = _parse(opcode, body, f"byte {offset}")
            if isinstance(record, _MessageIndex):
                message_indexes[record.channel_id] = record
                places[record.channel_id] = offset
        if places != index.message_index_offsets:
            raise Fault(f"{what} not where its chunk index says")
        return message_indexes

    def _salvage_read_chunk(self, index, notes):
        at = index.chunk_start_offset
        self.handle.seek(at)
        raw = self.handle.read(index.chunk_length)
        opcode, length = _RECORD.unpack_from(raw) if len(raw) >= _RECORD.size else (None, None)
        if opcode != Opcode.CHUNK or length != index.chunk_length - _RECORD.size:
            notes.append(f"its record header does not match its chunk index (opcode {opcode}, length {length})")
        body = raw[_RECORD.size :]
        chunk = None
        try:
            chunk = _parse(Opcode.CHUNK, body, f"byte {at}")
        except Fault as fault:
            notes.append(str(fault))
        if chunk is None or (
            chunk.message_start_time,
            chunk.message_end_time,
            chunk.compression,
            chunk.uncompressed_size,
            len(chunk.data),
        ) != (
            index.message_start_time,
            index.message_end_time,
            index.compression,
            index.uncompressed_size,
            index.compressed_size,
        ):
            if chunk is not None:
                notes.append("it does not match its chunk index (times, compression or sizes): taken as its index says")
            if index.compressed_size > len(body):
                raise Fault(
                    f"its chunk index gives it {index.compressed_size} bytes of records, more than its "
                    f"{len(body)} bytes"
                )
            chunk = Chunk(
                message_start_time=index.message_start_time,
                message_end_time=index.message_end_time,
                uncompressed_size=index.uncompressed_size,
                uncompressed_crc=chunk.uncompressed_crc if chunk is not None else 0,
                compression=index.compression,
                data=body[len(body) - index.compressed_size :],
            )
        try:
            message_indexes = self._message_indexes(index, "they are")
        except Fault as fault:
            notes.append(f"its message indexes are damaged ({fault}): its records framed without them")
            message_indexes = {}
        return chunk, message_indexes

    def linear(self) -> Iterator[RawMessage]:
        """(channel id, log time, publish time, data) in file order, every record of the data section
        framed and checked, up to the DataEnd record (whose data section CRC is checked where set)."""
        crc = zlib.crc32(_MAGIC)
        pending: tuple | None = None  # (offset, Chunk, {channel id: _MessageIndex}): indexes follow their chunk
        for at, opcode, body in _records(self.handle, len(_MAGIC), self.info.data_end, "the data section"):
            if pending is not None and opcode != Opcode.MESSAGE_INDEX:
                yield from self._pending(pending)
                pending = None
            where = f"byte {at}"
            if opcode == Opcode.MESSAGE:
                yield from self._keep(
                    [at],
                    [_message(memoryview(body), 0, len(body), lambda where=where: where, self.wanted)],
                    lambda offset: f"byte {offset}",
                )
            elif opcode == Opcode.CHUNK:
                try:
                    pending = (at, _parse(opcode, body, where), {})
                except Fault as error:
                    chunk = _lenient_chunk(body) if self.salvage is not None else None
                    if chunk is None:
                        self._damaged(f"the chunk at byte {at}", str(error), 0)
                    else:
                        pending = (at, chunk, {}, [f"{error}: its records taken as the rest of its body"])
            elif opcode == Opcode.MESSAGE_INDEX:
                try:
                    record = _parse(opcode, body, where)
                except Fault as error:
                    if self.salvage is None:
                        raise
                    if pending is not None:  # the chunk framed without its message indexes
                        pending = (*pending[:2], None, [*(pending[3:] or [[]])[0], str(error)])
                    continue
                if pending is not None and pending[2] is not None:
                    pending[2][record.channel_id] = record
            elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                try:
                    self._define(_parse(opcode, body, where), where)
                except Fault as error:
                    if self.salvage is None:
                        raise
                    self.salvage(f"{self.info.path}: damaged: {error}; skipped")
            elif opcode == Opcode.DATA_END:
                expected = _parse(opcode, body, where).data_section_crc
                if expected and expected != crc:
                    fault = f"data section CRC {crc:#010x}, its DataEnd record says {expected:#010x}"
                    if self.salvage is None:
                        raise Fault(fault)
                    self.salvage(f"{self.info.path}: damaged: {fault}")
                return
            crc = zlib.crc32(body, zlib.crc32(_RECORD.pack(opcode, len(body)), crc))
        if pending is not None:
            yield from self._pending(pending)

    def _pending(self, pending):
        """The messages of a chunk met reading linearly: (offset, Chunk, message indexes or None when
        damaged, [notes] salvaging one whose record is damaged)."""
        at, chunk, message_indexes, *notes = pending
        if self.salvage is None:
            return self.chunk(at, chunk, message_indexes)
        return self.chunk(at, chunk, message_indexes or {}, None, list(notes[0]) if notes else [])

    def check_counts(self) -> None:
        """At the end of a file: every wanted channel read as many times as its statistics say."""
        assert self.wanted is not None, "a scan (every channel) has no wanted channels to check"
        for channel_id in sorted(self.wanted):
            expected, got = self.info.counts.get(channel_id, 0), self.got[channel_id]
            if got == expected:
                continue
            topic = printable(self.info.channels[channel_id].topic)
            if got > expected or self.salvage is None:
                raise BagError(
                    f"{self.info.path}: topic '{topic}': {got} messages read, the file's statistics count {expected}"
                )
            self.salvage(
                f"{self.info.path}: topic '{topic}': recovered {got} of its {expected} messages ({expected - got} lost)"
            )


def _lenient_chunk(body):
    """A Chunk of a body whose fields do not parse, salvaging: its times, sizes, CRC and compression
    as they read, its records the rest of the body (their length field is not believed); None
    where even its compression does not read."""
    fixed = struct.Struct("<QQQII")
    if len(body) < fixed.size + 8:
        return None
    start, end, size, crc, length = fixed.unpack_from(body)
    if length > len(body) - fixed.size - 8:
        return None
    try:
        compression = str(body[fixed.size : fixed.size + length], "utf-8")
    except UnicodeDecodeError:
        return None
    return Chunk(
        message_start_time=start,
        message_end_time=end,
        uncompressed_size=size,
        uncompressed_crc=crc,
        compression=compression,
        data=body[fixed.size + length + 8 :],
    )


def _decompress(chunk):
    if chunk.uncompressed_size > _MAX_CHUNK:
        raise Fault(f"it claims {chunk.uncompressed_size} bytes uncompressed")
    zstd, lz4 = mcap_compressors.zstandard, mcap_compressors.lz4
    if chunk.compression == "":
        data = chunk.data
    elif chunk.compression == "zstd" and zstd is not None:
        data = zstd.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4" and lz4 is not None:
        data = lz4.decompress(chunk.data)
    else:
        raise Fault(f"compression '{printable(chunk.compression)}' is not supported here")
    if len(data) != chunk.uncompressed_size:
        raise Fault(f"it holds {len(data)} bytes uncompressed, it says {chunk.uncompressed_size}")
    return data
