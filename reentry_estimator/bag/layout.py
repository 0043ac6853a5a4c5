"""What a rosbag2 bag is made of: the files of a bag path, its ``metadata.yaml``, and the channels
of an MCAP file as ROS 2 topics.

A bag is a bare ``.mcap`` file, a bag folder whose ``metadata.yaml`` lists its files, or a split
bag folder of ``.mcap`` files without one (taken in natural order: ``_2`` before ``_10``). The
MCAP files are the truth: topics, types, QoS and counts come from each file's summary, and
``metadata.yaml`` only says which files make the bag (and fills a type hash a file lacks). A
file it lists is judged by where it leads: one outside the bag folder is refused.

Names are given as ROS resolves them: a relative topic name (``groundtruth``, as some writers
store it) is relative to the root namespace, ``/groundtruth``; a legacy type name ``pkg/Type``
is ``pkg/msg/Type``. A channel that cannot be a ROS 2 topic (not CDR, no schema) is not read:
it is listed in ``BagReader.skipped`` with the reason, for the tools to warn about or refuse.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path, PurePath

import yaml
from mcap.records import Channel, Schema

from ..messages.topics import resolve_topic
from .errors import BagError, printable
from .schemas import full_type_name

SERIALIZATION = "cdr"  # the ROS 2 serialization: the only message encoding read
# libyaml's safe loader where PyYAML has it: the pure-Python one takes longer over a bag's
# metadata.yaml than reading a short bag's messages.
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


@dataclass(frozen=True)
class _Channel:
    """A channel read as a ROS 2 topic: its resolved name, full type name, QoS YAML and type hash."""

    topic: str
    type: str
    qos: str
    type_hash: str


def _type_name(name):
    """'pkg/msg/Type' for a legacy 'pkg/Type' (older rosbag2), so every tool sees one form."""
    try:
        return full_type_name(name)
    except ValueError:
        return name


def _natural_key(path):
    """Sort key that orders digit runs by value: bag_2.mcap before bag_10.mcap."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def _read_yaml(meta):
    try:
        document = yaml.load(meta.read_text(encoding="utf-8"), Loader=_YAML_LOADER)
    except OSError as error:
        raise BagError(f"{meta}: cannot read: {error.strerror}") from None
    except (yaml.YAMLError, UnicodeDecodeError) as error:
        raise BagError(f"{meta}: not valid YAML: {' '.join(str(error).split())}") from None
    info = document.get("rosbag2_bagfile_information") if isinstance(document, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{meta}: no 'rosbag2_bagfile_information' mapping: not a rosbag2 metadata file")
    return info


def _files_from_metadata(folder, meta, info):
    """The files metadata.yaml lists, each once, none outside the bag folder."""
    storage = info.get("storage_identifier", "mcap")
    if storage != "mcap":
        raise BagError(f"{meta}: storage '{printable(storage)}' is not MCAP; only MCAP bags can be read")
    if info.get("compression_mode"):
        raise BagError(
            f"{meta}: compression_mode '{printable(info['compression_mode'])}': compressed bag "
            "files are not supported (decompress them, or record with MCAP chunk compression)"
        )
    names = info.get("relative_file_paths")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
        raise BagError(f"{meta}: 'relative_file_paths' must be a non-empty list of file names")
    root = os.path.realpath(folder)
    files = []
    for name in names:
        parts = PurePath(name).parts
        if not parts:  # '.', './': the folder itself
            raise BagError(
                f"{meta}: lists '{printable(name)}', which names no file (each entry of "
                f"'relative_file_paths' is a file in {folder})"
            )
        # Judged by where it leads, as the system opens it (symlinks followed, then '..'), not by
        # its spelling: 'sub/../x.mcap' stays in, a link to a file elsewhere does not.
        outside = _outside(root, folder / name)
        if outside:
            raise BagError(
                f"{meta}: lists '{printable(name)}', a path outside the bag folder {folder}"
                + (f" (it leads to {printable(outside)})" if not PurePath(name).is_absolute() else "")
            )
        # Relative to the bag folder; before metadata version 4 they began with its name.
        candidates = [folder / name, folder / parts[-1]]
        if len(parts) > 1 and parts[0] == folder.name:
            candidates.insert(1, folder.joinpath(*parts[1:]))
        found = next((c for c in candidates if c.is_file()), None)
        if found is None:
            raise BagError(f"{meta}: lists '{printable(name)}', which is not in {folder}")
        outside = _outside(root, found)
        if outside:
            raise BagError(
                f"{meta}: lists '{printable(name)}', a path outside the bag folder {folder} "
                f"(it leads to {printable(outside)})"
            )
        if not any(os.path.samefile(found, f) for f in files):  # listed twice, read once
            files.append(found)
    return files


def _outside(root, path):
    """The real path of ``path`` if it lies outside the real folder ``root``, else ''."""
    real = os.path.realpath(path)
    return "" if os.path.commonpath([root, real]) == root else real


def bag_files(path: Path) -> tuple[list[Path], dict | None]:
    """(files, metadata.yaml contents or None) of a bag path; BagError if it is no bag."""
    if not path.exists():
        raise BagError(f"{path}: no such file or folder")
    if path.is_file():
        return [path], None
    if not path.is_dir():
        raise BagError(f"{path}: neither a file nor a folder")
    root = os.path.realpath(path)
    meta = path / "metadata.yaml"
    if meta.is_file():
        if _outside(root, meta):
            raise BagError(f"{meta}: a link to {printable(_outside(root, meta))}, outside the bag folder {path}")
        info = _read_yaml(meta)
        return _files_from_metadata(path, meta, info), info
    try:
        files = sorted((p for p in path.iterdir() if p.suffix == ".mcap" and p.is_file()), key=_natural_key)
    except OSError as error:
        raise BagError(f"{path}: cannot list the folder: {error.strerror}") from None
    if not files:
        raise BagError(f"{path}: not a bag: the folder has no metadata.yaml and no .mcap files")
    for file in files:
        outside = _outside(root, file)
        if outside:
            raise BagError(f"{file}: a link to {printable(outside)}, outside the bag folder {path}")
    return files, None


def metadata_hashes(info: dict | None) -> dict[str, str]:
    """topic -> type_description_hash from metadata.yaml (version 7 on), for files that lack one."""
    hashes = {}
    for entry in (info or {}).get("topics_with_message_count") or []:
        topic = entry.get("topic_metadata") if isinstance(entry, dict) else None
        if (
            isinstance(topic, dict)
            and isinstance(topic.get("type_description_hash"), str)
            and isinstance(topic.get("name"), str)
        ):
            hashes[resolve_topic(topic["name"])] = topic["type_description_hash"].strip()
    return hashes


def readable_channels(
    channel_records: dict[int, Channel], schemas: dict[int, Schema]
) -> tuple[dict[int, _Channel], dict[str, str]]:
    """(channel id -> _Channel, topic -> why it is skipped): no schema or not CDR cannot be ROS 2."""
    channels, skipped = {}, {}
    for record in channel_records.values():
        topic = resolve_topic(record.topic)
        schema = schemas.get(record.schema_id)
        if record.message_encoding != SERIALIZATION:
            skipped[topic] = (
                f"message encoding '{printable(record.message_encoding)}' (only "
                f"'{SERIALIZATION}', the ROS 2 serialization, can be read)"
            )
        elif schema is None:
            skipped[topic] = "no schema, so its message type is unknown"
        else:
            channels[record.id] = _Channel(
                topic,
                _type_name(schema.name),
                record.metadata.get("offered_qos_profiles", ""),
                record.metadata.get("topic_type_hash", ""),
            )
    return channels, skipped
