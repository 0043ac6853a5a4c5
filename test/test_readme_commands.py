"""The Python commands the README prints run as printed in the set-up it gives (``make venv``:
a ``.venv``, nothing on PATH; issue 15): the interpreter is named by its path, not as ``python``,
which need not be on PATH, and each bench script answers ``--help`` so."""

import os
import re
import shlex
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# `... python SCRIPT ...` in backticks, or a line of a code block, with what precedes it on its line.
COMMAND = re.compile(r"(?:`|^\s*)((?:[A-Z_]+=\S+ )*)([^\s`]*python3?) (-m [^\s`]+|[^\s`]+\.py)", re.M)


def readme_commands():
    return [(m.group(1).split(), m.group(2), m.group(3)) for m in COMMAND.finditer((REPO / "README.md").read_text())]


def test_the_readme_names_its_python_commands():
    assert len(readme_commands()) >= 5, readme_commands()


@pytest.mark.parametrize("env, interpreter, target", readme_commands(), ids=lambda v: str(v))
def test_a_printed_python_command_names_an_interpreter_of_the_set_up(env, interpreter, target):
    assert "/" in interpreter, f"'{interpreter}' is looked up on PATH, which the set-up does not give"
    assert (REPO / interpreter).is_file(), interpreter
    if target.startswith("bench/"):
        # As printed, from the clone, with a PATH that holds no Python of the set-up.
        variables = dict(item.split("=", 1) for item in env)
        run_env = {"HOME": os.environ.get("HOME", "/"), "PATH": "/usr/bin:/bin", **variables}
        r = subprocess.run(
            [interpreter, *shlex.split(target), "--help"],
            cwd=REPO,
            env=run_env,
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, r.stdout + r.stderr
        assert r.stdout.startswith("usage:"), r.stdout
