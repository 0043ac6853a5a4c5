"""ROS 2 params YAML files, read without ROS, and checked values that name their parameter.

A params file maps node names (or the wildcard ``/**``) to ``ros__parameters``; nested keys
are flattened with dots, exactly as ``--params-file`` presents them to a node, so the
offline CLI and the nodes see the same names.
"""

import math
import re

import yaml


class ParameterError(ValueError):
    """A parameter with a value that cannot be used; the message names both."""


def flatten(tree, prefix=""):
    """Nested dicts to ``{'a.b.c': value}``, as ROS 2 flattens params files."""
    flat = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def load_params(*paths, node="/**"):
    """Merge the parameters of ``node`` (and of ``/**``) from params files, later files winning."""
    merged = {}
    for path in paths:
        try:
            with open(path, encoding="utf-8") as handle:
                document = yaml.safe_load(handle)
        except OSError as error:
            raise ParameterError(f"params file {path}: {error.strerror}") from None
        except yaml.YAMLError as error:
            raise ParameterError(f"params file {path}: not valid YAML: {error}") from None
        if not isinstance(document, dict):
            raise ParameterError(f"params file {path}: expected a mapping of node names")
        found = False
        for section in ("/**", node):
            body = document.get(section)
            if body is None:
                continue
            if not isinstance(body, dict) or not isinstance(body.get("ros__parameters"), dict):
                raise ParameterError(f"params file {path}: '{section}' has no ros__parameters mapping")
            merged.update(flatten(body["ros__parameters"]))
            found = True
        if not found:
            raise ParameterError(f"params file {path}: no section for '/**' or '{node}'")
    return merged


class Schema(dict):
    """Flat parameters that also keep what the readers asked of each one they read.

    Running a node's readers once over its defaults in a Schema gives the exact list of the
    parameters it reads, with their kind and bounds (``fields``: name -> dict), which is what a
    ROS parameter descriptor wants; the readers stay the one place where a rule is written.
    """

    def __init__(self, params):
        super().__init__(params)
        self.fields = {}


KEY_LINE = re.compile(r"^(\s*)([A-Za-z_][\w]*):(.*)$")


def comments(path):
    """{flat name: its trailing comment} of a params file, the comment lines below it appended."""
    out, stack, last = {}, [], None
    with open(path, encoding="utf-8") as handle:
        for line in handle:
            match = KEY_LINE.match(line)
            if match:
                indent, key, rest = len(match.group(1)), match.group(2), match.group(3)
                while stack and stack[-1][0] >= indent:
                    stack.pop()
                stack.append((indent, key))
                last = None
                if "#" in rest:
                    name = ".".join(k for _, k in stack if k not in ("/**", "ros__parameters"))
                    out[name] = rest.split("#", 1)[1].strip()
                    last = name, line.index("#")
                continue
            text = line.strip()
            if text.startswith("#") and last and line.index("#") == last[1]:
                out[last[0]] += " " + text[1:].strip()
            else:
                last = None
    return {k.removeprefix("ros__parameters."): v for k, v in out.items()}


class Reader:
    """Takes typed, checked values out of a flat parameter dict and reports leftovers."""

    def __init__(self, params, prefix):
        self.params = params
        self.prefix = prefix
        self.used = set()

    def _note(self, key, kind, low=None, high=None, rule=None):
        fields = getattr(self.params, "fields", None)
        if fields is not None:
            fields[self.prefix + key] = {"kind": kind, "low": low, "high": high, "rule": rule}

    def _raw(self, key, default):
        name = self.prefix + key
        self.used.add(name)
        if name in self.params:
            return name, self.params[name]
        if default is None:
            raise ParameterError(f"parameter '{name}' is missing")
        return name, default

    def number(self, key, default=None, *, positive=False, nonnegative=False):
        self._note(key, "float", 0.0 if positive or nonnegative else None, None,
                   "> 0" if positive else ">= 0" if nonnegative else "finite")
        name, value = self._raw(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"parameter '{name}' = {value!r}: must be a number")
        value = float(value)
        if not math.isfinite(value):
            raise ParameterError(f"parameter '{name}' = {value!r}: must be finite")
        if positive and not value > 0.0:
            raise ParameterError(f"parameter '{name}' = {value!r}: must be > 0")
        if nonnegative and not value >= 0.0:
            raise ParameterError(f"parameter '{name}' = {value!r}: must be >= 0")
        return value

    def integer(self, key, default=None, *, minimum=None):
        self._note(key, "integer", minimum, None, None if minimum is None else f">= {minimum}")
        name, value = self._raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f"parameter '{name}' = {value!r}: must be an integer")
        if minimum is not None and value < minimum:
            raise ParameterError(f"parameter '{name}' = {value!r}: must be >= {minimum}")
        return value

    def flag(self, key, default=None):
        self._note(key, "bool")
        name, value = self._raw(key, default)
        if not isinstance(value, bool):
            raise ParameterError(f"parameter '{name}' = {value!r}: must be true or false")
        return value

    def text(self, key, default=None):
        self._note(key, "string", rule="non-empty")
        name, value = self._raw(key, default)
        if not isinstance(value, str) or not value:
            raise ParameterError(f"parameter '{name}' = {value!r}: must be a non-empty string")
        return value

    def texts(self, key, default=None):
        """A list of strings, empty entries left out (a params file cannot hold an empty list)."""
        self._note(key, "strings")
        name, value = self._raw(key, default)
        if isinstance(value, (bytes, bytearray)) and not value:     # rclpy's type for []
            value = []
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ParameterError(f"parameter '{name}' = {value!r}: must be a list of strings")
        return tuple(v for v in value if v)

    def choice(self, key, choices, default=None):
        self._note(key, "string", rule="one of " + ", ".join(choices))
        name, value = self._raw(key, default)
        if value not in choices:
            raise ParameterError(f"parameter '{name}' = {value!r}: must be one of {', '.join(choices)}")
        return value

    def numbers(self, key, length, default=None):
        self._note(key, "floats", rule=f"{length} finite numbers")
        name, value = self._raw(key, default)
        if not isinstance(value, (list, tuple)) or len(value) != length:
            raise ParameterError(f"parameter '{name}' = {value!r}: must be a list of {length} numbers")
        out = []
        for item in value:
            if isinstance(item, bool) or not isinstance(item, (int, float)) or not math.isfinite(item):
                raise ParameterError(f"parameter '{name}' = {value!r}: must hold finite numbers")
            out.append(float(item))
        return out

    def check_unknown(self, ignore=()):
        """A misspelt parameter is an error, not a silently ignored default.

        ``ignore`` lists sub-namespaces that another reader owns.
        """
        unknown = sorted(k for k in self.params if k.startswith(self.prefix) and k not in self.used
                         and not k.startswith(tuple(ignore)))
        if unknown:
            raise ParameterError(f"unknown parameter(s): {', '.join(unknown)}")
