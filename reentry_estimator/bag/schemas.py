"""Message schemas and type hashes for a bag, built from the installed interface files.

A bag's schema must be the text its type hash was computed from (rosbags recomputes the
RIHS01 hash from the schema and refuses a mismatch), and readers that know no types decode
from it alone. So both come from the installed ``share/<pkg>/msg/`` of the very messages we
serialise: the ``.msg`` text for the schema, the ``.json`` type description for the hash.

The schema is laid out exactly as rosbag2 Jazzy's LocalMessageDefinitionSource does: the
root ``.msg`` verbatim (comments, constants and blank lines kept), then every dependency
once, depth-first, each message's dependencies in sorted order, each preceded by ``"\\n"``,
80 ``=``, ``"\\nMSG: pkg/Type\\n"``. rosbag2's IDL fallback is not reproduced: a type with no
``.msg`` is refused instead.
"""

from __future__ import annotations

import json
import os
import re
import sys
from pathlib import Path

from .errors import UnknownTypeError

_SEPARATOR = "=" * 80
_MAX_DEPTH = 50  # rosbag2's recursion limit for nested definitions
_ROS_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_NAME = re.compile(rf"({_ROS_NAME})/(?:({_ROS_NAME})/)?({_ROS_NAME})")
# rosbag2's field-type regex, byte for byte; ASCII so that \s is what std::regex means by it.
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+", re.ASCII)
_PRIMITIVES = frozenset(
    {
        "bool",
        "byte",
        "char",
        "float32",
        "float64",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
        "string",
    }
)


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """(package, namespace, Type) of 'pkg/msg/Type' or 'pkg/Type' (namespace 'msg')."""
    match = _TYPE_NAME.fullmatch(type_name) if isinstance(type_name, str) else None
    if match is None:
        raise ValueError(f"not a ROS type name: {type_name!r} (expected 'pkg/msg/Type')")
    package, namespace, name = match.groups()
    return package, namespace or "msg", name


def full_type_name(type_name: str) -> str:
    """'pkg/msg/Type' for 'pkg/Type' or 'pkg/msg/Type': the form bags and type hashes use."""
    return "/".join(split_type_name(type_name))


def share_dir(package: str) -> Path:
    """The installed share/<package>: via the ament index when AMENT_PREFIX_PATH is set
    (as in a sourced ROS install), else sys.prefix/share (the ROS wheels' venv layout)."""
    if os.environ.get("AMENT_PREFIX_PATH"):
        try:
            from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
        except ImportError:
            pass
        else:
            try:
                return Path(get_package_share_directory(package, print_warning=False))
            except PackageNotFoundError:
                raise UnknownTypeError(
                    f"package {package!r} is not in the ament index "
                    f"(AMENT_PREFIX_PATH={os.environ['AMENT_PREFIX_PATH']})"
                ) from None
    directory = Path(sys.prefix) / "share" / package
    if not directory.is_dir():
        raise UnknownTypeError(f"package {package!r} is not installed: no {directory}")
    return directory


def _interface_file(type_name, suffix):
    package, namespace, name = split_type_name(type_name)
    path = share_dir(package) / namespace / (name + suffix)
    if not path.is_file():
        raise UnknownTypeError(f"unknown message type {type_name!r}: no {path}")
    return path


def _read_msg(type_name):
    """(verbatim .msg text, its sorted dependencies as 'pkg/Type')."""
    package = split_type_name(type_name)[0]
    # Bytes decoded without newline translation: the schema must be the file, byte for byte.
    text = _interface_file(type_name, ".msg").read_bytes().decode("utf-8")
    dependencies = set()
    for match in _FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        dependencies.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return text, sorted(dependencies)  # rosbag2 keeps them in a std::set: sorted by bytes


def message_definition(type_name: str) -> str:
    """The ros2msg schema text rosbag2 Jazzy records for ``type_name``."""
    seen = set()

    def expand(name, depth):
        if depth <= 0:
            raise ValueError(f"definition of {type_name!r} nests deeper than {_MAX_DEPTH} levels")
        text, dependencies = _read_msg(name)
        parts = [text]
        for dependency in dependencies:
            if dependency not in seen:
                seen.add(dependency)
                parts.append(f"\n{_SEPARATOR}\nMSG: {dependency}\n")
                parts.append(expand(dependency, depth - 1))
        return "".join(parts)

    return expand(type_name, _MAX_DEPTH)


def type_hash(type_name: str) -> str:
    """'RIHS01_<64 hex>' (REP 2011) of ``type_name``, from its installed type description."""
    full = full_type_name(type_name)
    path = _interface_file(full, ".json")
    try:
        hashes = json.loads(path.read_text(encoding="utf-8"))["type_hashes"]
        found = next((h["hash_string"] for h in hashes if h.get("type_name") == full), None)
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a rosidl type description ({exc})") from None
    if found is None:
        raise UnknownTypeError(f"{path} has no type hash for {full!r}")
    return found
