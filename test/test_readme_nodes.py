"""The README's two node commands, run exactly as printed, in either order, 3 s apart.

Whichever starts first, the whole flight comes through: the simulator waits for its
subscribers by default (simulator.wait_for_subscribers, then start_delay for the readers' side),
so every sample is used and the estimates equal `estimate` on the same flight recorded as a bag.
"""

import re
import shlex
import signal
import subprocess
import time
from pathlib import Path

import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_fixtures import Graph, Recorder, estimate_topics, published_estimates

from reentry_estimator import cli
from reentry_estimator.core.assembler import read_assembler
from reentry_estimator.core.case import read_estimator
from reentry_estimator.core.params import load_params
from reentry_estimator.executables import find_executable
from reentry_estimator.offline import estimate_bag

HISTORY = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

REPO = Path(__file__).resolve().parents[1]


def readme_commands():
    """{'simulator': argv, 'estimator': argv} from the README's 'Running the nodes' block."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    block = text.split("## Running the nodes", 1)[1].split("```sh", 1)[1].split("```", 1)[0]
    commands = {}
    for command in re.sub(r"\\\n\s*", " ", block).strip().splitlines():
        words = shlex.split(command)
        assert words[:3] == ["ros2", "run", "reentry_estimator"], command
        commands[words[3]] = [find_executable(words[3])] + words[4:]
    assert set(commands) == {"simulator", "estimator"}
    return commands


@pytest.fixture(scope="module")
def offline_flight(tmp_path_factory):
    bag = tmp_path_factory.mktemp("readme") / "flight"
    assert cli.main(["simulate", "--out", str(bag)]) == 0
    params = load_params(REPO / "config" / "table1.yaml", REPO / "config" / "estimator.yaml")
    return estimate_bag(bag, read_estimator(params), read_assembler(params), keep=True).runs[0]


@pytest.mark.parametrize("first", ["simulator", "estimator"])
def test_the_readme_commands_in_either_order_give_the_whole_flight(first, offline_flight):
    commands = readme_commands()
    second = "estimator" if first == "simulator" else "simulator"
    g = Graph()
    procs = []
    try:
        env = dict(__import__("os").environ, ROS_DOMAIN_ID=str(g.domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        rec = g.node(Recorder, estimate_topics("/"), qos=HISTORY)  # however late it matches, it hears all
        for name in (first, second):
            procs.append(
                subprocess.Popen(
                    commands[name],
                    cwd=REPO,
                    env=env,
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT,
                    text=True,
                )
            )
            if name == first:
                time.sleep(3.0)  # as the README user would
        n = len(offline_flight.estimates)
        g.spin_until(
            lambda: all(rec.count(t) >= n for t in rec.msgs),
            30.0,
            lambda: f"{n} estimates on every topic (have {[rec.count(t) for t in rec.msgs]})",
        )
        sim = procs[[first, second].index("simulator")]
        assert sim.wait(timeout=30) == 0
        published = published_estimates(rec, "/")
        assert len(published) == n
        assert [(p[0], p[1][:2], p[2][:2]) for p in published] == [
            (e.stamp, e.coefficients, e.coefficient_sigmas) for e in offline_flight.estimates
        ]
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        outputs = [p.communicate(timeout=30)[0] for p in procs]
        g.close()
    assert all("Traceback" not in out for out in outputs), outputs


def readme_topics(source):
    """{name: type} of the README's topic table rows published by ``source`` (its 'from' column)."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    table = text.split("| topic | type | from | content", 1)[1].split("\n\n", 1)[0]
    rows = [line.split("|")[1:4] for line in table.splitlines() if line.startswith("| `")]
    return {name.strip().strip("`"): kind.split()[0] for name, kind, src in rows if src.strip() == source}


def test_the_readme_table_lists_what_the_estimator_publishes():
    """Every topic the estimator node publishes is in the README's table with its type, and
    every estimator topic of the table is published (the service aside)."""
    from ros_fixtures import estimator_node

    g = Graph()
    try:
        est = estimator_node(g)
        published = {
            name: kinds
            for name, kinds in est.get_publisher_names_and_types_by_node(est.get_name(), "/")
            if name not in ("/rosout", "/parameter_events")
        }
        table = {("/" + n).replace("//", "/"): t for n, t in readme_topics("estimator").items() if n != "~/reset"}
        assert {n: [t.replace("/", "/msg/")] for n, t in table.items()} == published
        assert {"/estimate/ratios", "/estimate/ratio_sigmas"} <= set(published)
    finally:
        g.close()
