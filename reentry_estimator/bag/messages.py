"""Bag type names to the installed Python message classes, and CDR decoding (rclpy's, and
bag/cdr's light one for the estimator's input types).

A bag names its types ``pkg/msg/Type``; the generated class is ``Type`` in module ``pkg.msg``.
A type whose package is not installed here is no error for reading a bag (its messages stay raw
bytes, and a player can still republish them), only for decoding them: so ``message_class``
returns None for it and ``decode`` refuses it.

Type names come from the files, so nothing is imported unless it looks like a ROS interface
package (an installed package with a ``msg``, ``srv`` or ``action`` subpackage): a bag must not
make us import arbitrary modules.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import re
from pathlib import Path

from . import cdr
from .errors import BagError

_NAME = r"[A-Za-z][A-Za-z0-9_]*"
_TYPE_NAME = re.compile(rf"({_NAME})/(?:({_NAME})/)?({_NAME})")
_NAMESPACES = ("msg", "srv", "action")  # srv/action: service and action event and feedback topics


def _split(type_name):
    match = _TYPE_NAME.fullmatch(type_name) if isinstance(type_name, str) else None
    if match is None or (match.group(2) or "msg") not in _NAMESPACES:
        raise BagError(f"not a ROS message type name: {type_name!r} (expected 'pkg/msg/Type')")
    package, namespace, name = match.groups()
    return package, namespace or "msg", name


def _has_interfaces(package, namespace):
    """Whether ``package`` is installed with a ``namespace`` subpackage, found without importing it."""
    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        return False
    locations = spec.submodule_search_locations if spec is not None else None
    return bool(locations) and any((Path(p) / namespace / "__init__.py").is_file() for p in locations)


@functools.cache
def message_class(type_name: str) -> type | None:
    """The installed message class of 'pkg/msg/Type' (or 'pkg/Type'); None if it is not installed.

    BagError for a name that cannot be a type, or for a package that is there but fails to import.
    """
    package, namespace, name = _split(type_name)
    if not _has_interfaces(package, namespace):
        return None
    module_name = f"{package}.{namespace}"
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        if error.name in (package, module_name):
            return None
        raise BagError(f"message type {type_name}: importing {module_name} failed: {error}") from error
    except ImportError as error:
        raise BagError(f"message type {type_name}: importing {module_name} failed: {error}") from error
    cls = getattr(module, name, None)
    if not isinstance(cls, type) or not hasattr(type(cls), "__import_type_support__"):
        return None  # not a generated message class (rosidl gives each a metaclass with this)
    return cls


def decode(type_name: str, data: bytes) -> object:
    """The message object of CDR ``data`` (with its 4-byte encapsulation header) of ``type_name``."""
    cls = message_class(type_name)
    if cls is None:
        raise BagError(
            f"cannot decode {type_name}: that message type is not installed here "
            "(its raw CDR bytes can still be read and republished)"
        )
    from rclpy.serialization import (
        deserialize_message,  # here: no rclpy on the offline path but for a type cdr does not take
    )

    try:
        return deserialize_message(bytes(data), cls)
    except (RuntimeError, ValueError) as error:  # rclpy's RMWError is a RuntimeError
        raise BagError(f"cannot decode {len(data)} bytes as {type_name}: {error}") from None


def decode_light(type_name: str, data: bytes) -> object:
    """The message of CDR ``data`` as bag/cdr decodes it where it takes the type (a light named
    tuple with the same fields, built without rclpy's generated message), else as :func:`decode`
    does: what the estimator's inputs are read through, in a bag and on a topic alike."""
    light = cdr.decode(type_name, data)
    return light if light is not None else decode(type_name, data)
