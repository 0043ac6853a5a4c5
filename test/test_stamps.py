"""One wrong stamp never costs a flight (issue 15): through a bag (the offline core) and the node.

One IMU or velocity message in the middle of the Table 1 flight (flight form) carries a stamp
1e6 s ahead or 1 s behind: it is far from its topic's stream (more than backward_jump, 0.5 s)
and the topic's next message does not continue it, so it is one outlier, dropped and counted
'stamp' (its sample, missing that input, 'incomplete'), with no reset. Every other sample is
estimated as the core estimates the same samples, so the final estimate is within a fifth of
its sigma of the clean flight's: one sample of a hundred holds about a hundredth of the
information, a shift of about 0.1 sigma. A sustained step back, the flight twice in one bag,
is still a new flight (two runs, each the clean one). The node says what it dropped, naming
the topic and the stamp, and at DEBUG what became of every input and sample.
"""

import copy
import functools
import re

import pytest
from rclpy.logging import LoggingSeverity
from ros_fixtures import (  # noqa: F401 - the fixtures
    Feeder,
    Recorder,
    convert,
    estimate_topics,
    estimator_cfg,
    estimator_node,
    expected_estimates,
    file_params,
    flight_messages,
    graph,
    make_graph,
    published_estimates,
    samples_from_messages,
)

from reentry_estimator.bag.writer import BagWriter
from reentry_estimator.core.assembler import read_assembler
from reentry_estimator.core.estimator import Estimator
from reentry_estimator.offline import estimate_bag

K = 50  # the spoilt sample, mid-flight
SHIFTS = {"1e6 s ahead": 1_000_000 * 10**9, "1 s old": -(10**9)}
TOPICS = ("imu", "velocity")  # the flight form's inputs
CASES = [(topic, shift) for topic in TOPICS for shift in SHIFTS]


@functools.cache
def clean():
    return flight_messages()


def spoilt(topic, shift):
    """The flight's messages with message K of ``topic`` stamped ``shift`` off."""
    msgs = copy.deepcopy(clean())
    header = msgs[K][topic].header
    header.stamp = convert.to_time(convert.from_time(header.stamp) + SHIFTS[shift])
    return msgs


def reference(skip=()):
    """The core's estimates of the clean samples but those in ``skip``."""
    est = Estimator(estimator_cfg())
    samples = [s for k, s in enumerate(samples_from_messages(clean())) if k not in skip]
    return [(e, [float(v) for v in e.P[:6, :6].reshape(-1)]) for e in est.run(samples) if e is not None]


def write_bag(path, passes):
    """A bag of message lists ``passes`` one after the other, log time going on across them."""
    with BagWriter(path) as bag:
        for topic in TOPICS:
            bag.add_topic("/" + topic, convert.type_name(type(clean()[0][topic])))
        log = 0
        for msgs in passes:
            for m in msgs:
                log += 20_000_000
                for topic in TOPICS:
                    bag.write("/" + topic, m[topic], log)
    return path


def offline(path):
    params = file_params("table1.yaml", "estimator.yaml")
    return estimate_bag(path, estimator_cfg(), read_assembler(params), keep=True)


@pytest.mark.parametrize("topic, shift", CASES)
def test_one_far_stamp_in_a_bag_is_one_outlier(tmp_path, topic, shift):
    result = offline(write_bag(tmp_path / "flight", [spoilt(topic, shift)]))
    (run,) = result.runs
    assert result.counts["stamp"] == 1 and result.counts["resets"] == 0 and result.counts["incomplete"] == 1
    assert result.counts["samples"] == len(clean()) - 1
    left = [e for e, _ in reference(skip=(K,))]
    assert run.estimates == left
    whole = reference()[-1][0]
    for a, b, s in zip(run.last.values, whole.values, whole.sigmas):
        assert abs(a - b) < 0.2 * s, (a, b, s)
    assert run.last.t == whole.t and run.tf is not None  # t counted from the flight's first sample


def test_the_flight_twice_in_a_bag_is_two_flights(tmp_path):
    result = offline(write_bag(tmp_path / "twice", [clean(), clean()]))
    assert [run.estimates for run in result.runs] == [[e for e, _ in reference()]] * 2
    assert result.counts["resets"] == 1 and result.counts["stamp"] == 0 and result.counts["incomplete"] == 0


def rig(g, **params):
    """A flight-form estimator, a recorder of its estimates and a feeder, matched."""
    est = estimator_node(g, "ratio", **params)
    rec = g.node(Recorder, {**estimate_topics("/"), "/diagnostics": convert.DiagnosticArray})
    feed = g.node(Feeder)
    g.spin_until(lambda: est.pub_state.get_subscription_count() > 0, 10.0, "the recorder")
    g.wait_matched([feed.pubs[t] for t in TOPICS])
    return est, rec, feed


def fly(g, est, rec, feed, msgs, estimates):
    for m in msgs:
        feed.publish_sample(m, skip=("lateral_acceleration", "altitude"))
    g.spin_until(
        lambda: rec.count("/estimate/state") >= estimates,
        30.0,
        lambda: f"{estimates} estimates (have {rec.count('/estimate/state')}, counts {est.assembler.counts})",
    )


@pytest.mark.parametrize("topic, shift", CASES)
def test_one_far_stamp_through_the_node_is_one_outlier(graph, capfd, topic, shift):
    est, rec, feed = rig(graph, estimator_node__diagnostics__period=0.001)  # every timer tick
    fly(graph, est, rec, feed, spoilt(topic, shift), len(clean()) - 2)

    def diagnostics():
        msgs = rec.msgs["/diagnostics"]
        return {kv.key: kv.value for kv in msgs[-1].status[0].values} if msgs else {}

    graph.spin_until(
        lambda: diagnostics().get("samples used") == str(len(clean()) - 1),
        10.0,
        lambda: f"/diagnostics of the whole flight (newest {diagnostics()})",
    )
    d = diagnostics()
    assert (d["dropped stamp"], d["resets"], d["dropped incomplete"], d["converged"]) == ("1", "0", "1", "True"), d
    ref = reference(skip=(K,))
    assert published_estimates(rec, "/") == expected_estimates(ref, ref[0][0].layout.cn_alpha)
    c = est.assembler.counts
    assert (c["stamp"], c["resets"], c["incomplete"], est.errors) == (1, 0, 1, 0), c
    stamp = convert.from_time(spoilt(topic, shift)[K][topic].header.stamp)
    err = capfd.readouterr().err
    assert f"dropped a message on '{topic}' stamped {stamp * 1e-9:.6f} s" in err, err
    assert "Traceback" not in err and "time went back" not in err and "filter reset" not in err


def test_debug_logs_say_what_became_of_every_input_and_sample(graph, capfd):
    """With the node's logger at DEBUG: every input's outcome, the held input and its verdict,
    every sample's use with its NIS and a rejected one with why. Without DEBUG, none of that."""
    msgs = spoilt("imu", "1 s old")
    bad = msgs[70]["velocity"].twist.twist.linear
    bad.x = 0.0  # u = 0: rejected as implausible
    est, rec, feed = rig(graph)
    est.get_logger().set_level(LoggingSeverity.DEBUG)
    fly(graph, est, rec, feed, msgs, len(clean()) - 3)
    graph.spin_until(lambda: est.assembler.counts["stamp"] == 1, 10.0, "the outlier's verdict")
    err = capfd.readouterr().err
    debug = [line for line in err.splitlines() if line.startswith("[DEBUG]") and "[est_ratio]" in line]
    stamp = convert.from_time(msgs[K]["imu"].header.stamp) * 1e-9
    assert sum(" input 'imu' stamp " in line for line in debug) == len(clean()), err
    assert sum(" input 'velocity' stamp " in line and line.endswith(": accepted") for line in debug) == len(clean()), (
        err
    )
    assert any(f"input 'imu' stamp {stamp:.6f} s: held (far from its topic's stream" in line for line in debug)
    assert any(f"dropped a message on 'imu' stamped {stamp:.6f} s, -0.98 s from its stream" in line for line in debug)
    used = [line for line in debug if re.search(r"sample \d+\.\d{6} s used: NIS [0-9.e+-]+ \(\d+ dof\)", line)]
    assert len(used) == len(clean()) - 3, err  # all but the first, the incomplete and the rejected
    s70 = convert.from_time(msgs[70]["imu"].header.stamp) * 1e-9
    assert any(f"sample {s70:.6f} s rejected: " in line and "u = 0.0 m/s, not > 0" in line for line in debug), err
    est.get_logger().set_level(LoggingSeverity.INFO)
    fly(graph, est, rec, feed, msgs[:5], len(clean()) - 3 + 4)  # time went back: a new flight
    assert "[DEBUG]" not in capfd.readouterr().err


def test_a_replay_paused_after_its_first_message_is_still_a_new_flight(graph, capfd):
    """The flight, then again, the second pass pausing after its first message until the node
    has given up waiting (inputs stale, two quiet timer ticks: a slow replay): that first
    message, held, is continued by the next when it comes, and the second pass is the first.
    The node says where time went back from, and to."""
    est, rec, feed = rig(graph)
    n = len(clean()) - 1
    fly(graph, est, rec, feed, clean(), n)
    fly(graph, est, rec, feed, clean()[:1], n)
    graph.spin_until(
        lambda: est.inputs_taken == 2 * (n + 2) and est._quiet_ticks >= 2,
        10.0,
        "the node to give up waiting after the second pass's first message",
    )
    assert est.assembler.held == 2
    fly(graph, est, rec, feed, clean()[1:], 2 * n)
    c = est.assembler.counts
    assert (c["resets"], c["stamp"], c["incomplete"]) == (1, 0, 0), c
    published = published_estimates(rec, "/")
    assert published[n:] == published[:n] == expected_estimates(reference(), reference()[0][0].layout.cn_alpha)
    assert (
        "time went back on 'imu' (stamp 0.020000 s, -1.98 s from the last sample at 2.000000 s): a new run"
        in capfd.readouterr().err
    )
