"""Fuzz: a few hundred damaged copies of a bag laid out as ``ros2 bag record`` writes it, each read
by the bag reader (strict and salvaging) and estimated, in-process, under a time limit.

The bag is the Table 1 flight in uncompressed chunks whose CRC is 0 (test_bag_integrity's
``rosbag2_layout``), once with the summary CRC libmcap sets and once without any CRC (as
rosbags-convert writes). The mutants, from one seed: truncations, byte flips, record lengths
changed, zeroed ranges, records duplicated or swapped inside a chunk, and metadata.yaml damaged.

Every mutant must end in a clean error (a BagError, one line; estimate may also end in the other
one-line errors its command reports) or be read whole: every message of every channel as in the
original, log times included. Only a change confined to what no CRC or index covers (message
payloads, publish times, sequence numbers) may go unnoticed, and then only in those bytes. A
salvaging read may lose messages but must say so, with the counts it really recovered, and never
invent one. A traceback, a hang, or a silently short, padded or altered read fails the test.
"""

import bisect
import os
import random
import shutil
import signal
import struct
import subprocess
import sys
import time
from collections import Counter, defaultdict

import pytest
import yaml
from mcap.reader import make_reader
from test_bag_integrity import REPO, chunk_indexes, message_records, params, rosbag2_layout

from reentry_estimator.bag.errors import BagError
from reentry_estimator.bag.reader import BagReader
from reentry_estimator.core.assembler import read_assembler
from reentry_estimator.core.case import read_estimator
from reentry_estimator.core.errors import FAILURES
from reentry_estimator.offline import estimate_bag

SEED = 9
MUTANTS = 256  # per variant
TIME_LIMIT = 10.0  # s per mutant; the whole test takes well under a minute
ESTIMATE_ERRORS = (*FAILURES, OSError)  # what `estimate` reports in one line (cli._command's set)
# rosbags imports lark (deprecated sre_parse); a damaged payload can overflow the filter's arithmetic.
pytestmark = [
    pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning"),
    pytest.mark.filterwarnings("ignore::RuntimeWarning"),
]


class Hang(BaseException):
    """Raised by the alarm: a BaseException, so that no ``except Exception`` can hide it."""


def _alarm(signum, frame):
    raise Hang()


class Original:
    """The undamaged bag: its bytes, its messages per topic, and the bytes nothing covers."""

    def __init__(self, path):
        self.path, self.data = path, path.read_bytes()
        self.meta = (path.parent / "metadata.yaml").read_text()
        self.messages = read(path.parent)
        self.chunks = chunk_indexes(path)
        with open(path, "rb") as handle:
            topics = {c.id: c.topic for c in make_reader(handle).get_summary().channels.values()}
        self.records = [r for c in self.chunks for r in message_records(self.data, c)]
        self.spans = []  # (start, end, (topic, log time)): a message's sequence, publish time and data
        for at, length in self.records:
            body = at + 9
            channel_id, _, log_time = struct.unpack_from("<HIQ", self.data, body)
            self.spans.append((body + 2, body + 9 + length, (topics[channel_id], log_time)))
        self.starts = [start for start, _, _ in self.spans]

    def touched(self, offsets):
        """(topic, log time) of the messages whose uncovered bytes ``offsets`` change."""
        found = set()
        for offset in offsets:
            i = bisect.bisect_right(self.starts, offset) - 1
            start, end, message = self.spans[i] if i >= 0 else (0, 0, None)
            if offset < end and not start + 4 <= offset < start + 12:  # not its log time
                found.add(message)
        return found


def read(folder, salvage=None):
    with BagReader(folder, salvage=salvage) as reader:
        out = defaultdict(list)
        for m in reader.messages():
            out[m.topic].append((m.log_time, m.data))
        return dict(out)


def mutants(original, rng):
    """(kind, mcap bytes, metadata.yaml text, offsets changed or None for a structural change)."""
    data, meta, chunks = original.data, original.meta, original.chunks
    size = len(data)
    for i in range(MUTANTS):
        kind = ("truncate", "flip", "flip", "length", "zero", "duplicate", "swap", "metadata")[i % 8]
        m = bytearray(data)
        changed = None
        text = meta
        if kind == "truncate":
            m = m[: rng.randrange(size)]
        elif kind == "flip":
            changed = sorted({rng.randrange(size) for _ in range(rng.choice((1, 1, 2, 3)))})
            for offset in changed:
                m[offset] ^= rng.randrange(1, 256)
        elif kind == "length":
            at, length = rng.choice(original.records)
            grown = length + rng.choice((1, 2, 9, 64, 300, 1 << 16, 1 << 40, -1, -2, -9, -22, -length))
            struct.pack_into("<Q", m, at + 1, grown % (1 << 64))
        elif kind == "zero":
            start = rng.randrange(size)
            changed = list(range(start, min(size, start + rng.randrange(1, 65))))
            for offset in changed:
                m[offset] = 0
            changed = [o for o in changed if data[o] != 0]
        elif kind in ("duplicate", "swap"):
            chunk = rng.choice([c for c in chunks if len(message_records(data, c)) > 1])
            records = message_records(data, chunk)
            j = rng.randrange(len(records) - 1)
            (a, la), (b, lb) = records[j], records[j + 1]
            first, second = data[a : a + 9 + la], data[b : b + 9 + lb]
            if kind == "swap":
                m[a : b + 9 + lb] = second + first
            else:  # inserted after itself; the chunk's lengths are made to fit, the file's not
                m[a:a] = first
                at = chunk.chunk_start_offset
                for offset in (at + 1, at + 25, at + 33 + 4 + 4 + len(chunk.compression)):
                    struct.pack_into("<Q", m, offset, struct.unpack_from("<Q", m, offset)[0] + len(first))
        else:
            text = mutate_metadata(meta, original.path.name, rng)
        yield kind, bytes(m), text, changed


def mutate_metadata(meta, name, rng):
    way = rng.randrange(6)
    if way == 0:
        return meta[: rng.randrange(len(meta))]
    if way == 1:
        at = rng.randrange(len(meta))
        return meta[:at] + chr(rng.randrange(32, 127)) + meta[at + 1 :]
    document = yaml.safe_load(meta)
    info = document["rosbag2_bagfile_information"]
    if way == 2:
        info["relative_file_paths"] = rng.choice(
            [
                [name, name],
                [name, f"./{name}"],
                ["../" * 4 + "etc/passwd"],
                [name, "missing_1.mcap"],
                [],
                "bag_0.mcap",
                [None],
                ["/" + name],
            ]
        )
    elif way == 3:
        del info[rng.choice(sorted(info))]
    elif way == 4:
        info[rng.choice(["storage_identifier", "compression_mode", "message_count"])] = rng.choice(["sqlite3", "x", 7])
    else:
        info["topics_with_message_count"] = rng.choice([None, [], "x", [{"topic_metadata": 3}]])
    return yaml.safe_dump(document)


def altered(got, original):
    """None if ``got`` has every message of the original with its log time, else why not; and
    the (topic, log time) of the messages whose data differ."""
    if sorted(got) != sorted(original.messages):
        return "other topics", set()
    different = set()
    for topic, messages in original.messages.items():
        if [t for t, _ in got[topic]] != [t for t, _ in messages]:
            return f"{topic}: {len(got[topic])} of {len(messages)} messages or other log times", set()
        different |= {(topic, t) for (t, d), (_, e) in zip(messages, got[topic]) if d != e}
    return None, different


def check_salvage(folder, original, touched):
    """A salvaging read: never an invented message, and every loss reported with its true count."""
    reports = []
    try:
        got = read(folder, salvage=reports.append)
    except BagError as error:
        return "error", str(error)
    known = {(t, time, d) for t, ms in original.messages.items() for time, d in ms}
    yielded = Counter({t: len(ms) for t, ms in got.items()})
    for topic, messages in got.items():
        for time_, d in messages:
            if (topic, time_, d) not in known and (topic, time_) not in touched:
                return "invented", f"{topic} at {time_} ns"
    for topic, messages in original.messages.items():
        if yielded[topic] < len(messages) and not reports:
            return "silently short", f"{topic}: {yielded[topic]} of {len(messages)}, no report"
    for line in reports:
        if "': recovered " in line:
            topic = line.split("topic '")[1].split("'")[0]
            if f"recovered {yielded[topic]} of " not in line:
                return "miscounted", line
    return ("salvaged" if reports else "whole"), ""


def run_mutant(folder, original, kind, data, text, changed, cfg, inputs):
    """(reader outcome, salvage outcome, estimate outcome); a failure is an outcome starting with 'FAIL'."""
    mcap = folder / original.path.name
    mcap.write_bytes(data)
    (folder / "metadata.yaml").write_text(text)
    touched = original.touched(changed) if changed is not None else set()
    try:
        got = read(folder)
    except BagError as error:
        reader = "error" if "\n" not in str(error) else f"FAIL error of several lines: {error!r}"
    else:
        why, different = altered(got, original)
        reader = (
            f"FAIL silently wrong read ({kind}): {why}"
            if why is not None
            else "whole"
            if not different
            else "payload"
            if different <= touched
            else f"FAIL silently wrong read ({kind}): {sorted(different - touched)[:3]} changed"
        )
    outcome, detail = check_salvage(folder, original, touched)
    salvage = outcome if outcome in ("error", "salvaged", "whole") else f"FAIL salvage {outcome}: {detail}"
    try:
        result = estimate_bag(folder, cfg, inputs, warn=lambda line: None)
    except ESTIMATE_ERRORS as error:
        estimate = "error" if "\n" not in str(error) else f"FAIL error of several lines: {error!r}"
    else:
        final = result.runs[-1].last
        if reader == "whole" and (
            result.counts["samples"] != 101 or final is None or final.coefficients != original.final
        ):
            estimate = f"FAIL silently wrong estimate ({kind}): {result.counts}"
        else:
            estimate = "estimated"
    return reader, salvage, estimate


def test_every_mutant_is_refused_cleanly_or_read_whole(tmp_path):
    rng = random.Random(SEED)
    p = params()
    cfg, inputs = read_estimator(p), read_assembler(p)
    outcomes = Counter()
    failures = []
    began = time.monotonic()
    previous = signal.signal(signal.SIGALRM, _alarm)
    try:
        for variant in ("summary CRC", "no CRC"):
            source = rosbag2_layout(tmp_path / variant.replace(" ", "_") / "flight")
            if variant == "no CRC":  # the footer's summary CRC, zeroed
                data = bytearray(source.read_bytes())
                data[-8 - 4 : -8] = bytes(4)
                source.write_bytes(bytes(data))
            original = Original(source)
            original.final = estimate_bag(source.parent, cfg, inputs).runs[0].last.coefficients
            folder = tmp_path / variant.replace(" ", "_") / "mutant"
            folder.mkdir()
            for kind, data, text, changed in mutants(original, rng):
                signal.setitimer(signal.ITIMER_REAL, TIME_LIMIT)
                try:
                    result = run_mutant(folder, original, kind, data, text, changed, cfg, inputs)
                except Hang:
                    result = (f"FAIL hang over {TIME_LIMIT} s ({kind})",) * 3
                except Exception as error:  # anything but a clean error is a traceback
                    result = (f"FAIL traceback ({kind}): {type(error).__name__}: {error}",) * 3
                finally:
                    signal.setitimer(signal.ITIMER_REAL, 0)
                for part, outcome in zip(("reader", "salvage", "estimate"), result):
                    outcomes[f"{variant}: {part} {outcome if not outcome.startswith('FAIL') else 'FAIL'}"] += 1
                    if outcome.startswith("FAIL"):
                        failures.append(f"{variant}, {part}: {outcome}")
    finally:
        signal.signal(signal.SIGALRM, previous)
    wall = time.monotonic() - began
    print(f"{2 * MUTANTS} mutants in {wall:.1f} s:")
    for name, count in sorted(outcomes.items()):
        print(f"  {name}: {count}")
    assert not failures, "\n".join(failures[:20])
    # The test means something only if damage was both refused and survived.
    for variant in ("summary CRC", "no CRC"):
        assert outcomes[f"{variant}: reader error"] > MUTANTS // 2
        assert outcomes[f"{variant}: reader whole"] + outcomes[f"{variant}: reader payload"] > 20
        assert outcomes[f"{variant}: salvage salvaged"] > 10


def test_a_handful_of_mutants_through_the_command_end_in_one_line(tmp_path):
    source = rosbag2_layout(tmp_path / "flight")
    data = source.read_bytes()
    chunks = chunk_indexes(source)
    at, length = message_records(data, chunks[3])[1]
    damaged = {"length": (at + 1, struct.pack("<Q", length + 5)), "opcode": (at, b"\x07"), "truncated": None}
    group = ["--params-file", str(REPO / "bags" / "table2_group1.yaml")]
    for name, change in damaged.items():
        folder = tmp_path / name
        shutil.copytree(source.parent, folder)
        mcap = folder / source.name
        m = bytearray(data)
        if change is None:
            m = m[: len(m) * 2 // 3]
        else:
            m[change[0] : change[0] + len(change[1])] = change[1]
        mcap.write_bytes(bytes(m))
        run = subprocess.run(
            [sys.executable, "-m", "reentry_estimator.cli", "estimate", str(folder), *group],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=REPO,
            env={**os.environ, "PYTHONPATH": str(REPO)},
        )
        assert run.returncode == 2, (name, run.stdout, run.stderr)
        assert run.stderr.count("\n") == 1 and run.stderr.startswith(f"reentry-estimator: error: {mcap}: "), (
            name,
            run.stderr,
        )
