"""Bad inputs: the estimator keeps running, counts each one, and its estimate is unchanged by it.

A test publisher (not the simulator) feeds the estimator the Table 1 flight message by message,
so each test controls exactly what arrives and when; the estimator runs on the wall clock. The
clean reference is the offline core on the samples rebuilt from the same messages (test_nodes_graph
shows the node equals it on a clean flight). Each test checks the published estimate sequence,
the node's ``assembler.counts`` and the /diagnostics key values. The estimator runs the paper's
form of the ratio model here: its three input topics (IMU, velocity, lateral acceleration) are
the assembler's hardest case.
"""

import copy
import dataclasses
import functools
import math

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from ros_fixtures import (  # noqa: F401 - the fixtures
    RELIABLE,
    Feeder,
    Recorder,
    convert,
    estimate_topics,
    estimator_cfg,
    estimator_node,
    expected_estimates,
    feed_topics,
    flight_messages,
    graph,
    make_graph,
    offline,
    published_estimates,
    samples_from_messages,
)

from reentry_estimator.core.estimator import Estimator
from reentry_estimator.nodes.run import drain

COUNTERS = ("nonfinite", "old", "duplicate", "incomplete", "resets")
INPUT_NAMES = ("/imu", "/velocity", "/lateral_acceleration", "/altitude")
DIAG_KEYS = {
    "nonfinite": "dropped nonfinite",
    "old": "dropped old",
    "duplicate": "dropped duplicate",
    "incomplete": "dropped incomplete",
    "resets": "resets",
}


@functools.cache
def clean_messages():
    return flight_messages()


def messages():
    """A private copy of the clean flight's messages (tests may alter theirs)."""
    return copy.deepcopy(clean_messages())


@functools.cache
def clean_reference(model="ratio", skip=()):
    cfg = estimator_cfg(estimator__model=model, estimator__form="paper", estimator__substeps=1)
    samples = [s for k, s in enumerate(samples_from_messages(clean_messages())) if k not in skip]
    ref, est = offline(cfg, samples)
    return expected_estimates(ref, cfg.cn_alpha), est


class Rig:
    """Estimator + test publisher + recorder of its estimates and of /diagnostics, in one graph."""

    def __init__(self, g, model="ratio", **params):
        params.setdefault("estimator_node__diagnostics__period", 0.001)  # every timer tick
        params.setdefault("estimator__form", "paper")
        params.setdefault("estimator__substeps", 1)
        self.g, self.model = g, model
        self.est = estimator_node(g, model, **params)
        topics = estimate_topics("/")
        topics["/diagnostics"] = convert.DiagnosticArray
        topics["/estimate/converged"] = convert.Bool
        self.rec = g.node(Recorder, topics)
        self.feed = g.node(Feeder)
        outs = [
            self.est.pub_coefficients,
            self.est.pub_coefficient_sigmas,
            self.est.pub_state,
            self.est.pub_diagnostics,
        ]
        g.spin_until(lambda: all(p.get_subscription_count() > 0 for p in outs), 10.0, "the recorder")
        g.wait_matched([self.feed.pubs[t] for t in feed_topics(model, params["estimator__form"])])

    @property
    def counts(self):
        return self.est.assembler.counts

    def publish(self, msgs, skip=None):
        for k, m in msgs:
            self.feed.publish_sample(m, skip=(skip or {}).get(k, ()))

    def wait_samples(self, n, timeout=10.0):
        """Until the assembler has handed out n samples (so the last of them is 'processed')."""
        self.g.spin_until(
            lambda: self.counts["samples"] >= n,
            timeout,
            lambda: f"{n} samples handed to the filter (have {self.counts['samples']})",
        )

    def wait_estimates(self, n, timeout=30.0):
        self.g.spin_until(
            lambda: self.rec.count("/estimate/state") >= n,
            timeout,
            lambda: f"{n} published estimates (have {self.rec.count('/estimate/state')})",
        )

    def estimates(self):
        return published_estimates(self.rec, "/")

    def diagnostics_values(self, samples_used, timeout=5.0):
        """Key values of the newest /diagnostics message once it reports ``samples_used``."""

        def newest():
            msgs = self.rec.msgs["/diagnostics"]
            return {kv.key: kv.value for kv in msgs[-1].status[0].values} if msgs else {}

        self.g.spin_until(
            lambda: newest().get("samples used") == str(samples_used),
            timeout,
            lambda: f"/diagnostics with 'samples used' = {samples_used} (newest: {newest()})",
        )
        return newest()

    def check_counts(self, samples, **expected):
        want = {k: expected.get(k, 0) for k in COUNTERS}
        got = {k: self.counts[k] for k in COUNTERS}
        assert got == want, f"counts {got}, expected {want}"
        assert self.counts["samples"] == samples
        values = self.diagnostics_values(samples)
        assert {k: values[DIAG_KEYS[k]] for k in COUNTERS} == {k: str(v) for k, v in want.items()}
        assert values["failed steps"] == "0"


@pytest.fixture
def rig(graph):
    return Rig(graph)


def test_clean_feed_equals_offline(rig):
    msgs = messages()
    rig.publish(enumerate(msgs))
    rig.wait_estimates(len(msgs) - 1)
    rig.check_counts(len(msgs))
    assert rig.estimates() == clean_reference()[0]


def test_nan_velocity_is_dropped(rig):
    msgs = messages()
    k = 40
    bad = copy.deepcopy(msgs[k]["velocity"])
    bad.twist.twist.linear.y = math.nan
    rig.publish(enumerate(msgs[: k + 1]))
    rig.feed.publish("velocity", bad)  # after the good copy of the same stamp
    rig.publish(enumerate(msgs[k + 1 :], k + 1))
    rig.wait_estimates(len(msgs) - 1)
    rig.check_counts(len(msgs), nonfinite=1)
    assert rig.estimates() == clean_reference()[0]


def test_inf_imu_is_dropped(rig):
    msgs = messages()
    k = 60
    bad = copy.deepcopy(msgs[k]["imu"])
    bad.angular_velocity.z = math.inf
    rig.publish(enumerate(msgs[:k]))
    rig.feed.publish("imu", bad)  # before the good copy of the same stamp
    rig.publish(enumerate(msgs[k:], k))
    rig.wait_estimates(len(msgs) - 1)
    rig.check_counts(len(msgs), nonfinite=1)
    assert rig.estimates() == clean_reference()[0]


def test_bytes_that_do_not_decode_are_dropped(rig):
    """Inputs are taken raw and decoded as offline (messages.decode_light): bytes that are no Imu
    are logged, counted as 'dropped undecodable', and nothing else changes."""
    msgs = messages()
    k = 50
    rig.publish(enumerate(msgs[:k]))
    rig.feed.pubs["imu"].publish(b"\x00\x01\x00\x00\xff\xff\xff")  # serialized bytes, published as they are
    rig.publish(enumerate(msgs[k:], k))
    rig.wait_estimates(len(msgs) - 1)
    rig.check_counts(len(msgs))
    assert rig.diagnostics_values(len(msgs))["dropped undecodable"] == "1"
    assert rig.estimates() == clean_reference()[0]


def test_a_burst_is_taken_in_few_callbacks(rig):
    """The whole flight published before the executor runs: each input callback drains every
    input queue (run.drain), so callbacks take more than one message each (how many more depends
    on how much DDS has delivered by then)."""
    calls = []
    for _name, sub in rig.est.inputs.items():
        inner = sub.callback
        sub.callback = lambda data, inner=inner: (calls.append(1), inner(data))
    msgs = messages()
    rig.publish(enumerate(msgs))
    rig.wait_estimates(len(msgs) - 1)
    rig.check_counts(len(msgs))
    assert rig.est.inputs_taken == 3 * len(msgs) and len(calls) < rig.est.inputs_taken, (
        rig.est.inputs_taken,
        len(calls),
    )
    assert rig.estimates() == clean_reference()[0]


def test_drain_takes_what_waits_in_order_and_nothing_once_destroyed(graph):
    """run.drain on a subscription no executor serves: every queued message, in order, with its
    receive time; a destroyed subscription gives nothing (a node shutting down), no error."""
    feed = graph.node(Feeder)
    node = Node("drained", context=graph.context)  # not on the executor: its queue fills
    sub = node.create_subscription(convert.Vector3Stamped, "/lateral_acceleration", lambda msg: None, RELIABLE)
    graph.wait_matched([feed.pubs["lateral_acceleration"]])
    for k in range(5):
        feed.publish("lateral_acceleration", convert.vector_message(k, "base_link_frd", 0.0, float(k), 0.0))
    taken = []
    graph.spin_until(lambda: taken.extend(drain(sub)) or len(taken) >= 5, 10.0, "five messages to drain")
    assert [msg.vector.y for msg, _ in taken] == [0.0, 1.0, 2.0, 3.0, 4.0]
    received = [info["received_timestamp"] for _, info in taken]
    assert received == sorted(received) and received[0] > 0
    node.destroy_subscription(sub)
    assert list(drain(sub)) == []
    node.destroy_node()


def test_message_older_than_last_sample_is_dropped(rig):
    msgs = messages()
    k = 60
    rig.publish(enumerate(msgs[:k]))
    rig.wait_samples(k)  # sample k-1 has been processed
    late = copy.deepcopy(msgs[k - 10])  # 0.2 s old: older, but no backward jump (0.5 s)
    late["imu"].angular_velocity.x += 1.0
    late["velocity"].twist.twist.linear.x += 10.0
    late["lateral_acceleration"].vector.y += 1.0
    rig.feed.publish_sample(late)
    rig.publish(enumerate(msgs[k:], k))
    rig.wait_estimates(len(msgs) - 1)
    rig.check_counts(len(msgs), old=3)
    assert rig.estimates() == clean_reference()[0]


def test_duplicates_are_dropped(rig):
    msgs = messages()
    k, j = 30, 70
    # (1) a second, different, velocity message for the pending sample k (its lateral
    # acceleration is not there yet, so the sample cannot have been handed out).
    dup = copy.deepcopy(msgs[k]["velocity"])
    dup.twist.twist.linear.z += 5.0
    rig.publish(enumerate(msgs[:k]))
    rig.feed.publish("imu", msgs[k]["imu"])
    rig.feed.publish("velocity", msgs[k]["velocity"])
    rig.feed.publish("velocity", dup)
    rig.feed.publish("lateral_acceleration", msgs[k]["lateral_acceleration"])
    # (2) sample j sent again, unchanged, after it was processed.
    rig.publish(enumerate(msgs[k + 1 : j + 1], k + 1))
    rig.wait_samples(j + 1)
    rig.publish([(j, msgs[j])])
    rig.publish(enumerate(msgs[j + 1 :], j + 1))
    rig.wait_estimates(len(msgs) - 1)
    rig.check_counts(len(msgs), duplicate=4)
    assert rig.estimates() == clean_reference()[0]


@pytest.mark.parametrize("missing", ["imu", "velocity", "lateral_acceleration"])
def test_missing_input_drops_that_sample_only(rig, missing):
    msgs = messages()
    k = 50
    rig.publish(enumerate(msgs), skip={k: (missing,)})
    rig.wait_estimates(len(msgs) - 2)
    rig.check_counts(len(msgs) - 1, incomplete=1)
    expected, _ = clean_reference(skip=(k,))
    assert rig.estimates() == expected
    assert convert.from_time(msgs[k]["velocity"].header.stamp) not in [e[0] for e in rig.estimates()]


def test_missing_input_times_out_while_its_topic_lags(graph):
    """The lateral acceleration of sample k never comes, and its topic lags: sample k is dropped
    once data more than the timeout (0.11 s here, off the 0.02 s grid) newer has arrived; the
    later samples, whose lateral acceleration comes late, are all still used."""
    rig = Rig(graph, estimator__input__timeout=0.11)
    msgs = messages()
    k, ahead = 50, 6
    rig.publish(enumerate(msgs[:k]))
    for m in msgs[k : k + ahead + 1]:  # IMU and velocity run 0.12 s ahead ...
        rig.feed.publish("imu", m["imu"])
        rig.feed.publish("velocity", m["velocity"])
    rig.g.spin_until(lambda: rig.counts["incomplete"] >= 1, 5.0, "sample k to time out")
    for m in msgs[k + 1 : k + ahead + 1]:  # ... then the lateral acceleration catches up
        rig.feed.publish("lateral_acceleration", m["lateral_acceleration"])
    # (before the rest is sent: the IMU and velocity must not run ahead by a timeout again)
    rig.g.spin_until(lambda: arrived(rig) >= 3 * k + 2 * (ahead + 1) + ahead, 5.0, "the catch-up")
    rig.publish(enumerate(msgs[k + ahead + 1 :], k + ahead + 1))
    rig.wait_estimates(len(msgs) - 2)
    rig.check_counts(len(msgs) - 1, incomplete=1)
    assert rig.estimates() == clean_reference(skip=(k,))[0]


def test_missing_altitude_kelsey(graph):
    rig = Rig(graph, "kelsey")
    msgs = messages()
    k = 20
    rig.publish(enumerate(msgs), skip={k: ("altitude",)})
    rig.wait_estimates(len(msgs) - 2)
    rig.check_counts(len(msgs) - 1, incomplete=1)
    assert rig.estimates() == clean_reference("kelsey", skip=(k,))[0]


def arrived(rig):
    """Inputs the estimator has taken from its subscriptions, whatever became of them."""
    return sum(rig.counts[k] for k in ("accepted", "nonfinite", "old", "duplicate"))


def looped(rig, msgs):
    """The flight twice, the second pass sent once the first has been processed (a looping bag)."""
    rig.publish(enumerate(msgs))
    rig.wait_estimates(len(msgs) - 1)
    rig.publish(enumerate(msgs))
    rig.g.spin_until(lambda: arrived(rig) >= 6 * len(msgs), 10.0, "the second pass to arrive")


def test_backward_jump_resets_and_second_pass_repeats_the_first(rig):
    """A looping replay: the filter resets at the jump and the second pass repeats the first.

    At b8b2c27 and 8fcd90c this failed: SampleAssembler.add() filed the jumping input as the start of the
    new run and returned RESET, then the node's reset() cleared the assembler again, losing that
    input; the new pass's first sample was dropped as 'incomplete' and the filter restarted from
    its second sample (99 estimates from 0.04 s on instead of 100 from 0.02 s).
    """
    msgs = messages()
    n = len(msgs)
    looped(rig, msgs)
    rig.g.spin_until(
        lambda: rig.counts["samples"] >= 2 * n and rig.rec.count("/estimate/state") >= 2 * (n - 1),
        5.0,
        lambda: f"both passes processed (counts {rig.counts}, {rig.rec.count('/estimate/state')} estimates)",
    )
    rig.g.spin_for(0.05)
    rig.check_counts(2 * n, resets=1)
    est = rig.estimates()
    assert len(est) == 2 * (n - 1)
    assert est[: n - 1] == clean_reference()[0], "the first pass differs from the clean run"
    assert est[n - 1 :] == est[: n - 1], "the second pass does not repeat the first"
    # The converged flag went back to False at the reset, and to True again.
    flags = [m.data for m in rig.rec.msgs["/estimate/converged"]]
    assert flags[-3:] == [True, False, True], flags
    assert rig.est.estimate.converged


def test_fast_loop_keeps_the_first_pass(graph):
    """A looping replay faster than the timer drains: the end of pass 1 is still estimated.

    A slow timer stands for a fast replay (its period is a runtime parameter, changed here to
    hold and then to drain). At b8b2c27 and 8fcd90c this failed: the reset at the jump discarded the first
    pass's complete samples the timer had not taken yet (50 of its 100 estimates), uncounted,
    so the result depended on the replay speed.
    """
    rig = Rig(graph, estimator_node__timer_period=1000.0)
    msgs = messages()
    n = len(msgs)
    drain = [Parameter("estimator_node.timer_period", value=0.02)]
    hold = [Parameter("estimator_node.timer_period", value=1000.0)]
    rig.publish(enumerate(msgs[:51]))
    rig.g.spin_until(lambda: arrived(rig) >= 3 * 51, 10.0, "the first half")
    assert rig.est.set_parameters(drain)[0].successful
    rig.wait_estimates(50)
    assert rig.est.set_parameters(hold)[0].successful
    rig.publish(enumerate(msgs[51:], 51))  # the end of pass 1 ...
    rig.publish(enumerate(msgs))  # ... and pass 2, before the timer runs again
    rig.g.spin_until(lambda: arrived(rig) >= 6 * n, 10.0, "both passes to arrive")
    assert rig.est.set_parameters(drain)[0].successful
    rig.wait_estimates(2 * (n - 1))  # waits for the data, however loaded the machine
    est = rig.estimates()
    stamps = [e[0] for e in est]
    pass1 = stamps[: next((i for i in range(1, len(stamps)) if stamps[i] < stamps[i - 1]), len(stamps))]
    assert len(pass1) == n - 1, f"pass 1 gave {len(pass1)} of {n - 1} estimates (counts {rig.counts})"
    assert est == clean_reference()[0] * 2
    rig.check_counts(2 * n, resets=1)


def test_node_keeps_publishing_after_bad_inputs(rig):
    """Every kind of bad input in one flight, then a clean tail: the estimates still come."""
    msgs = messages()
    n = len(msgs)
    nan = copy.deepcopy(msgs[10]["velocity"])
    nan.twist.twist.linear.x = math.nan
    inf = copy.deepcopy(msgs[20]["lateral_acceleration"])
    inf.vector.z = -math.inf
    rig.publish(enumerate(msgs[:10]))
    rig.feed.publish("velocity", nan)
    rig.publish(enumerate(msgs[10:20], 10))
    rig.feed.publish("lateral_acceleration", inf)
    rig.publish(enumerate(msgs[20:40], 20), skip={30: ("velocity",)})
    rig.wait_samples(39)
    rig.publish([(35, msgs[35]), (39, msgs[39])])  # old, then the last processed again
    rig.publish(enumerate(msgs[40:], 40))
    rig.wait_estimates(n - 2)
    rig.check_counts(n - 1, nonfinite=2, old=3, duplicate=3, incomplete=1)
    assert rig.estimates() == clean_reference(skip=(30,))[0]
    assert rig.estimates()[-1][0] == convert.from_time(msgs[-1]["imu"].header.stamp)


def test_the_imu_alone_is_all_the_node_subscribes_to_and_it_estimates_as_offline(graph):
    """estimator.measurements 'imu' (the paper's closing model): the node subscribes to /imu and
    nothing else, every IMU message makes a sample, and the estimates are the core's on the same
    samples with the velocity unmeasured; the setting is fixed at start-up (it decides the
    subscriptions)."""
    est = estimator_node(graph, "ratio", estimator__measurements="imu")
    assert sorted(s.topic_name for s in est.subscriptions if s.topic_name in INPUT_NAMES) == ["/imu"]
    assert est.describe_parameter("estimator.measurements").read_only
    rec = graph.node(Recorder, estimate_topics("/"))
    graph.spin_until(lambda: est.pub_state.get_subscription_count() > 0, 10.0, "the recorder")
    feed = graph.node(Feeder)
    graph.wait_matched([feed.pubs["imu"]])
    msgs = messages()
    for m in msgs:
        feed.publish("imu", m["imu"])
    n = len(msgs) - 1
    graph.spin_until(
        lambda: rec.count("/estimate/state") >= n, 30.0, lambda: f"{n} estimates (have {rec.count('/estimate/state')})"
    )
    samples = [dataclasses.replace(s, measured=(math.nan,) * 3 + s.measured[3:]) for s in samples_from_messages(msgs)]
    ref, _ = offline(estimator_cfg(estimator__measurements="imu"), samples)
    assert published_estimates(rec, "/") == expected_estimates(ref, ref[0][0].layout.cn_alpha)


@pytest.mark.parametrize("field, value, reason", [("x", 0.0, "implausible"), ("y", 1e30, "outlier")])
def test_one_wild_velocity_message_is_rejected_counted_and_costs_nothing_else(graph, field, value, reason):
    """The flight form through the node: a u = 0 or a v = 1e30 in one message mid-flight is that
    sample rejected (counted in /diagnostics), not a reset; every other sample is estimated as
    the core estimates the same samples."""
    rig = Rig(graph, estimator__form="flight", estimator__substeps=4)
    msgs = messages()
    setattr(msgs[50]["velocity"].twist.twist.linear, field, value)
    rig.publish(enumerate(msgs))
    rig.wait_samples(len(msgs))
    rig.wait_estimates(len(msgs) - 2)
    ref_est = Estimator(estimator_cfg())
    ref = [
        (e, [float(v) for v in e.P[:6, :6].reshape(-1)])
        for e in ref_est.run(samples_from_messages(msgs))
        if e is not None
    ]
    assert ref_est.rejected[reason] == 1 and len(ref) == len(msgs) - 2
    assert rig.estimates() == expected_estimates(ref, ref[0][0].layout.cn_alpha)
    values = rig.diagnostics_values(len(msgs))
    assert values[f"rejected {reason}"] == "1" and values["resets"] == "0" and values["failed steps"] == "0"
    assert values["state jumps"] == "0"
