"""Topic names, as the nodes publish them, and how ROS resolves and remaps them.

The simulator's and the estimator's topics are relative names, so a namespace or a remapping
moves them (the estimator in ``/ratio`` publishes ``/ratio/estimate/state``); ``/diagnostics``
and ``/clock`` are absolute, as ROS tools expect them. Their types and contents: convert.py's
table. Plain strings, no ROS import: the bag reader, the offline path and the nodes resolve
names with the same rule.
"""

from __future__ import annotations

from collections.abc import Iterable

# The simulator's outputs: the estimator's inputs, and the truth beside them.
IMU = "imu"
VELOCITY = "velocity"
LATERAL_ACCELERATION = "lateral_acceleration"
ALTITUDE = "altitude"
TRUTH_STATE = "truth/state"
TRUTH_COEFFICIENTS = "truth/coefficients"
TRUTH = (TRUTH_STATE, TRUTH_COEFFICIENTS)  # for evaluation, not the estimator

# The estimator's outputs.
STATE = "estimate/state"
COEFFICIENTS = "estimate/coefficients"
COEFFICIENT_SIGMAS = "estimate/coefficient_sigmas"
RATIOS = "estimate/ratios"
RATIO_SIGMAS = "estimate/ratio_sigmas"
CONVERGED = "estimate/converged"

DIAGNOSTICS = "/diagnostics"
CLOCK = "/clock"


def resolve_topic(name: str) -> str:
    """The absolute name ROS gives ``name``: a relative name is relative to the root namespace."""
    return name if name.startswith("/") else "/" + name


def parse_remaps(remaps: Iterable[str] | None) -> dict[str, str]:
    """['FROM:=TO', ...] -> {absolute FROM: absolute TO} (names resolved as the reader resolves
    the bag's); a malformed one is a ValueError."""
    out = {}
    for item in remaps or ():
        src, sep, dst = item.partition(":=")
        if not sep or not src or not dst:
            raise ValueError(f"remap {item!r} is not of the form FROM:=TO")
        out[resolve_topic(src)] = resolve_topic(dst)
    return out
