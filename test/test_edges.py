"""The edges of the executables: ``--help``, a params file that cannot be read, SIGINT and SIGTERM
at any moment, and the player's remap exactly as the README prints it.

Each run is the installed executable (found as ``ros2 run`` finds it) in its own ROS domain
(test_processes' ``ros_env``), stdin closed, with a timeout: a hang fails rather than blocks.
Moments are recognised, not slept for: "start-up" is once the process has its DDS threads (rcl is
up, the node is being built) and, for the simulator, before it logs 'flying' (its constructor
computes the flight; a fine truth step makes that last); "right after launch" is while the
node's module is being imported (numpy mapped into the process, rclpy and scipy still to come);
"running" is after the node's own log line. The expected ending is one line,
``NAME: interrupted`` (SIGINT) or ``NAME: terminated``
(SIGTERM), and 130 or 143, the shell's 128 + signal number.
"""

import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from ros_fixtures import Graph, Recorder, convert
from test_processes import ros_env  # noqa: F401 - the fixture

from reentry_estimator.bag.reader import BagReader
from reentry_estimator.bag.writer import BagWriter
from reentry_estimator.executables import find_executable

# The bag writer's message definitions come through lark, which imports the deprecated sre_parse.
pytestmark = pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning")

REPO = Path(__file__).resolve().parents[1]
ENDING = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated"}
SIGS = pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
SLOW_START = ["-p", "sampling.truth_step:=0.0001"]  # the simulator's constructor takes seconds
# What says a node is running (spinning) rather than starting: its last constructor log line.
RUNNING = {"simulator": "flying", "estimator": "model, inputs:"}


def run(args, env, timeout=30, **kwargs):
    return subprocess.run(
        args, env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout, **kwargs
    )


class Process:
    """A child with its stderr collected by a thread, so that tests can wait for what it says."""

    def __init__(self, args, env, **kwargs):
        self.popen = subprocess.Popen(
            args, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs
        )
        self.pid = self.popen.pid
        self.err, self.out = [], []
        self.threads = [
            threading.Thread(target=self._read, args=(s, b), daemon=True)
            for s, b in ((self.popen.stderr, self.err), (self.popen.stdout, self.out))
        ]
        for t in self.threads:
            t.start()

    @staticmethod
    def _read(stream, into):
        for line in stream:
            into.append(line)

    @property
    def stderr(self):
        return "".join(self.err)

    def wait_until(self, condition, what, timeout=30.0):
        deadline = time.monotonic() + timeout
        while not condition():
            if self.popen.poll() is not None:
                raise AssertionError(f"exited with {self.popen.returncode} waiting for {what}:\n{self.stderr}")
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}:\n{self.stderr}")
            time.sleep(0.005)

    def said(self, text):
        return text in self.stderr

    def finish(self, timeout=30.0):
        try:
            code = self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait()
            raise AssertionError(f"still running {timeout} s after the signal:\n{self.stderr}") from None
        for t in self.threads:
            t.join(5.0)
        return code


def dds_up(pid):
    """The process has Fast DDS threads: rcl is initialised (so past every import)."""
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return False
    for task in tasks:
        try:
            with open(f"/proc/{pid}/task/{task}/comm") as handle:
                if handle.read().startswith("dds."):
                    return True
        except OSError:
            pass
    return False


def importing(pid):
    """The process is importing the node's module: numpy's extension is mapped into it, which the
    package's modules import and neither the interpreter nor executables.launch does; the rest
    (rclpy, scipy) still takes most of a second."""
    try:
        with open(f"/proc/{pid}/maps") as handle:
            return "_multiarray_umath" in handle.read()
    except OSError:
        return False


def children(pid):
    """Pids of the nodes ``pid`` started: its children given ``--ros-args`` (not the subshells of
    the sh wrapper that runs the executable)."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as handle:
                    stat = handle.read()
                with open(f"/proc/{entry}/cmdline", "rb") as handle:
                    args = handle.read().split(b"\0")
            except OSError:
                continue
            if int(stat.rpartition(")")[2].split()[1]) == pid and b"--ros-args" in args:
                found.append(int(entry))
    return found


def alive(pid):
    """Running (not gone, not a zombie waiting to be reaped)."""
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().rpartition(")")[2].split()[0] != "Z"
    except OSError:
        return False


def assert_ended_by(code, stderr, name, sig):
    assert "Traceback" not in stderr, stderr
    assert code == 128 + sig, f"exit {code}:\n{stderr}"
    assert stderr.splitlines()[-1] == f"{name}: {ENDING[sig]}", stderr
    assert stderr.count(f"{name}: {ENDING[sig]}") == 1, stderr


# ----------------------------------------------------------------------------- --help


@pytest.mark.parametrize(
    "name, flag",
    [("simulator", "--help"), ("simulator", "-h"), ("estimator", "--help"), ("player", "--help"), ("flight", "--help")],
)
def test_help_prints_usage_and_starts_nothing(name, flag, ros_env):
    start = time.monotonic()
    r = run([find_executable(name), flag], ros_env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith(f"usage: {name}"), r.stdout
    assert r.stderr == "", r.stderr  # no node: no log line, no 'flying'
    assert time.monotonic() - start < 20.0
    if name in ("simulator", "estimator"):
        assert "--ros-args --params-file F -p name:=value" in r.stdout, r.stdout
        files = re.findall(r"^  (/\S+\.yaml)$", r.stdout, re.M)
        assert [Path(f).name for f in files] == ["table1.yaml", f"{name}.yaml"], r.stdout
        assert all(Path(f).is_file() for f in files), files


# ----------------------------------------------------------------------------- params files


@pytest.mark.parametrize("name", ["simulator", "estimator", "player", "flight"])
def test_a_missing_params_file_is_one_line_and_exit_2(name, ros_env, tmp_path):
    missing = tmp_path / "nonexistent.yaml"
    args = ["--params-file", str(missing)] if name == "flight" else ["--ros-args", "--params-file", str(missing)]
    r = run([find_executable(name), *args], ros_env)
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.splitlines() == [f"{name}: error: params file {missing}: No such file or directory"], r.stderr


def test_an_unreadable_params_file_is_one_line_and_exit_2(ros_env, tmp_path):
    r = run([find_executable("estimator"), "--ros-args", "--params-file", str(tmp_path)], ros_env)
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.splitlines() == [f"estimator: error: params file {tmp_path}: Is a directory"], r.stderr


# ----------------------------------------------------------------------------- signals


@SIGS
@pytest.mark.parametrize("name", ["simulator", "estimator"])
def test_a_signal_during_start_up(name, sig, ros_env):
    p = Process([find_executable(name), "--ros-args", *(SLOW_START if name == "simulator" else [])], ros_env)
    p.wait_until(lambda: dds_up(p.pid), "rcl to be up")
    p.popen.send_signal(sig)
    code = p.finish()
    if name == "simulator":
        assert not p.said("flying"), "the signal came after the start-up:\n" + p.stderr
    assert_ended_by(code, p.stderr, name, sig)


@SIGS
@pytest.mark.parametrize("name", ["simulator", "estimator"])
def test_a_signal_while_running(name, sig, ros_env):
    extra = ["-p", "simulator.loop:=true"] if name == "simulator" else []
    p = Process([find_executable(name), "--ros-args", *extra], ros_env)
    p.wait_until(lambda: p.said(RUNNING[name]), "the node to run")
    p.popen.send_signal(sig)
    assert_ended_by(p.finish(), p.stderr, name, sig)


@SIGS
@pytest.mark.parametrize("name", ["simulator", "flight"])
def test_a_signal_right_after_launch_through_executables_launch(name, sig, ros_env):
    """``executables.launch`` handles the signals before the node's module (scipy: most of a second)."""
    code = f"import sys; from reentry_estimator.executables import launch; sys.exit(launch({name!r}))"
    p = Process([sys.executable, "-c", code], ros_env)
    p.wait_until(lambda: importing(p.pid), "the node's imports")
    p.popen.send_signal(sig)
    assert_ended_by(p.finish(), p.stderr, name, sig)
    assert not p.said("flying")


def test_a_signal_right_after_launch_of_the_installed_executable(ros_env):
    p = Process([find_executable("simulator")], ros_env)
    p.wait_until(lambda: importing(p.pid), "the node's imports")
    p.popen.send_signal(signal.SIGINT)
    assert_ended_by(p.finish(), p.stderr, "simulator", signal.SIGINT)
    assert not p.said("flying")


@SIGS
@pytest.mark.parametrize("moment", ["start-up", "running"])
def test_a_signal_to_flight_stops_its_children(moment, sig, ros_env):
    p = Process([find_executable("flight"), "--rate-factor", "1", "--timeout", "60"], ros_env)
    seen = set()

    def started():
        seen.update(children(p.pid))
        return bool(seen) if moment == "start-up" else p.said("flying")

    try:
        p.wait_until(started, "a child" if moment == "start-up" else "the simulator to fly", timeout=45.0)
        seen.update(children(p.pid))
        p.popen.send_signal(sig)  # to flight alone, as its own children are in their own sessions
        code = p.finish()
        deadline = time.monotonic() + 10.0
        while any(alive(c) for c in seen) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [c for c in seen if alive(c)], f"children left running:\n{p.stderr}"
        assert_ended_by(code, p.stderr, "flight", sig)
    finally:
        for c in seen:
            if alive(c):
                os.kill(c, signal.SIGKILL)
        if p.popen.poll() is None:
            p.popen.kill()


@SIGS
def test_a_signal_to_watch(sig, ros_env):
    p = Process([find_executable("reentry-estimator"), "watch"], ros_env)
    p.wait_until(lambda: dds_up(p.pid) and p.out, "the watch to print its header")
    p.popen.send_signal(sig)
    assert_ended_by(p.finish(), p.stderr, "watch", sig)


def test_a_signal_while_an_executor_is_built_waits_until_it_is_whole(monkeypatch):
    """rclpy's Executor cut in its __init__ raises from its __del__ (a traceback on stderr, seen
    once in CI on a SIGINT right after the simulator's 'flying'); the signal is raised after."""
    from reentry_estimator import executables
    from reentry_estimator.nodes import run as node_run

    class Executor:
        def __init__(self):
            signal.raise_signal(signal.SIGINT)
            self.whole = True

    monkeypatch.setattr(node_run, "SingleThreadedExecutor", Executor)
    handlers = {s: signal.getsignal(s) for s in executables.SIGNALS}
    graph = []
    try:
        executables.handle_signals()
        with pytest.raises(executables.Interrupted):
            node_run.new_executor(graph)
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
        executables.received.clear()
    assert len(graph) == 1 and graph[0].whole


# ----------------------------------------------------------------------------- the README's player remap


def readme_player_line():
    lines = [
        line.strip()
        for line in (REPO / "README.md").read_text().splitlines()
        if line.strip().startswith("ros2 run reentry_estimator player") and "--remap" in line
    ]
    assert len(lines) == 1, lines
    return lines[0]


def test_the_readme_player_remap_works_as_printed(tmp_path, ros_env):
    words = shlex.split(readme_player_line())
    assert words[:4] == ["ros2", "run", "reentry_estimator", "player"], words
    args = words[4:]
    bag = args[0]
    remap = dict(item.split(":=") for item in args[args.index("--remap") + 1 : args.index("--topics")])
    played = args[args.index("--topics") + 1 :]
    # The README's flight: a simulated one, its /imu recorded as the bag topic the README remaps.
    simulated = tmp_path / "simulated"
    r = run([find_executable("reentry-estimator"), "simulate", "--out", str(simulated)], ros_env)
    assert r.returncode == 0, r.stdout + r.stderr
    source = {"/imu": next(iter(remap))}
    with BagReader(simulated) as reader, BagWriter(tmp_path / bag) as writer:
        for name, info in reader.topics.items():
            writer.add_topic(source.get(name, name), info.type)
        for m in reader.messages():
            # Twice the recorded spacing (4 s at the README's pace): playback outlasts discovery.
            writer.write(source.get(m.topic, m.topic), m.data, m.log_time * 2)
    graph = Graph()
    try:
        listened = {
            **dict.fromkeys((*remap, *remap.values()), convert.Imu),
            "/velocity": convert.TwistWithCovarianceStamped,
        }
        env = dict(ros_env, ROS_DOMAIN_ID=str(graph.domain_id))
        rec = graph.node(Recorder, listened)
        p = Process([find_executable("player"), *args], env, cwd=tmp_path)
        graph.spin_until(lambda: p.popen.poll() is not None, 60.0, "the player to finish")
        code = p.finish()
        graph.spin_for(0.2)
    finally:
        graph.close()
    assert code == 0, p.stderr
    assert "deprecated" not in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert f"playing {bag}: {len(played)} of" in p.stderr, p.stderr
    for src, dst in remap.items():
        assert rec.count(dst) > 0 and rec.count(src) == 0, {t: rec.count(t) for t in listened}
    assert rec.count("/velocity") > 0, {t: rec.count(t) for t in listened}


# ----------------------------------------------------------------------------- the README's player and estimator


@pytest.mark.parametrize("first", ["player", "estimator"])
def test_the_readme_player_and_estimator_started_together_give_the_whole_flight(first, tmp_path, ros_env):
    """``player myflight --rate 10`` as the README prints it and the README's estimator, either
    started first (the player waits, saying for what; the estimator is up): every estimate of the
    flight, as offline."""
    from ros_fixtures import estimate_topics, published_estimates
    from test_readme_nodes import HISTORY, readme_commands

    from reentry_estimator import cli
    from reentry_estimator.core.assembler import read_assembler
    from reentry_estimator.core.case import read_estimator
    from reentry_estimator.core.params import load_params
    from reentry_estimator.offline import estimate_bag

    line = next(
        x.strip()
        for x in (REPO / "README.md").read_text().splitlines()
        if x.strip().startswith("ros2 run reentry_estimator player myflight")
    )
    words = shlex.split(line.split("#", 1)[0])
    assert words[:5] == ["ros2", "run", "reentry_estimator", "player", "myflight"], words
    assert cli.main(["simulate", "--out", str(tmp_path / "myflight")]) == 0
    params = load_params(REPO / "config" / "table1.yaml", REPO / "config" / "estimator.yaml")
    offline = estimate_bag(tmp_path / "myflight", read_estimator(params), read_assembler(params), keep=True).runs[0]
    graph = Graph()
    procs = []
    try:
        env = dict(ros_env, ROS_DOMAIN_ID=str(graph.domain_id))
        rec = graph.node(Recorder, estimate_topics("/"), qos=HISTORY)
        for name in (first, "estimator" if first == "player" else "player"):
            if name == "player":
                player = Process([find_executable("player"), *words[4:]], env, cwd=tmp_path)
                procs.append(player)
                if first == "player":
                    player.wait_until(
                        lambda: player.said("waiting up to 60 s for a subscriber on /imu, /velocity"),
                        "the player to say what it waits for",
                    )
            else:
                estimator = Process(readme_commands()["estimator"], env, cwd=REPO)
                procs.append(estimator)
                if first == "estimator":
                    estimator.wait_until(lambda: estimator.said(RUNNING["estimator"]), "the estimator to run")
        graph.spin_until(lambda: player.popen.poll() is not None, 90.0, "the player to finish")
        n = len(offline.estimates)
        graph.spin_until(
            lambda: all(rec.count(t) >= n for t in rec.msgs),
            30.0,
            lambda: f"{n} estimates on every topic (have {[rec.count(t) for t in rec.msgs]})",
        )
        assert player.finish() == 0, player.stderr
        published = published_estimates(rec, "/")
        assert [(p[0], p[1][:2]) for p in published] == [(e.stamp, e.coefficients) for e in offline.estimates]
    finally:
        for p in procs:
            if p.popen.poll() is None:
                p.popen.send_signal(signal.SIGTERM)
            p.finish()
        graph.close()
    assert all("Traceback" not in p.stderr for p in procs), [p.stderr for p in procs]
