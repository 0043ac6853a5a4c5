"""The estimator node under fuzz (issue 15): whatever arrives, it runs on and accounts for it.

Seeded, per configuration (between them every input topic: /imu, /velocity, and the paper
form's /lateral_acceleration or the K-model's /altitude): messages of the Table 1 flight with
random and adversarial field values (NaN, inf, 1e30, -0, subnormals), stamps (huge, negative,
out of order, repeated, nanosec beyond a second), wrong frame_ids, covariances with NaN or
negative diagonals (read: the covariances are the measurement variances here) and bytes that
are no message. Then: no exception out of a callback, no traceback in the log; every input
message accounted for (taken = accepted + each drop reason + held), every sample the assembler
handed out accounted for (= estimates published + filter starts + rejected + failed steps);
and after ~/reset (a whole new filter) the clean flight is estimated exactly as the core
estimates it, through the core's own assembler, from the same messages.
"""

import copy
import functools
import math
import random

import pytest
from rclpy.node import Node
from ros_fixtures import (  # noqa: F401 - the fixtures
    INPUT_TOPICS,
    Feeder,
    Recorder,
    convert,
    estimate_topics,
    estimator_cfg,
    estimator_node,
    expected_estimates,
    feed_topics,
    file_params,
    flight_messages,
    graph,
    make_graph,
    published_estimates,
)
from std_srvs.srv import Trigger

from reentry_estimator.core.assembler import SampleAssembler, read_assembler
from reentry_estimator.core.estimator import Estimator, required_inputs

VALUES = [math.nan, math.inf, -math.inf, 1e30, -1e30, -0.0, 0.0, 5e-324, 2.2250738585072014e-308, -1.0]
# (seed, model, form): every input topic of the node is fuzzed by one of them.
CONFIGS = [(0, "ratio", "flight"), (1, "ratio", "paper"), (2, "kelsey", "flight")]
FLOAT_FIELDS = {
    "imu": [
        "angular_velocity.x",
        "angular_velocity.y",
        "angular_velocity.z",
        "linear_acceleration.x",
        "linear_acceleration.y",
        "linear_acceleration.z",
        "orientation.x",
        "orientation.w",
    ],
    "velocity": ["twist.twist.linear.x", "twist.twist.linear.y", "twist.twist.linear.z", "twist.twist.angular.x"],
    "lateral_acceleration": ["vector.x", "vector.y", "vector.z"],
    "altitude": ["point.x", "point.z"],
}
COVARIANCES = {
    "imu": [
        ("angular_velocity_covariance", (0, 4, 8)),
        ("linear_acceleration_covariance", (0, 4, 8)),
        ("orientation_covariance", (0,)),
    ],
    "velocity": [("twist.covariance", (0, 7, 14, 21))],
}


@functools.cache
def clean():
    return flight_messages()


def _set(msg, path, value):
    *parents, last = path.split(".")
    for p in parents:
        msg = getattr(msg, p)
    setattr(msg, last, value)


def _get(msg, path):
    for p in path.split("."):
        msg = getattr(msg, p)
    return msg


def fuzzed(rng, topic, k):
    """Sample k's message of ``topic`` fuzzed, or bytes that are none."""
    if rng.random() < 0.05:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40)))
    msg = copy.deepcopy(clean()[k][topic])
    for path in rng.sample(FLOAT_FIELDS[topic], rng.randrange(0, 3)):
        _set(msg, path, rng.choice(VALUES + [rng.uniform(-1e3, 1e3)]))
    for path, diagonal in COVARIANCES.get(topic, ()):
        if rng.random() < 0.2:
            cov = _get(msg, path)
            cov[rng.choice(diagonal)] = rng.choice([math.nan, -1.0, -0.0, 5e-324, 1e300])
    if rng.random() < 0.2:
        msg.header.frame_id = rng.choice(["", "wrong_frame", "x" * 300])
    stamp = msg.header.stamp
    kind = rng.random()
    if kind < 0.1:
        stamp.sec = rng.choice([2**31 - 1, -(2**31), -1, 0])
    elif kind < 0.2:
        stamp.sec = rng.randrange(-(2**31), 2**31)
    elif kind < 0.25:
        stamp.nanosec = rng.choice([10**9, 2**32 - 1])
    return msg


def fuzz(rng, topics):
    """The flight, each message fuzzed at random (a third of them), and now and then another
    message of an earlier or later sample (out of order, or a repeat of a stamp): [(topic, message)]."""
    out = []
    for k in range(len(clean())):
        for topic in topics:
            out.append((topic, fuzzed(rng, topic, k) if rng.random() < 0.35 else clean()[k][topic]))
            if rng.random() < 0.1:
                out.append((topic, fuzzed(rng, topic, max(0, min(len(clean()) - 1, k + rng.randrange(-10, 10))))))
    return out


def core_estimates(cfg, input_cfg, msgs, sigma_from_messages):
    """The core on the messages ``msgs``: its assembler (as offline.py) and filter."""
    asm = SampleAssembler(required_inputs(cfg), input_cfg)
    for m in msgs:
        for name in asm.required:
            topic, _, to_values = convert.INPUTS[name]
            stamp, values, variances, extras = to_values(m[topic])
            asm.add(name, stamp, values, variances if sigma_from_messages else None, **extras)
    est = Estimator(cfg)
    return [
        (e, [float(v) for v in e.P[:6, :6].reshape(-1)]) for e in est.run(asm.pop_ready(flush=True)) if e is not None
    ]


def inputs_accounted(est):
    """The input messages the node took, by what became of them: accepted, each drop reason, held."""
    c = est.assembler.counts
    return (
        sum(c[k] for k in ("accepted", "nonfinite", "old", "duplicate", "stamp")) + est.undecodable + est.assembler.held
    )


def estimates_due(est):
    """The samples handed out that neither started a filter, nor were rejected, nor failed."""
    return est.assembler.counts["samples"] - est.starts - sum(est.estimator.rejected.values()) - est.errors


@pytest.mark.parametrize("seed, model, form", CONFIGS)
def test_fuzzed_inputs_are_all_accounted_for_and_a_clean_flight_after_them_is_the_cores(
    graph, capfd, seed, model, form
):
    rng = random.Random(seed)
    topics = feed_topics(model, form)
    params = dict(
        estimator__form=form,
        estimator_node__reset_keeps_parameters=False,
        estimator_node__measurement_sigma_source="messages",
    )
    if form == "paper":
        params["estimator__substeps"] = 1
    est = estimator_node(graph, model, **params)
    rec = graph.node(Recorder, estimate_topics("/"))
    feed = graph.node(Feeder)
    reset = graph.node(Node, "caller").create_client(Trigger, f"/{est.get_name()}/reset")
    graph.spin_until(lambda: est.pub_state.get_subscription_count() > 0, 10.0, "the recorder")
    graph.wait_matched([feed.pubs[t] for t in topics])
    assert set(topics) <= set(INPUT_TOPICS)

    sent = fuzz(rng, topics)  # about 120 a topic: within its QoS depth
    for topic, msg in sent:
        feed.pubs[topic].publish(msg)
    sent = len(sent)
    graph.spin_until(
        lambda: est.inputs_taken == sent and not est.assembler.ready,
        20.0,
        lambda: f"the node to take {sent} messages (took {est.inputs_taken})",
    )
    c = est.assembler.counts
    assert inputs_accounted(est) == sent, (c, est.undecodable, est.assembler.held)
    assert c["nonfinite"] and c["stamp"] and est.undecodable and sum(est.estimator.rejected.values()), (
        c,
        est.undecodable,
        est.estimator.rejected,
    )  # the fuzz reached the rules
    graph.spin_until(
        lambda: rec.count("/estimate/state") == estimates_due(est),
        10.0,
        lambda: (
            f"{estimates_due(est)} estimates for the samples not rejected, failed or starting "
            f"a filter (have {rec.count('/estimate/state')}; counts {c}, starts {est.starts}, "
            f"rejected {est.estimator.rejected}, failed {est.errors})"
        ),
    )

    assert graph.call(reset, Trigger.Request()).success
    assert inputs_accounted(est) == sent and est.assembler.held == 0  # what was held is counted, not lost
    before = rec.count("/estimate/state")
    for m in clean():
        feed.publish_sample(m, skip=[t for t in INPUT_TOPICS if t not in topics])
    n = len(clean()) - 1
    graph.spin_until(
        lambda: rec.count("/estimate/state") >= before + n,
        30.0,
        lambda: f"{n} estimates of the clean flight (have {rec.count('/estimate/state') - before})",
    )
    cfg = estimator_cfg(estimator__model=model, **{k: v for k, v in params.items() if k.startswith("estimator__")})
    ref = core_estimates(cfg, read_assembler(file_params("table1.yaml", "estimator.yaml")), clean(), True)
    assert published_estimates(rec, "/")[before:] == expected_estimates(ref, cfg.cn_alpha)
    assert est.inputs_taken == sent + len(topics) * len(clean())
    assert "Traceback" not in capfd.readouterr().err
