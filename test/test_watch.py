"""`reentry-estimator watch` reads right (issue 15): the lines in the order the estimator published
them, whichever of its topics the executor serves first; each estimate with the health published
before it, a health change as a line of its own at the estimate it came with; no 'waiting' once
estimates come; the final estimate when the data end (the inputs' STALE), whatever --period says;
and the same for a watch that joins after the flight."""

import os
import subprocess

import pytest
from ros_fixtures import (  # noqa: F401 - the fixtures
    Feeder,
    estimator_cfg,
    estimator_node,
    feed_topics,
    flight_messages,
    graph,
    make_graph,
    offline,
    samples_from_messages,
)

from reentry_estimator.nodes.watch import HEADER, Watch

PERIOD = 0.3  # s: 0.02, 0.32, ... 1.82 are due, the final 2.000 is not


@pytest.fixture(scope="module")
def flight():
    """The flight's messages and the core's estimates of them, by their time as the watch prints it."""
    msgs = flight_messages()
    ref, _ = offline(estimator_cfg(), samples_from_messages(msgs))
    return msgs, {f"{e.t:.3f}": e for e, _ in ref}


def estimator(graph):
    # A status every tick (diagnostics.period 1 ms): many of them among the estimates.
    return estimator_node(
        graph,
        namespace="ratio",
        estimator_node__diagnostics__period=0.001,
        estimator_node__diagnostics__stale_timeout=0.3,
    )


def fly(graph, est, msgs, paced=False):
    """The flight to the estimator at once (a burst: many estimates a tick, one status after them),
    or ``paced``: each sample once the estimator has estimated the one before (a status for each)."""
    feed = graph.node(Feeder)
    graph.wait_matched([feed.pubs[t] for t in feed_topics("ratio")])
    for k, m in enumerate(msgs):
        feed.publish_sample(m)
        if paced and k:
            graph.spin_until(lambda: est.estimate is not None and est.estimate.k == k, 10.0, f"estimate {k}")


def check(lines, by_time):
    """The properties of a watch's lines over the whole flight, ending with its STALE line."""
    text = "\n".join(lines)
    assert lines[0] == HEADER, text
    rows = [line.split(None, 9) for line in lines[1:]]
    timed = [r for r in rows if r[0] != "-"]
    times = [float(r[0]) for r in timed]
    assert times == sorted(times), text  # stamp order
    assert times[0] == 0.02 and times[-1] == 2.0, text
    assert not any(
        "waiting for samples" in line
        for line in lines[lines.index(next(line for line in lines[1:] if not line.startswith("       -"))) :]
    ), text
    stale = [i for i, r in enumerate(rows) if r[8] == "STALE"]
    assert len(stale) == 1 and rows[stale[0] - 1][0] == "2.000" and len(rows[stale[0] - 1]) == 9, text
    level = "-"  # the health published before each estimate
    for r in timed:
        e = by_time[r[0]]
        cx, cl, cma = (e.names.index(n) for n in ("cx", "cl", "cm_alpha"))
        assert r[1:7] == [
            f"{e.ratios[cx]:.4g}",
            f"{e.ratios[cl]:.4g}",
            f"{e.ratios[cma]:.6g}",
            f"{e.ratio_sigmas[cma]:.2g}",
            f"{e.values[cma]:.6g}",
            f"{e.sigmas[cma]:.2g}",
        ], (r, text)
        if len(r) == 9:
            assert r[8] == level, (r, text)
        else:
            level = r[8]
    shown = [r[0] for r in timed if len(r) == 9]
    assert shown[:7] == ["0.020", "0.320", "0.620", "0.920", "1.220", "1.520", "1.820"] and shown[-1] == "2.000", text
    assert any(r[8] == "OK" and r[9].startswith("converged: cm_alpha") for r in timed), text


@pytest.mark.parametrize("paced", [False, True], ids=["burst", "paced"])
def test_watch_started_before_the_flight_prints_in_stamp_order_with_each_estimates_health(graph, flight, paced):
    msgs, by_time = flight
    est = estimator(graph)
    lines = []
    graph.node(Watch, namespace="ratio", period=PERIOD, emit=lines.append)
    graph.spin_until(lambda: est.pub_ratio_sigmas.get_subscription_count() > 0, 10.0, "the watch")
    fly(graph, est, msgs, paced)
    graph.spin_until(lambda: any(" STALE " in line for line in lines), 30.0, "the watch to see the data end")
    check(lines, by_time)


def test_watch_joining_after_the_flight_prints_its_history_in_order_then_the_end(graph, flight):
    msgs, by_time = flight
    est = estimator(graph)
    fly(graph, est, msgs)
    graph.spin_until(
        lambda: est.inputs_stale(est.steady_ns()) and est.estimate is not None and est.estimate.k == 100,
        30.0,
        "the estimator to see the data end",
    )
    lines = []
    graph.node(Watch, namespace="ratio", period=PERIOD, emit=lines.append)
    graph.spin_until(lambda: any(" STALE " in line for line in lines), 30.0, "the watch to see the data end")
    check(lines, by_time)


def test_the_command_shows_estimates_no_status_follows(graph):
    """`reentry-estimator watch` itself: estimates held for a status that does not come (no
    /diagnostics heard) are shown, in order, once none has come for QUIET_FLUSH s."""
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from reentry_estimator.executables import find_executable
    from reentry_estimator.messages import convert
    from reentry_estimator.nodes.watch import TOPICS

    source = graph.node(Node, "estimates_only", namespace="w")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pubs = [source.create_publisher(convert.Vector3Stamped, t, qos) for t in TOPICS.values()]
    for k in (1, 2, 3):  # kept for the watch, which joins late (transient local)
        for p in pubs:
            p.publish(convert.vector_message(k * 20_000_000, "base_link_frd", 0.1 * k, 0.2 * k, 0.3 * k))
    env = dict(os.environ, ROS_DOMAIN_ID=str(graph.domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    run = subprocess.run(
        [
            find_executable("reentry-estimator"),
            "watch",
            "--namespace",
            "w",
            "--period",
            "0",
            "--count",
            "3",
            "--timeout",
            "30",
        ],
        env=env,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    lines = run.stdout.splitlines()
    assert lines[0] == HEADER and [line.split()[0] for line in lines[1:]] == ["0.020", "0.040", "0.060"], run.stdout
