"""SIGINT and SIGTERM to ``reentry-estimator`` at any moment (issue 15): one line
(``reentry-estimator: interrupted`` / ``terminated``, ``watch: ...`` for watch), exit 130 / 143,
no traceback from it or from a Dask worker, nothing left running (the workers and the embedded
LocalCluster shut down), and no partial output left in ``--out``.

Moments are recognised, never slept for: "start-up" is when Python reports (PYTHONPROFILEIMPORTTIME)
that ``reentry_estimator.fleet`` is imported, the first of the command's heavy imports, so the
rest are still to come; "writing" is when the output's temporary file (or folder) exists;
"working" is when the Dask workers are up (past their interpreters' start-up). A Ctrl-C is sent
to the process group, as a terminal sends it; a SIGTERM to the command alone, as ``kill`` does.
"""

import os
import re
import signal
import subprocess
import sys
import time

import pytest
from test_edges import Process, alive, assert_ended_by
from test_processes import ros_env  # noqa: F401 - the fixture

from reentry_estimator import cli
from reentry_estimator.executables import find_executable

pytestmark = pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning")
SIGS = pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
CLI = "reentry-estimator"


def descendants(pid):
    """Pids of every process below ``pid``."""
    parents = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as handle:
                    parents[int(entry)] = int(handle.read().rpartition(")")[2].split()[1])
            except OSError:
                pass
    found, frontier = set(), {pid}
    while frontier:
        frontier = {c for c, p in parents.items() if p in frontier} - found
        found |= frontier
    return found


def workers_up(pid):
    """Dask's worker processes (multiprocessing spawns) run below ``pid``, each past its
    interpreter's start-up (it has threads: Python starts with one). A Ctrl-C to the group while
    a worker's interpreter is still starting (importing site) gets a 'Fatal Python error' from
    that worker: not covered. Where setproctitle is installed (mutmut brings it), distributed
    renames a worker 'dask worker [...]' once it runs."""
    workers = []
    for child in descendants(pid):
        try:
            with open(f"/proc/{child}/cmdline", "rb") as handle:
                cmdline = handle.read()
                if b"multiprocessing.spawn" in cmdline or cmdline.startswith(b"dask worker"):
                    workers.append(len(os.listdir(f"/proc/{child}/task")))
        except OSError:
            pass
    return bool(workers) and min(workers) > 1


def send(p, sig):
    """SIGINT to the group (a terminal's Ctrl-C), SIGTERM to the command (kill)."""
    if sig == signal.SIGINT:
        os.killpg(p.pid, sig)
    else:
        p.popen.send_signal(sig)


def ended_with_nothing_left(p, sig, name, seen):
    try:
        code = p.finish(timeout=90.0)
        deadline = time.monotonic() + 20.0
        while any(alive(c) for c in seen) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [c for c in seen if alive(c)], f"left running:\n{p.stderr}"
        assert_ended_by(code, p.stderr, name, sig)
    finally:
        for c in seen | descendants(p.pid):
            if alive(c):
                os.kill(c, signal.SIGKILL)
        if p.popen.poll() is None:
            p.popen.kill()


def hidden_partials(folder):
    return [f.name for f in folder.iterdir() if ".partial" in f.name] if folder.exists() else []


@pytest.fixture(scope="module")
def long_bag(tmp_path_factory):
    """A 200 s flight: its estimate takes long enough to be caught writing."""
    folder = tmp_path_factory.mktemp("long")
    case = folder / "long.yaml"
    case.write_text("/**:\n  ros__parameters:\n    sampling:\n      duration: 200.0\n")
    assert cli.main(["simulate", "--params-file", str(case), "--out", str(folder / "bag")]) == 0
    return folder / "bag"


@SIGS
@pytest.mark.parametrize("command", ["watch", "estimate"])
def test_a_signal_during_start_up(command, sig, ros_env, long_bag, tmp_path):
    args = ["watch"] if command == "watch" else ["estimate", str(long_bag), "--out", str(tmp_path / "out")]
    p = Process([find_executable(CLI), *args], dict(ros_env, PYTHONPROFILEIMPORTTIME="1"), start_new_session=True)
    p.wait_until(
        lambda: re.search(r"\| +reentry_estimator\.fleet$", p.stderr, re.M), "the imports to be under way", timeout=60.0
    )
    send(p, sig)
    ended_with_nothing_left(p, sig, "watch" if command == "watch" else CLI, descendants(p.pid))
    assert not p.out or command == "watch", p.out
    assert not (tmp_path / "out").exists()


@SIGS
def test_a_signal_while_estimate_writes_removes_its_partial_file(sig, ros_env, long_bag, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "estimates.csv").write_text("an earlier run's\n")
    p = Process([find_executable(CLI), "estimate", str(long_bag), "--out", str(out)], ros_env, start_new_session=True)
    p.wait_until(lambda: hidden_partials(out), "the estimates to be written", timeout=60.0)
    send(p, sig)
    ended_with_nothing_left(p, sig, CLI, descendants(p.pid))
    assert sorted(f.name for f in out.iterdir()) == ["estimates.csv"]
    assert (out / "estimates.csv").read_text() == "an earlier run's\n"


@SIGS
def test_a_signal_while_simulate_writes_leaves_no_bag(sig, ros_env, tmp_path):
    case = tmp_path / "long.yaml"
    case.write_text("/**:\n  ros__parameters:\n    sampling:\n      duration: 200.0\n")
    p = Process(
        [find_executable(CLI), "simulate", "--params-file", str(case), "--out", str(tmp_path / "bag")],
        ros_env,
        start_new_session=True,
    )
    p.wait_until(lambda: hidden_partials(tmp_path), "the bag to be written", timeout=90.0)
    send(p, sig)
    ended_with_nothing_left(p, sig, CLI, descendants(p.pid))
    assert sorted(f.name for f in tmp_path.iterdir()) == ["long.yaml"]


@SIGS
def test_a_signal_during_montecarlo_stops_the_dask_workers(sig, ros_env, tmp_path):
    out = tmp_path / "mc"
    p = Process(
        [find_executable(CLI), "montecarlo", "--runs", "1000", "--out", str(out)], ros_env, start_new_session=True
    )
    seen = set()

    def working():
        seen.update(descendants(p.pid))
        return workers_up(p.pid)

    p.wait_until(working, "the Dask workers to be up", timeout=90.0)
    seen.update(descendants(p.pid))
    send(p, sig)
    ended_with_nothing_left(p, sig, CLI, seen)
    assert not out.exists()


@SIGS
def test_a_signal_during_a_long_batch_leaves_no_summary(sig, ros_env, tmp_path):
    bag = tmp_path / "flight"
    assert cli.main(["simulate", "--out", str(bag)]) == 0
    out = tmp_path / "batch"
    p = Process([find_executable(CLI), "batch", *[str(bag)] * 2000, "--out", str(out)], ros_env, start_new_session=True)
    seen = set()

    def writing():
        seen.update(descendants(p.pid))
        return workers_up(p.pid) and hidden_partials(out)

    p.wait_until(writing, "the summary to be written", timeout=90.0)
    seen.update(descendants(p.pid))
    send(p, sig)
    ended_with_nothing_left(p, sig, CLI, seen)
    assert hidden_partials(out) == [] and not (out / "summary.csv").exists()


def test_a_signal_raised_where_python_ignores_exceptions_is_raised_again(monkeypatch):
    """Interrupted raised in a ``__del__`` or a gc callback (seen in distributed's GC diagnosis,
    the batch then running to its end) is not lost: it comes again, from the code that runs next."""
    import sys

    from reentry_estimator import executables

    handlers = {s: signal.getsignal(s) for s in (*executables.SIGNALS, signal.SIGALRM)}
    monkeypatch.setattr(sys, "unraisablehook", sys.unraisablehook)
    monkeypatch.setattr(executables, "_hold_after_first", False)
    monkeypatch.setattr(executables, "_deferring", 0)
    monkeypatch.setattr(executables, "received", [])

    class Dies:
        def __del__(self):
            signal.raise_signal(signal.SIGINT)  # the handler raises here, where it is ignored

    try:
        executables.handle_signals(hold_after_first=True)
        with pytest.raises(executables.Interrupted) as caught:
            Dies()
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:
                time.sleep(0.001)
        assert caught.value.signum == signal.SIGINT
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        for s, h in handlers.items():
            signal.signal(s, h)


UNWINDING = """
import sys
sys.argv = ["reentry-estimator"]  # as the command: signals end it with one line
from reentry_estimator import cli
from reentry_estimator.executables import Interrupted

def command(args):
    try:
        raise Interrupted(2) if {interrupted} else ValueError("a bad value")
    except (Interrupted, ValueError):
        raise RuntimeError("cannot release un-acquired lock")

cli._command = command
sys.exit(cli.main(["paper", "--out", "unused"]))
"""


@pytest.mark.parametrize("interrupted", [True, False])
def test_the_command_ends_interrupted_when_an_error_comes_of_the_interruption(ros_env, interrupted):
    """main() wires interrupted_by in: an error raised while our Interrupted unwinds ends the
    command as interrupted (130, one line); the same error of anything else keeps its traceback."""
    run = subprocess.run(
        [sys.executable, "-c", UNWINDING.format(interrupted=interrupted)],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    if interrupted:
        assert (run.returncode, run.stderr) == (130, "reentry-estimator: interrupted\n")
    else:
        assert run.returncode == 1 and "Traceback" in run.stderr and "un-acquired lock" in run.stderr


FINALIZED = """
import signal
import subprocess
import sys
from reentry_estimator import executables

executables.handle_signals()
executables.received.append(signal.SIGTERM)  # a signal has come: the process is on its way out

class HalfBuilt:
    def __del__(self):
        raise AttributeError("'Task' object has no attribute '_exception'")

HalfBuilt()
"""


def test_a_finalizer_failing_after_a_signal_is_one_line():
    """An object the signal cut mid-construction (rclpy's Task) fails in its finalizer on the way
    out: one line naming it, not Python's 'Exception ignored' traceback."""
    run = subprocess.run([sys.executable, "-c", FINALIZED], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0
    assert run.stderr == "ignored after SIGTERM: AttributeError: 'Task' object has no attribute '_exception'\n"


def test_an_error_raised_while_the_interruption_unwinds_is_the_interruption():
    """A signal raised inside a library's wait can leave its lock half-released, so the library
    raises its own error on the way out (distributed's `cannot release un-acquired lock`): the
    command must end as interrupted, not with that traceback."""
    from reentry_estimator.executables import Interrupted, interrupted_by

    def unwinding():
        try:
            raise Interrupted(signal.SIGINT)
        except Interrupted:
            raise RuntimeError("cannot release un-acquired lock") from None

    with pytest.raises(RuntimeError) as caught:
        unwinding()
    assert caught.value.__cause__ is None and interrupted_by(caught.value).signum == signal.SIGINT
    assert interrupted_by(ValueError("a bad value")) is None
