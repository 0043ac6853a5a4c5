"""The offered QoS profiles a bag records per topic, in rosbag2's version-9 YAML form.

rosbag2 stores, for every topic, the QoS its publishers offered; ``ros2 bag play`` adapts
its own publishers' reliability and durability to them. Version 9 (Jazzy) writes the
policies as rmw's lowercase names (``keep_last``, ``reliable``, ...) where version 8 and
older wrote integers, and durations as ``{sec, nsec}`` maps of ``rmw_time_t``.

The defaults are rclpy's ``QoSProfile`` defaults (every policy left to the middleware, 0/0
durations meaning "unspecified") except ``depth``, which is deep enough that a player
replaying faster than the subscribers drain does not drop messages.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import yaml

UNSPECIFIED = (0, 0)  # RMW_DURATION_UNSPECIFIED: the middleware default
INFINITE = (9223372036, 854775807)  # RMW_DURATION_INFINITE, as discovery reports it

# rmw_qos_*_policy_to_str names (rmw 7.3, Jazzy); 'unknown' is what rosbag2 writes for a
# value outside them, e.g. the history of a publisher seen through graph discovery.
HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
RELIABILITY = ("system_default", "reliable", "best_effort", "best_available", "unknown")
DURABILITY = ("system_default", "transient_local", "volatile", "best_available", "unknown")
LIVELINESS = ("system_default", "automatic", "manual_by_topic", "best_available", "unknown")

_POLICIES = {"history": HISTORY, "reliability": RELIABILITY, "durability": DURABILITY, "liveliness": LIVELINESS}
_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")
_UINT64 = 1 << 64


@dataclass(frozen=True)
class OfferedQos:
    """One publisher's offered QoS; fields, order and names as rosbag2 v9 writes them."""

    history: str = "keep_last"
    depth: int = 1000
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline: tuple = UNSPECIFIED  # (sec, nsec)
    lifespan: tuple = UNSPECIFIED
    liveliness: str = "system_default"
    liveliness_lease_duration: tuple = UNSPECIFIED
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self):
        for name, allowed in _POLICIES.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"QoS {name} {getattr(self, name)!r} is not one of {allowed}")
        if type(self.depth) is not int or not 0 <= self.depth < _UINT64:
            raise ValueError(f"QoS depth must be a non-negative int, not {self.depth!r}")
        for name in _DURATIONS:
            value = getattr(self, name)
            try:
                sec, nsec = value
            except (TypeError, ValueError):
                raise ValueError(f"QoS {name} must be a (sec, nsec) pair, not {value!r}") from None
            if not all(type(v) is int and 0 <= v < _UINT64 for v in (sec, nsec)):
                raise ValueError(f"QoS {name} must be non-negative ints (sec, nsec), not {value!r}")
            object.__setattr__(self, name, (sec, nsec))  # lists in, hashable tuples kept
        if not isinstance(self.avoid_ros_namespace_conventions, bool):
            raise ValueError("QoS avoid_ros_namespace_conventions must be a bool")

    def as_dict(self) -> dict:
        """The profile as rosbag2 v9 encodes it: durations as {'sec', 'nsec'} maps, in order."""
        out = {}
        for field in fields(self):
            value = getattr(self, field.name)
            out[field.name] = {"sec": value[0], "nsec": value[1]} if field.name in _DURATIONS else value
        return out


def profile_list(profiles: list[OfferedQos] | tuple[OfferedQos, ...]) -> list[OfferedQos]:
    """A list of OfferedQos from a list/tuple of them; anything else is refused."""
    if not isinstance(profiles, (list, tuple)):
        raise TypeError(f"offered QoS must be a list of OfferedQos, not {type(profiles).__name__}")
    for profile in profiles:
        if not isinstance(profile, OfferedQos):
            raise TypeError(f"offered QoS must be OfferedQos, not {type(profile).__name__}")
    return list(profiles)


def qos_yaml(profiles: list[OfferedQos] | tuple[OfferedQos, ...]) -> str:
    """The channel's 'offered_qos_profiles' string: the YAML block sequence yaml-cpp's
    ``Dump`` makes of the profiles (no trailing newline; ``[]`` when there are none)."""
    dicts = [p.as_dict() for p in profile_list(profiles)]
    return yaml.safe_dump(dicts, sort_keys=False, default_flow_style=False).rstrip("\n")
