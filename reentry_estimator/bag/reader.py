"""Reading rosbag2 MCAP bags as one stream of raw CDR messages in log-time order, whole or not at all.

What makes a bag (its files, ``metadata.yaml``, which channels are topics) is ``bag/layout.py``;
how each file is checked, and what salvage does with damage, is ``bag/framing.py``. Here the
files' messages are merged into one stream, each checked against its file's summary (within its
time range, never going back), so that a file that lies about itself is refused, not misplayed;
salvage that recovers no message at all is a ``BagError``.

Memory stays flat however large the bag: nothing is read at open but headers and summaries
(a file without a usable summary is scanned once, keeping only counts), and messages are read
lazily, a chunk at a time, each file in log-time order through its chunk indexes, files merged
with ``heapq.merge``. Files whose time ranges do not overlap, as in a split recording, are read
one after the other, so one file is open at a time. Unindexed files are read in file order
through a bounded reordering window, and a file out of order by more than that is refused.
"""

from __future__ import annotations

import heapq
import itertools
import os
import weakref
from collections import Counter
from collections.abc import Generator, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ..messages.topics import resolve_topic
from .errors import BagError, Fault, printable
from .framing import FilePass, Salvage, file_info, parsing
from .layout import SERIALIZATION, bag_files, metadata_hashes

# Reordering window of an unindexed file: writers append in arrival order, which can be a
# little behind log time across topics; this much is held to sort it, and no more.
_WINDOW_MESSAGES = 4096
_WINDOW_BYTES = 64 * 2**20


@dataclass(frozen=True)
class BagTopic:
    """One topic of the bag, as rosbag2's TopicMetadata, with its message count over all files.

    ``name`` is the resolved (absolute) name; ``offered_qos_profiles`` is the channel's YAML text
    as stored (int or string enums, by version); ``type_hash`` is ``RIHS01_...`` or ``''`` when
    neither file nor metadata has one.
    """

    name: str
    type: str
    serialization_format: str
    offered_qos_profiles: str
    type_hash: str
    message_count: int


@dataclass(frozen=True)
class BagMessage:
    """One message: times in integer ns (log time = receive time, rosbag2's order), raw CDR data,
    and the file it came from (for errors; not part of its value)."""

    topic: str
    type: str
    log_time: int
    publish_time: int
    data: bytes
    path: Path | None = field(default=None, compare=False, repr=False)


def _bag_message(topic, type_, log_time, publish_time, data, path, _new=object.__new__, _set=object.__setattr__):
    """BagMessage(topic, type_, log_time, publish_time, data, path), made once per message read
    without the frozen dataclass's __init__, which sets each field by a call of object.__setattr__:
    this sets its __dict__ whole."""
    message = _new(BagMessage)
    _set(
        message,
        "__dict__",
        {"topic": topic, "type": type_, "log_time": log_time, "publish_time": publish_time, "data": data, "path": path},
    )
    return message


def _topics(bag, files, metadata):
    """Topic name -> BagTopic over all files, counts summed; a topic must keep its type."""
    hashes = metadata_hashes(metadata)
    found = {}  # topic -> [type, qos, hash, count, first file]
    for info in files:
        for cid, channel in info.channels.items():
            entry = found.setdefault(channel.topic, [channel.type, channel.qos, channel.type_hash, 0, info.path])
            if entry[0] != channel.type:
                raise BagError(
                    f"{bag}: topic '{printable(channel.topic)}' has type {printable(channel.type)} in "
                    f"{info.path} but {printable(entry[0])} in {entry[4]}"
                )
            entry[1] = entry[1] or channel.qos
            entry[2] = entry[2] or channel.type_hash
            entry[3] += info.counts.get(cid, 0)
    return {
        name: BagTopic(name, type_, SERIALIZATION, qos, type_hash or hashes.get(name, ""), count)
        for name, (type_, qos, type_hash, count, _) in found.items()
    }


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


def _once(report):
    """``report`` called once per distinct line: a bag played in a loop reports its damage once."""
    if report is None:
        return None
    seen = set()

    def once(line):
        if line not in seen:
            seen.add(line)
            report(line)

    return once


class BagReader:
    """A rosbag2 MCAP bag (bare file, bag folder or split folder), read lazily in log-time order.

    Opening reads only headers and summaries and refuses, with a ``BagError``, anything that
    is not a readable bag. ``messages()`` may be called any number of times; each call opens
    the files again and holds at most the files of one overlapping run open.

    ``salvage``: None (the default) to refuse a damaged bag; or a function called with a one-line
    report of each damaged chunk and of each channel read short of its count, reading on.
    ``skipped``: topic -> why its channel cannot be read (no schema, not CDR).
    """

    def __init__(self, path: str | os.PathLike[str], salvage: Salvage | None = None) -> None:
        self.path = Path(path)
        self._salvage = _once(salvage)
        self.files, metadata = bag_files(self.path)
        self._files = [file_info(f, self._salvage) for f in self.files]
        self.topics = _topics(self.path, self._files, metadata)
        self.skipped: dict[str, str] = {}
        for info in self._files:
            for topic, reason in info.skipped.items():
                if topic not in self.topics:
                    self.skipped.setdefault(topic, reason)
        self.message_count = sum(f.counts.get(c, 0) for f in self._files for c in f.channels)
        with_messages = [f for f in self._files if f.message_count]
        self.start_time = min((f.start for f in with_messages), default=0)
        self.end_time = max((f.end for f in with_messages), default=0)
        self._iterators: weakref.WeakSet[Generator[BagMessage, None, None]] = weakref.WeakSet()
        self._closed = False

    def __repr__(self) -> str:
        return f"BagReader({str(self.path)!r}: {len(self.files)} file(s), {self.message_count} messages)"

    def messages(
        self, topics: str | Iterable[str] | None = None, start_time: int | None = None
    ) -> Iterator[BagMessage]:
        """Iterator of BagMessage in log-time order over all files, ties in file then record order.

        ``topics``: names to keep (a name, or an iterable of names, relative ones resolved; every
        one must be in the bag, so a typo is an error rather than silence). ``start_time``: skip
        messages logged before it (ns); they are still read and counted, so that the checks hold.
        Damage met on the way raises BagError naming its file (or, salvaging, is reported).
        """
        if self._closed:
            raise ValueError(f"BagReader of {self.path} is closed")
        wanted = None
        if topics is not None:
            wanted = {resolve_topic(t) for t in ([topics] if isinstance(topics, str) else topics)}
            unknown = sorted(wanted - set(self.topics))
            if unknown:
                why = [f"{printable(t)} ({self.skipped[t]})" for t in unknown if t in self.skipped]
                raise BagError(
                    f"{self.path}: no topic {', '.join(printable(t) for t in unknown)} in this bag "
                    f"(it has {', '.join(printable(t) for t in self.topics) or 'none'})"
                    + (f"; cannot read {'; '.join(why)}" if why else "")
                )
        selected = []
        for f in self._files:
            ids = frozenset(c for c, ch in f.channels.items() if wanted is None or ch.topic in wanted)
            if any(f.counts.get(c) for c in ids) and (start_time is None or f.end >= start_time):
                selected.append((f, ids))
        iterator = self._iterate(selected, start_time)
        self._iterators.add(iterator)
        return iterator

    def _iterate(self, selected, start_time):
        ids = {id(f): wanted for f, wanted in selected}
        tally = [0, 0] if self._salvage is not None else None  # messages read, messages counted
        yield from self._groups(selected, ids, start_time, tally)
        if tally is not None and tally[1] and not tally[0]:
            raise BagError(
                f"{self.path}: nothing could be salvaged: none of its {tally[1]} messages (of the topics "
                "asked) could be read"
            )

    def _groups(self, selected, ids, start_time, tally):
        for group in _groups([f for f, _ in selected]):
            streams = [_file_messages(f, ids[id(f)], start_time, self._salvage, tally) for f in group]
            try:
                if len(streams) == 1:
                    yield from streams[0]
                else:
                    yield from heapq.merge(*streams, key=lambda m: m.log_time)
            finally:
                for stream in streams:
                    stream.close()

    def close(self) -> None:
        """Closes the iterators still open (and their files); the reader cannot be used after."""
        self._closed = True
        for iterator in list(self._iterators):
            try:
                iterator.close()
            except ValueError:  # running in another thread: it closes its files when it stops
                pass

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _file_messages(info, wanted, start_time, salvage, tally=None):
    """BagMessages of one file in log-time order, each checked against the file's summary, and at
    the end the counts per channel against its statistics.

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
        read = FilePass(info, handle, wanted, salvage)
        last = None
        with parsing(path, "reading messages"):
            records = read.indexed() if info.chunks else _unindexed(read)
            channels, first, final = info.channels, info.start, info.end
            dropped = Counter()
            for channel_id, time, publish_time, data in records:
                channel = channels[channel_id]
                if not first <= time <= final:
                    if salvage is not None:
                        dropped[channel_id] += 1
                        read.got[channel_id] -= 1
                        continue
                    raise Fault(
                        f"a message on '{printable(channel.topic)}' at log time {time} ns, outside the "
                        f"summary's {first}..{final} ns"
                    )
                if last is not None and time < last:
                    if salvage is not None:
                        dropped[channel_id] += 1
                        read.got[channel_id] -= 1
                        continue
                    raise Fault(
                        f"a message on '{printable(channel.topic)}' at log time {time} ns comes after "
                        f"one at {last} ns, against its chunk index"
                    )
                last = time
                if start_time is None or time >= start_time:
                    yield _bag_message(channel.topic, channel.type, time, publish_time, data, path)
            for channel_id, n in sorted(dropped.items()):
                salvage(
                    f"{path}: topic '{printable(channels[channel_id].topic)}': {n} message(s) dropped, their log "
                    f"times outside the summary's {first}..{final} ns or against the chunk indexes' order"
                )
        read.check_counts()
        if tally is not None:
            tally[0] += sum(read.got.values())
            tally[1] += sum(info.counts.get(c, 0) for c in wanted)


def _unindexed(read):
    """(channel id, log time, publish time, data) of a file without chunk indexes: file order, sorted
    in a bounded window."""
    window, held, last, order = [], 0, None, itertools.count()
    for record in read.linear():
        if last is not None and record[1] < last:
            raise BagError(
                f"{read.info.path}: messages are out of log-time order (one at {record[1]} ns "
                f"after {last} ns), further than the reader sorts without an index "
                f"({_WINDOW_MESSAGES} messages or {_WINDOW_BYTES >> 20} MiB), and the file has "
                "no chunk index"
            )
        heapq.heappush(window, (record[1], next(order), record))
        held += len(record[3])
        while len(window) > _WINDOW_MESSAGES or held > _WINDOW_BYTES:
            last, _, oldest = heapq.heappop(window)
            held -= len(oldest[3])
            yield oldest
    while window:
        yield heapq.heappop(window)[2]
