"""Write ROS 2 bags as rosbag2 Jazzy's MCAP storage plugin does, without a ROS graph.

What ``ros2 bag record`` produces, reproduced record for record where readers look:

* Header profile ``ros2``; one ``ros2msg`` schema per type (schemas.py), one ``cdr`` channel
  per topic whose metadata holds the v9 ``offered_qos_profiles`` YAML (qos.py) and the
  ``topic_type_hash``;
* messages with sequence 0 (Jazzy has no sequence numbers), log time = receive time;
* a ``rosbag2`` metadata record holding the bag metadata (version 9) right after the header
  and again at close: rosbag2 reads the last one, and without it assumes version 8 and
  misreads the v9 string enums;
* in a bag folder, ``<name>_0.mcap`` plus ``metadata.yaml`` written at close, its topic QoS
  identical to the channels' (rosbags silently drops channels whose QoS differs).

Chunks are uncompressed by default, as rosbag2's default; zstd/lz4 here is MCAP chunk
compression (rosbag2's storage presets), not rosbag2's file/message compression, so the
metadata's ``compression_format`` stays empty either way. The mcap writer streams finished
chunks to disk: memory stays at about one chunk plus small indexes, whatever the bag size.
Unlike rosbag2 (noChunkCRC) chunk CRCs are kept: readers only gain from checking them.
"""

from __future__ import annotations

import operator
import os
from importlib import metadata as _dist
from pathlib import Path

import yaml
from mcap.writer import CompressionType, IndexType, Writer

from .qos import OfferedQos, profile_list, qos_yaml
from .schemas import full_type_name, message_definition, type_hash

VERSION = 9  # rosbag2 metadata version of Jazzy (0.26.x)
ROS_DISTRO = "jazzy"  # the format and the installed message definitions are Jazzy's
STORAGE_ID = "mcap"
PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
METADATA_RECORD = "rosbag2"
_INT64_MAX = (1 << 63) - 1  # rosbag2's starting_time before the first message

COMPRESSION = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}


def _version(distribution):
    try:
        return _dist.version(distribution)
    except _dist.PackageNotFoundError:
        return "unknown"


LIBRARY = f"reentry_estimator {_version('reentry_estimator')}; mcap-python {_version('mcap')}"


class _YamlCppDumper(yaml.SafeDumper):
    """Block YAML laid out as yaml-cpp emits it (sequences indented under their key, ``~``,
    ``""``), so our metadata reads like rosbag2's; any YAML parser reads both the same."""

    def increase_indent(self, flow=False, indentless=False):
        return super().increase_indent(flow, False)


def _represent_str(dumper, value):
    if value == "":
        return dumper.represent_scalar("tag:yaml.org,2002:str", "", style='"')
    return dumper.represent_str(value)


_YamlCppDumper.add_representer(type(None), lambda d, _: d.represent_scalar("tag:yaml.org,2002:null", "~"))
_YamlCppDumper.add_representer(str, _represent_str)


def _dump(data):
    # Wide lines: PyYAML would otherwise move long scalars (type hashes) to a line of their own.
    return yaml.dump(data, Dumper=_YamlCppDumper, sort_keys=False, default_flow_style=False, width=1 << 16)


def _ros_type_of(message):
    """'pkg/msg/Type' of a generated rclpy message instance, else None."""
    cls = type(message)
    module = cls.__module__.split(".")
    if len(module) < 2 or not hasattr(cls, "get_fields_and_field_types"):
        return None
    return f"{module[0]}/{module[1]}/{cls.__name__}"


def _nanoseconds(value, what):
    try:
        ns = operator.index(value)  # ints (numpy's too); floats would silently lose ns
    except TypeError:
        raise TypeError(f"{what} must be an int of nanoseconds, not {type(value).__name__}") from None
    if not 0 <= ns <= _INT64_MAX:
        raise ValueError(f"{what} {ns} is outside 0..2**63-1 ns")
    return ns


class _Topic:
    __slots__ = ("channel", "count", "hash", "name", "profiles", "type")

    def __init__(self, name, type_name, profiles, type_hash_, channel):
        self.name, self.type, self.profiles = name, type_name, profiles
        self.hash, self.channel, self.count = type_hash_, channel, 0


class BagWriter:
    """A rosbag2 (Jazzy, MCAP) bag being written: ``add_topic``, ``write``, ``close``.

    ``path`` ending in ``.mcap`` is written as that single file; any other path becomes a
    bag folder with ``<name>_0.mcap`` and ``metadata.yaml``. An existing target is refused.
    """

    def __init__(self, path: str | os.PathLike[str], compression: str = "none", chunk_size: int = 768 * 1024) -> None:
        if compression not in COMPRESSION:
            raise ValueError(f"compression {compression!r} is not one of {sorted(COMPRESSION)}")
        if type(chunk_size) is not int or chunk_size <= 0:
            raise ValueError(f"chunk_size must be a positive int of bytes, not {chunk_size!r}")
        self.path = Path(os.fspath(path))
        if str(path).endswith(".mcap"):
            self.folder = None
            self.mcap_path = self.path
            self.mcap_path.parent.mkdir(parents=True, exist_ok=True)
        else:
            self.folder = self.path
            try:
                self.folder.mkdir(parents=True)
            except FileExistsError:
                raise FileExistsError(f"bag folder {self.folder} already exists: refusing to overwrite it") from None
            self.mcap_path = self.folder / f"{self.folder.name}_0.mcap"
        try:
            self._stream = open(self.mcap_path, "xb")  # exclusive: never overwrite
        except FileExistsError:
            raise FileExistsError(f"bag file {self.mcap_path} already exists: refusing to overwrite it") from None
        self._topics: dict[str, _Topic] = {}  # topic name -> _Topic, in registration order
        self._schemas: dict[str, tuple[int, str]] = {}  # type name -> (schema id, type hash)
        self._count = 0
        self._start: int | None = None  # log times of the first and last message, once there is one
        self._end: int | None = None
        self._closed = False
        try:
            self._mcap = Writer(
                self._stream, chunk_size=chunk_size, compression=COMPRESSION[compression], index_types=IndexType.ALL
            )
            self._mcap.start(profile=PROFILE, library=LIBRARY)
            self._write_metadata_record()  # rosbag2 writes one at open as well
        except BaseException:
            self._closed = True
            self._stream.close()
            raise

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()  # also on error: what was written stays a readable bag

    @property
    def message_count(self) -> int:
        return self._count

    def _check_open(self):
        if self._closed:
            raise ValueError(f"bag {self.path} is closed")

    def add_topic(
        self, name: str, type_name: str, qos: OfferedQos | list[OfferedQos] | tuple[OfferedQos, ...] | None = None
    ) -> None:
        """Register ``name`` with messages of ``type_name`` ('pkg/msg/Type') as offered by
        publishers with ``qos`` (an OfferedQos or a list of them; default one OfferedQos()).

        Registering the same topic again with the same type and QoS is a no-op.
        """
        self._check_open()
        if not isinstance(name, str) or not name:
            raise ValueError(f"topic name must be a non-empty string, not {name!r}")
        type_name = full_type_name(type_name)
        if qos is None:
            qos = [OfferedQos()]
        profiles = [qos] if isinstance(qos, OfferedQos) else profile_list(qos)
        known = self._topics.get(name)
        if known is not None:
            if known.type == type_name and known.profiles == profiles:
                return
            raise ValueError(f"topic {name!r} is already registered as {known.type} with other QoS or type")
        if type_name not in self._schemas:
            text = message_definition(type_name)  # both first: no half-registered type
            hash_ = type_hash(type_name)
            schema = self._mcap.register_schema(type_name, SCHEMA_ENCODING, text.encode("utf-8"))
            self._schemas[type_name] = (schema, hash_)
        schema, hash_ = self._schemas[type_name]
        channel = self._mcap.register_channel(
            name, MESSAGE_ENCODING, schema, {"offered_qos_profiles": qos_yaml(profiles), "topic_type_hash": hash_}
        )
        self._topics[name] = _Topic(name, type_name, profiles, hash_, channel)

    def write(self, topic: str, message: object, log_time: int, publish_time: int | None = None) -> None:
        """Append one message: a message instance of the topic's type, or its CDR bytes
        (with the 4-byte encapsulation header). Times are int ns; ``log_time`` is the
        receive time rosbag2 orders, plays and measures the bag by."""
        self._check_open()
        info = self._topics.get(topic)
        if info is None:
            raise ValueError(f"topic {topic!r} is not registered: call add_topic first")
        if isinstance(message, (bytes, bytearray, memoryview)):
            data = bytes(message)
            if len(data) < 4:
                raise ValueError(
                    f"{len(data)} bytes on {topic!r} are not CDR: shorter than the 4-byte encapsulation header"
                )
        else:
            given = _ros_type_of(message)
            if given != info.type:
                raise TypeError(f"topic {topic!r} carries {info.type}, not {given or type(message).__name__}")
            from rclpy.serialization import serialize_message

            data = serialize_message(message)
        log_time = _nanoseconds(log_time, "log_time")
        publish_time = log_time if publish_time is None else _nanoseconds(publish_time, "publish_time")
        self._mcap.add_message(info.channel, log_time=log_time, data=data, publish_time=publish_time, sequence=0)
        info.count += 1
        self._count += 1
        if self._start is None or self._end is None:
            self._start = self._end = log_time
        else:
            self._start = min(self._start, log_time)
            self._end = max(self._end, log_time)

    def close(self) -> None:
        """Finish the bag: final ``rosbag2`` record, MCAP summary, then metadata.yaml."""
        if self._closed:
            return
        self._closed = True
        try:
            self._mcap.flush()  # last chunk first, as rosbag2 lays it out
            self._write_metadata_record()
            self._mcap.finish()
        finally:
            self._stream.close()
        if self.folder is not None:
            text = _dump({"rosbag2_bagfile_information": self.metadata()})
            with open(self.folder / "metadata.yaml", "x", encoding="utf-8") as f:
                f.write(text)

    def _write_metadata_record(self):
        # yaml-cpp's Dump, which rosbag2 stores here, ends without a newline.
        text = _dump(self.metadata()).rstrip("\n")
        self._mcap.add_metadata(METADATA_RECORD, {"serialized_metadata": text})

    def metadata(self) -> dict:
        """The bag metadata so far, as rosbag2 v9 encodes it (metadata.yaml's content)."""
        if self._start is None or self._end is None:  # no message yet
            start, duration = _INT64_MAX, 0
        else:
            start, duration = self._start, self._end - self._start
        file_name = self.mcap_path.name
        return {
            "version": VERSION,
            "storage_identifier": STORAGE_ID,
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self._count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.type,
                        "serialization_format": MESSAGE_ENCODING,
                        "offered_qos_profiles": [p.as_dict() for p in t.profiles],
                        "type_description_hash": t.hash,
                    },
                    "message_count": t.count,
                }
                for t in self._topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [file_name],
            "files": [
                {
                    "path": file_name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": self._count,
                }
            ],
            "custom_data": None,
            "ros_distro": ROS_DISTRO,
        }
