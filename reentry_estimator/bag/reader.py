"""Reading rosbag2 MCAP bags as one stream of raw CDR messages in log-time order.

A bag is a bare ``.mcap`` file, a bag folder whose ``metadata.yaml`` lists its files, or a split
bag folder of ``.mcap`` files without one (taken in natural order: ``_2`` before ``_10``). The
MCAP files are the truth: topics, types, QoS and counts come from each file's summary, and
``metadata.yaml`` only says which files make the bag (and fills a type hash a file lacks).

Memory stays flat however large the bag: nothing is read at open but headers and summaries
(a file without a usable summary is scanned once, keeping only counts), and messages are read
lazily, a chunk at a time, each file through the ``mcap`` library's index-driven log-time
reader, files merged with ``heapq.merge``. Files whose time ranges do not overlap, as in a
split recording, are read one after the other, so one file is open at a time.

The ``mcap`` library must never fall back to its own linear reader here: sorting an unindexed
file, it holds every message of it in memory. Unindexed files are read in file order through a
bounded reordering window instead, and a file out of order by more than that window is refused.

Every failure is a ``BagError`` naming the file and what was wrong. A corrupt file can make the
``mcap`` parser fail in many ways (``EndOfFile``, ``struct.error``, zstd errors, a dangling id),
so its errors are caught at the boundary and reworded, never passed on raw.
"""

import heapq
import io
import itertools
import re
import struct
import weakref
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import yaml
from mcap.exceptions import EndOfFile
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_SIZE = 1 + 8 + 8 + 8 + 4     # opcode, length, summary_start, summary_offset_start, crc
_SERIALIZATION = "cdr"
# Reordering window of an unindexed file: writers append in arrival order, which can be a
# little behind log time across topics; this much is held to sort it, and no more.
_WINDOW_MESSAGES = 4096
_WINDOW_BYTES = 64 * 2**20
_RECOVER_HINT = "was the recording interrupted? `mcap recover` can salvage what was written"


class BagError(Exception):
    """A bag that cannot be read as asked; the message names the file and what was wrong."""


@dataclass(frozen=True)
class BagTopic:
    """One topic of the bag, as rosbag2's TopicMetadata, with its message count over all files.

    ``offered_qos_profiles`` is the channel's YAML text as stored (int or string enums, by
    version); ``type_hash`` is ``RIHS01_...`` or ``''`` when neither file nor metadata has one.
    """

    name: str
    type: str
    serialization_format: str
    offered_qos_profiles: str
    type_hash: str
    message_count: int


@dataclass(frozen=True)
class BagMessage:
    """One message: times in integer ns (log time = receive time, rosbag2's order), raw CDR data."""

    topic: str
    type: str
    log_time: int
    publish_time: int
    data: bytes


@dataclass(frozen=True)
class _Channel:
    topic: str
    type: str
    qos: str
    type_hash: str


@dataclass(frozen=True)
class _File:
    """What opening one file learnt: its channels, counts, time range and how to read it."""

    path: Path
    size: int
    mtime_ns: int
    channels: dict       # channel id -> _Channel
    counts: dict         # channel id -> message count
    start: int
    end: int
    indexed: bool        # chunk indexes cover every chunk: the mcap seeking reader sorts it

    @property
    def message_count(self):
        return sum(self.counts.values())


def _natural_key(path):
    """Sort key that orders digit runs by value: bag_2.mcap before bag_10.mcap."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def _describe(error):
    text = str(error)
    if isinstance(error, EndOfFile) or (isinstance(error, struct.error) and "unpack requires" in text):
        return "unexpected end of data"
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


@contextmanager
def _parsing(path, doing):
    """Turns whatever the mcap parser raises on bad bytes into a BagError naming the file."""
    try:
        yield
    except BagError:
        raise
    except OSError as error:
        raise BagError(f"{path}: {doing}: {error.strerror or error}") from error
    except Exception as error:   # a corrupt file fails the parser in arbitrary ways
        raise BagError(f"{path}: corrupt MCAP file ({doing}): {_describe(error)}") from error


def _read_yaml(meta):
    try:
        document = yaml.safe_load(meta.read_text(encoding="utf-8"))
    except OSError as error:
        raise BagError(f"{meta}: cannot read: {error.strerror}") from None
    except (yaml.YAMLError, UnicodeDecodeError) as error:
        raise BagError(f"{meta}: not valid YAML: {error}") from None
    info = document.get("rosbag2_bagfile_information") if isinstance(document, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{meta}: no 'rosbag2_bagfile_information' mapping: not a rosbag2 metadata file")
    return info


def _files_from_metadata(folder, meta, info):
    storage = info.get("storage_identifier", "mcap")
    if storage != "mcap":
        raise BagError(f"{meta}: storage '{storage}' is not MCAP; only MCAP bags can be read")
    if info.get("compression_mode"):
        raise BagError(f"{meta}: compression_mode '{info['compression_mode']}': compressed bag files "
                       "are not supported (decompress them, or record with MCAP chunk compression)")
    names = info.get("relative_file_paths")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
        raise BagError(f"{meta}: 'relative_file_paths' must be a non-empty list of file names")
    files = []
    for name in names:
        # Relative to the bag folder; before metadata version 4 they began with its name.
        candidates = (folder / name, folder.parent / name, folder / Path(name).name)
        found = next((c for c in candidates if c.is_file()), None)
        if found is None:
            raise BagError(f"{meta}: lists '{name}', which is not in {folder}")
        files.append(found)
    return files


def _resolve(path):
    """(files, metadata.yaml contents or None) of a bag path; BagError if it is no bag."""
    if not path.exists():
        raise BagError(f"{path}: no such file or folder")
    if path.is_file():
        return [path], None
    if not path.is_dir():
        raise BagError(f"{path}: neither a file nor a folder")
    meta = path / "metadata.yaml"
    if meta.is_file():
        info = _read_yaml(meta)
        return _files_from_metadata(path, meta, info), info
    try:
        files = sorted((p for p in path.iterdir() if p.suffix == ".mcap" and p.is_file()), key=_natural_key)
    except OSError as error:
        raise BagError(f"{path}: cannot list the folder: {error.strerror}") from None
    if not files:
        raise BagError(f"{path}: not a bag: the folder has no metadata.yaml and no .mcap files")
    return files, None


def _hashes_from_metadata(info):
    """topic -> type_description_hash from metadata.yaml (version 7 on), for files that lack one."""
    hashes = {}
    for entry in (info or {}).get("topics_with_message_count") or []:
        topic = entry.get("topic_metadata") if isinstance(entry, dict) else None
        if isinstance(topic, dict) and isinstance(topic.get("type_description_hash"), str):
            hashes[topic.get("name")] = topic["type_description_hash"].strip()
    return hashes


def _channels(path, channel_records, schemas):
    """channel id -> _Channel, refusing what cannot be a ROS 2 topic: no schema, not CDR."""
    channels, wrong = {}, []
    for record in channel_records:
        if record.message_encoding != _SERIALIZATION:
            wrong.append(f"topic '{record.topic}' has message encoding '{record.message_encoding}'")
            continue
        schema = schemas.get(record.schema_id)
        if schema is None:
            raise BagError(f"{path}: topic '{record.topic}' has no schema (id {record.schema_id}), "
                           "so its message type is unknown")
        channels[record.id] = _Channel(record.topic, schema.name,
                                       record.metadata.get("offered_qos_profiles", ""),
                                       record.metadata.get("topic_type_hash", ""))
    if wrong:
        raise BagError(f"{path}: {'; '.join(wrong)}: only '{_SERIALIZATION}' (the ROS 2 "
                       "serialization) can be read")
    return channels


def _open(path):
    """Checks one file's framing and reads its summary, scanning it only if it has none usable."""
    try:
        stat = path.stat()
        handle = open(path, "rb")
    except OSError as error:
        raise BagError(f"{path}: cannot open: {error.strerror}") from None
    with handle:
        if handle.read(len(_MAGIC)) != _MAGIC:
            raise BagError(f"{path}: not an MCAP file (it does not start with the MCAP magic bytes)")
        # Checked here, not left to the parser: reading a footer out of the middle of a record,
        # it takes garbage for lengths and may try to read gigabytes.
        if stat.st_size < 2 * len(_MAGIC) + _FOOTER_SIZE:
            raise BagError(f"{path}: truncated: {stat.st_size} bytes is too short for an MCAP file "
                           f"({_RECOVER_HINT})")
        handle.seek(-len(_MAGIC), io.SEEK_END)
        if handle.read(len(_MAGIC)) != _MAGIC:
            raise BagError(f"{path}: truncated: it does not end with an MCAP footer ({_RECOVER_HINT})")
        handle.seek(0)
        with _parsing(path, "reading the header and summary"):
            reader = SeekingReader(handle, validate_crcs=True, record_size_limit=stat.st_size)
            reader.get_header()
            summary = reader.get_summary()
        if not _usable(summary):
            return _scan(path, handle, stat)
        statistics = summary.statistics
        channels = _channels(path, summary.channels.values(), summary.schemas)
        counts = dict(statistics.channel_message_counts)
        chunks = summary.chunk_indexes
        if any(c.chunk_start_offset + c.chunk_length > stat.st_size for c in chunks):
            raise BagError(f"{path}: corrupt MCAP summary: a chunk index points past the end of the file")
        indexed = statistics.chunk_count > 0 and len(chunks) == statistics.chunk_count
        return _File(path, stat.st_size, stat.st_mtime_ns, channels, counts,
                     statistics.message_start_time, statistics.message_end_time, indexed)


def _usable(summary):
    """Whether the summary alone describes the file: statistics, and every channel and schema.

    rosbag2's storage options can leave any of them out (noSummary, noStatistics,
    noRepeatedChannels, noRepeatedSchemas); the file is then scanned instead.
    """
    if summary is None or summary.statistics is None:
        return False
    channels = summary.channels
    return (set(summary.statistics.channel_message_counts) <= set(channels)
            and all(c.schema_id == 0 or c.schema_id in summary.schemas for c in channels.values()))


def _scan(path, handle, stat):
    """Counts a file without a summary by reading it through once; no message is kept."""
    schemas, channel_records, counts = {}, {}, {}
    start = end = None
    handle.seek(0)
    with _parsing(path, "scanning a file without summary"):
        for record in StreamReader(handle, validate_crcs=True, record_size_limit=stat.st_size).records:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channel_records[record.id] = record
            elif isinstance(record, Message):
                if record.channel_id not in channel_records:
                    raise BagError(f"{path}: corrupt MCAP file: a message on channel id "
                                   f"{record.channel_id} comes before any Channel record of that id")
                counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                start = record.log_time if start is None else min(start, record.log_time)
                end = record.log_time if end is None else max(end, record.log_time)
    channels = _channels(path, channel_records.values(), schemas)
    if start is None:
        start = end = 0
    return _File(path, stat.st_size, stat.st_mtime_ns, channels, counts, start, end, False)


def _topics(bag, files, metadata):
    """Topic name -> BagTopic over all files, counts summed; a topic must keep its type."""
    hashes = _hashes_from_metadata(metadata)
    found = {}     # topic -> [type, qos, hash, count, first file]
    for info in files:
        for cid, channel in info.channels.items():
            entry = found.setdefault(channel.topic, [channel.type, channel.qos, channel.type_hash, 0, info.path])
            if entry[0] != channel.type:
                raise BagError(f"{bag}: topic '{channel.topic}' has type {channel.type} in {info.path} "
                               f"but {entry[0]} in {entry[4]}")
            entry[1] = entry[1] or channel.qos
            entry[2] = entry[2] or channel.type_hash
            entry[3] += info.counts.get(cid, 0)
    return {name: BagTopic(name, type_, _SERIALIZATION, qos, type_hash or hashes.get(name, ""), count)
            for name, (type_, qos, type_hash, count, _) in found.items()}


def _groups(files):
    """Splits files (in bag order) into runs that must be merged; runs follow one another in time.

    A cut before file i is safe when no later file starts before an earlier one ends; ties go to
    the earlier file either way, as a stable merge would put them.
    """
    if not files:
        return []
    later_start = list(itertools.accumulate(reversed([f.start for f in files]), min))[::-1]
    groups, current, earlier_end = [], [files[0]], files[0].end
    for i in range(1, len(files)):
        if later_start[i] >= earlier_end:
            groups.append(current)
            current = []
        current.append(files[i])
        earlier_end = max(earlier_end, files[i].end)
    groups.append(current)
    return groups


class BagReader:
    """A rosbag2 MCAP bag (bare file, bag folder or split folder), read lazily in log-time order.

    Opening reads only headers and summaries and refuses, with a ``BagError``, anything that
    is not a readable bag. ``messages()`` may be called any number of times; each call opens
    the files again and holds at most the files of one overlapping run open.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.files, metadata = _resolve(self.path)
        self._files = [_open(f) for f in self.files]
        self.topics = _topics(self.path, self._files, metadata)
        self.message_count = sum(f.message_count for f in self._files)
        with_messages = [f for f in self._files if f.message_count]
        self.start_time = min((f.start for f in with_messages), default=0)
        self.end_time = max((f.end for f in with_messages), default=0)
        self._iterators = weakref.WeakSet()
        self._closed = False

    def __repr__(self):
        return f"BagReader({str(self.path)!r}: {len(self.files)} file(s), {self.message_count} messages)"

    def messages(self, topics=None, start_time=None):
        """Iterator of BagMessage in log-time order over all files, ties in file then record order.

        ``topics``: names to keep (a name, or an iterable of names; every one must be in the
        bag, so a typo is an error rather than silence). ``start_time``: skip messages logged
        before it (ns). A corrupt chunk met on the way raises BagError naming its file.
        """
        if self._closed:
            raise ValueError(f"BagReader of {self.path} is closed")
        wanted = None
        if topics is not None:
            wanted = {topics} if isinstance(topics, str) else set(topics)
            unknown = wanted - set(self.topics)
            if unknown:
                raise BagError(f"{self.path}: no topic {', '.join(sorted(unknown))} in this bag "
                               f"(it has {', '.join(self.topics) or 'none'})")
        selected = [f for f in self._files
                    if any(n and (wanted is None or f.channels[c].topic in wanted) for c, n in f.counts.items())
                    and (start_time is None or f.end >= start_time)]
        iterator = self._iterate(_groups(selected), wanted, start_time)
        self._iterators.add(iterator)
        return iterator

    def _iterate(self, groups, wanted, start_time):
        for group in groups:
            streams = [_file_messages(f, wanted, start_time) for f in group]
            try:
                if len(streams) == 1:
                    yield from streams[0]
                else:
                    yield from heapq.merge(*streams, key=lambda m: m.log_time)
            finally:
                for stream in streams:
                    stream.close()

    def close(self):
        """Closes the iterators still open (and their files); the reader cannot be used after."""
        self._closed = True
        for iterator in list(self._iterators):
            try:
                iterator.close()
            except ValueError:   # running in another thread: it closes its files when it stops
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _file_messages(info, wanted, start_time):
    """BagMessages of one file in log-time order, each checked against the file's summary.

    The checks (within the summary's time range, never going back) are what make the merge
    of files correct by construction: a file that lies about itself is refused, not misplayed.
    """
    path = info.path
    try:
        handle = open(path, "rb")
        stat = path.stat()
    except OSError as error:
        raise BagError(f"{path}: cannot open: {error.strerror}") from None
    with handle:
        if (stat.st_size, stat.st_mtime_ns) != (info.size, info.mtime_ns):
            raise BagError(f"{path}: the file changed since the bag was opened")
        last = None
        with _parsing(path, "reading messages"):
            records = (_indexed if info.indexed else _unindexed)(info, handle, wanted, start_time)
            for channel, message in records:
                time = message.log_time
                if not info.start <= time <= info.end:
                    raise BagError(f"{path}: corrupt MCAP file: a message on '{channel.topic}' at log time "
                                   f"{time} ns, outside the summary's {info.start}..{info.end} ns")
                if last is not None and time < last:
                    raise BagError(f"{path}: corrupt MCAP file: a message on '{channel.topic}' at log time "
                                   f"{time} ns comes after one at {last} ns, against its chunk index")
                last = time
                yield BagMessage(channel.topic, channel.type, time, message.publish_time, message.data)


def _indexed(info, handle, wanted, start_time):
    """(channel, Message) through mcap's chunk-index reader: one chunk decompressed at a time."""
    reader = SeekingReader(handle, validate_crcs=True, record_size_limit=info.size)
    records = reader.iter_messages(topics=wanted, starting_at=start_time, log_time_order=True)
    for _, channel, message in records:
        yield info.channels[channel.id], message


def _unindexed(info, handle, wanted, start_time):
    """(channel, Message) of a file without chunk indexes: file order, sorted in a bounded window."""
    window, held, last, order = [], 0, None, itertools.count()
    stream = StreamReader(handle, validate_crcs=True, record_size_limit=info.size)
    for record in stream.records:
        if not isinstance(record, Message):
            continue
        channel = info.channels.get(record.channel_id)
        if channel is None:
            raise BagError(f"{info.path}: corrupt MCAP file: a message on channel id {record.channel_id}, "
                           "which the file does not define")
        if wanted is not None and channel.topic not in wanted:
            continue
        if start_time is not None and record.log_time < start_time:
            continue
        if last is not None and record.log_time < last:
            raise BagError(f"{info.path}: messages are out of log-time order (one at {record.log_time} ns "
                           f"after {last} ns), further than the reader sorts without an index "
                           f"({_WINDOW_MESSAGES} messages or {_WINDOW_BYTES >> 20} MiB), and the file has "
                           "no chunk index")
        heapq.heappush(window, (record.log_time, next(order), channel, record))
        held += len(record.data)
        while len(window) > _WINDOW_MESSAGES or held > _WINDOW_BYTES:
            last, _, oldest_channel, oldest = heapq.heappop(window)
            held -= len(oldest.data)
            yield oldest_channel, oldest
    while window:
        _, _, channel, record = heapq.heappop(window)
        yield channel, record
