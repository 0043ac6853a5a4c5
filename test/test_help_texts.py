"""The ``--help`` of every command and executable reads as plain text in a terminal: no RST
markup from the docstrings it is made of, and every option says what it does (issue 15)."""

import re
import subprocess

import pytest
from test_processes import ros_env  # noqa: F401 - the fixture

from reentry_estimator.executables import find_executable

CLI = ["", "paper", "simulate", "estimate", "montecarlo", "batch", "watch"]


def helptext(args, env):
    r = subprocess.run(args + ["--help"], env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


@pytest.mark.parametrize("command", CLI, ids=lambda c: c or "reentry-estimator")
def test_the_cli_help_has_no_rst_markup(command, ros_env):
    text = helptext([find_executable("reentry-estimator"), *([command] if command else [])], ros_env)
    assert "``" not in text, text


@pytest.mark.parametrize("name", ["simulator", "estimator", "player", "flight"])
def test_the_executables_help_has_no_rst_markup(name, ros_env):
    text = helptext([find_executable(name)], ros_env)
    assert "``" not in text, text


def test_every_player_option_has_help(ros_env):
    text = helptext([find_executable("player")], ros_env)
    options = text.split("\noptions:\n", 1)[1].split("\n\n", 1)[0]
    # An option's entry: its flags, then its help after two spaces on the same line, or on the next.
    entries = re.split(r"\n(?=  -)", options.strip("\n"))
    bare = [e.split()[0] for e in entries if "\n" not in e.strip() and "  " not in e.strip()]
    assert not bare, options
    for flag in ("--loop", "--wait-for-subscribers"):
        assert any(e.strip().startswith(flag) for e in entries), options
