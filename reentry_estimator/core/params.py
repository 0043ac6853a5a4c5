"""ROS 2 params YAML files, read without ROS, and checked values that name their parameter.

A params file maps node names (or the wildcard ``/**``) to ``ros__parameters``; nested keys
are flattened with dots, exactly as ``--params-file`` presents them to a node, so the
offline CLI and the nodes see the same names. The files of ``config/`` are written here from the
parameter table (:func:`render`; ``python -m reentry_estimator.core.params --write config/``), so
their comments are the table's descriptions and their values its defaults.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import textwrap
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from .parameters import FILES, NOTES, SECTIONS, TABLE, File, Rule, Spec


class ParameterError(ValueError):
    """A parameter with a value that cannot be used; the message names both."""


def flatten(tree: dict, prefix: str = "") -> dict[str, Any]:
    """Nested dicts to ``{'a.b.c': value}``, as ROS 2 flattens params files."""
    flat = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def load_params(*paths: str | Path, node: str = "/**") -> dict[str, Any]:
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
    """Flat parameters that also keep the rule each reader applied to each name it read.

    Running a node's readers once over its defaults in a Schema gives the exact list of the
    parameters it reads (``fields``: name -> :class:`~.parameters.Rule`); the table's rule for each
    must be the same (``test_core_params_table``), so a reader cannot check what the table does not say.
    """

    def __init__(self, params: dict) -> None:
        super().__init__(params)
        self.fields: dict[str, Rule] = {}


class Reader:
    """Takes typed, checked values out of a flat parameter dict and reports leftovers.

    ``get`` reads a parameter of the table (:data:`~.parameters.TABLE`) by its rule; the typed
    methods are those rules, for parameters outside the table (Table 2's extra groups) too.
    """

    def __init__(self, params: Mapping[str, Any], prefix: str) -> None:
        self.params = params
        self.prefix = prefix
        self.used: set[str] = set()

    def _note(self, key: str, rule: Rule) -> None:
        fields = getattr(self.params, "fields", None)
        if fields is not None:
            fields[self.prefix + key] = rule

    def _raw(self, key, default):
        name = self.prefix + key
        self.used.add(name)
        if name in self.params:
            return name, self.params[name]
        if default is None:
            raise ParameterError(f"parameter '{name}' is missing")
        return name, default

    def get(self, key: str) -> Any:
        """The table's parameter ``prefix + key``, checked by its rule; its default where it is optional."""
        spec = TABLE[self.prefix + key]
        return getattr(self, spec.rule.method)(key, default=spec.default if spec.optional else None, **spec.rule.kwargs)

    def number(
        self, key: str, default: float | None = None, *, positive: bool = False, nonnegative: bool = False
    ) -> float:
        self._note(key, Rule.of("number", positive=positive, nonnegative=nonnegative))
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

    def probability(self, key: str, default: float | None = None) -> float:
        """A number strictly between 0 and 1 (a quantile, a false-alarm rate, a fraction)."""
        value = self.number(key, default)
        self._note(key, Rule.of("probability"))
        if not 0.0 < value < 1.0:
            raise ParameterError(f"parameter '{self.prefix}{key}' = {value!r}: must be a probability in (0, 1)")
        return value

    def integer(self, key: str, default: int | None = None, *, minimum: int | None = None) -> int:
        self._note(key, Rule.of("integer", minimum=minimum))
        name, value = self._raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f"parameter '{name}' = {value!r}: must be an integer")
        if minimum is not None and value < minimum:
            raise ParameterError(f"parameter '{name}' = {value!r}: must be >= {minimum}")
        return value

    def flag(self, key: str, default: bool | None = None) -> bool:
        self._note(key, Rule.of("flag"))
        name, value = self._raw(key, default)
        if not isinstance(value, bool):
            raise ParameterError(f"parameter '{name}' = {value!r}: must be true or false")
        return value

    def text(self, key: str, default: str | None = None) -> str:
        self._note(key, Rule.of("text"))
        name, value = self._raw(key, default)
        if not isinstance(value, str) or not value:
            raise ParameterError(f"parameter '{name}' = {value!r}: must be a non-empty string")
        return value

    def texts(self, key: str, default: list | None = None) -> tuple[str, ...]:
        """A list of strings, empty entries left out (a params file cannot hold an empty list)."""
        self._note(key, Rule.of("texts"))
        name, value = self._raw(key, default)
        if isinstance(value, (bytes, bytearray)) and not value:  # rclpy's type for []
            value = []
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ParameterError(f"parameter '{name}' = {value!r}: must be a list of strings")
        return tuple(v for v in value if v)

    def subset(self, key: str, default: list | None = None, *, choices: tuple) -> tuple[str, ...]:
        """Some of ``choices``, each at most once and at least one, in the order of ``choices``."""
        names = self.texts(key, default)
        self._note(key, Rule.of("subset", choices=tuple(choices)))
        bad = [n for n in names if n not in choices]
        if bad or len(set(names)) != len(names) or not names:
            raise ParameterError(
                f"parameter '{self.prefix}{key}' = {list(names)!r}: must list each of "
                f"{', '.join(choices)} at most once (at least one)"
            )
        return tuple(c for c in choices if c in names)

    def choice(self, key: str, choices: tuple, default: str | None = None) -> str:
        self._note(key, Rule.of("choice", choices=tuple(choices)))
        name, value = self._raw(key, default)
        if value not in choices:
            raise ParameterError(f"parameter '{name}' = {value!r}: must be one of {', '.join(choices)}")
        return value

    def numbers(self, key: str, length: int, default: list | None = None) -> list[float]:
        self._note(key, Rule.of("numbers", length=length))
        name, value = self._raw(key, default)
        if not isinstance(value, (list, tuple)) or len(value) != length:
            raise ParameterError(f"parameter '{name}' = {value!r}: must be a list of {length} numbers")
        out = []
        for item in value:
            if isinstance(item, bool) or not isinstance(item, (int, float)) or not math.isfinite(item):
                raise ParameterError(f"parameter '{name}' = {value!r}: must hold finite numbers")
            out.append(float(item))
        return out

    def check_unknown(self, ignore: Iterable[str] = ()) -> None:
        """A misspelt parameter is an error, not a silently ignored default.

        ``ignore`` lists sub-namespaces that another reader owns.
        """
        unknown = sorted(
            k
            for k in self.params
            if k.startswith(self.prefix) and k not in self.used and not k.startswith(tuple(ignore))
        )
        if unknown:
            raise ParameterError(f"unknown parameter(s): {', '.join(unknown)}")


# --- config/*.yaml written from the table -----------------------------------------------------

COMMENT_COLUMN = 41  # where a key's comment starts, and its continuation lines
COMMENT_WIDTH = 68  # characters of comment text per line
LINE_WIDTH = 112
PLAIN = re.compile(r"[A-Za-z_][\w.]*")


def yaml_value(value: Any) -> str:
    """A value as params-file YAML that reads back as the same value and type (``1.0e-10``, not
    ``1e-10``, which YAML 1.1 reads as a string)."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, (int, float)):
        text = repr(value)
        if isinstance(value, float) and "e" in text and "." not in text:
            text = text.replace("e", ".0e")
    elif isinstance(value, str):
        text = value if PLAIN.fullmatch(value) else json.dumps(value)
    elif isinstance(value, (list, tuple)):
        return "[" + ", ".join(yaml_value(v) for v in value) + "]"
    else:
        raise TypeError(f"no params-file form for {value!r}")
    if yaml.safe_load(text) != value or type(yaml.safe_load(text)) is not type(value):
        text = json.dumps(value)
    return text


def _commented(line: str, note: str) -> list[str]:
    if not note:
        return [line]
    start = max(COMMENT_COLUMN, len(line) + 3)  # a long key line: its comment after three spaces
    first = textwrap.wrap(note, min(COMMENT_WIDTH, LINE_WIDTH - start - 2))[0]
    rest = textwrap.wrap(note[len(first) :].strip(), COMMENT_WIDTH)
    return [f"{line.ljust(start)}# {first}"] + [" " * COMMENT_COLUMN + f"# {c}" for c in rest]


def _block(indent: str, text: str, width: int = 100) -> list[str]:
    lines = []
    for paragraph in text.split("\n\n"):
        lines += [f"{indent}# {t}" for t in textwrap.wrap(paragraph, width - len(indent) - 2)] + [f"{indent}#"]
    return lines[:-1]


def render(name: str) -> str:
    """config/``name`` as the table makes it: header, then each parameter with its comment."""
    spec = FILES[name]
    lines = _block("", spec.header) + ["/**:", "  ros__parameters:"]
    opened: list[str] = []

    def tree(entries: list[tuple[str, Any, str]], sections: dict[str, str]) -> None:
        for flat, value, note in entries:
            parts = flat.split(".")
            depth = 0
            while depth < len(opened) and depth < len(parts) - 1 and opened[depth] == parts[depth]:
                depth += 1
            del opened[depth:]
            for level in range(depth, len(parts) - 1):
                section = ".".join(parts[: level + 1])
                indent = "  " * (level + 2)
                if section in NOTES:
                    lines.extend(_block(indent, NOTES[section]))
                if section in spec.flow:
                    members = [(k, v) for k, v, _ in entries if k.startswith(section + ".")]
                    if flat != members[0][0]:
                        break
                    body = ", ".join(f"{k.rsplit('.', 1)[1]}: {yaml_value(v)}" for k, v in members)
                    lines.extend(_commented(f"{indent}{parts[level]}: {{{body}}}", sections.get(section, "")))
                    break
                lines.extend(_commented(f"{indent}{parts[level]}:", sections.get(section, "")))
                opened.append(parts[level])
            else:
                lines.extend(_commented("  " * (len(parts) + 1) + f"{parts[-1]}: {yaml_value(value)}", note))

    tree([(s.name, s.default, s.note) for s in specs_of(spec)], SECTIONS)
    if spec.overrides:  # values over other files' defaults: documented there
        lines.extend(_block("    ", spec.overrides_note))
        opened.clear()
        tree([(k, v, "") for k, v in spec.overrides.items()], {})
    return "\n".join(lines) + "\n"


def specs_of(file: File) -> list[Spec]:
    """The table's parameters whose defaults ``file`` holds."""
    return [s for s in TABLE.values() if s.name.split(".")[0] in file.namespaces]


def main(argv: list[str] | None = None) -> int:
    """--write DIR: write every params file of the table into DIR; --check DIR: exit 1 naming each
    file there that differs from what the table makes."""
    parser = argparse.ArgumentParser(prog="python -m reentry_estimator.core.params", description=main.__doc__)
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument("--write", metavar="DIR", type=Path)
    action.add_argument("--check", metavar="DIR", type=Path)
    args = parser.parse_args(argv)
    folder = args.write or args.check
    if not folder.is_dir():
        parser.error(f"{folder}: not a directory")
    stale = []
    try:
        for name in FILES:
            path = folder / name
            text = render(name)
            if args.write:
                path.write_text(text, encoding="utf-8")
            elif not path.is_file():
                stale.append(f"{path} (missing)")
            elif path.read_text(encoding="utf-8") != text:
                stale.append(str(path))
    except OSError as error:
        parser.exit(2, f"{parser.prog}: error: {error}\n")
    if stale:
        print(
            "differs from the table (python -m reentry_estimator.core.params --write DIR): " + ", ".join(stale),
            file=sys.stderr,
        )
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
