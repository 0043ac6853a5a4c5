"""Launch-free helpers for the node tests (test_nodes_*.py): one rclpy Context per graph.

Every graph gets its own ``rclpy.context.Context`` and its own DDS domain id (a counter from a
random base, so concurrent test runs on this machine do not hear each other), one executor,
and is torn down in order (executor, nodes, context) even when the test fails. Every spin
loop has a wall-clock deadline and fails with a message saying what it waited for.

Also here: a recorder node, a test publisher that feeds an estimator message by message, the
offline reference (the core's Estimator on samples rebuilt from the messages with
messages/convert's *_from_* functions) and the comparison of published estimates with it.
"""

import fcntl
import itertools
import math
import os
import random
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import pytest

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import functools
import operator

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.estimator import Estimator, Sample, flight_samples
from reentry_estimator.core.params import load_params
from reentry_estimator.core.truth import simulate
from reentry_estimator.messages import convert

CONFIG = Path(__file__).resolve().parents[1] / "config"
EXECUTORS = {"single": SingleThreadedExecutor, "events": EventsExecutor}
INPUT_TOPICS = ("imu", "velocity", "lateral_acceleration", "altitude")
GLOBAL_INPUTS = ["--ros-args"] + functools.reduce(operator.iadd, (["-r", f"{t}:=/{t}"] for t in INPUT_TOPICS), [])
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
OUTPUTS = {  # recorded estimator outputs: topic -> message type
    "estimate/coefficients": convert.Vector3Stamped,
    "estimate/coefficient_sigmas": convert.Vector3Stamped,
    "estimate/state": convert.TwistWithCovarianceStamped,
}

_BASE = random.randrange(0, 130)
_COUNTER = itertools.count()
_LOCKS = Path(tempfile.gettempdir())


def next_domain_id():
    """(domain id, lock): a domain id in 100..229 no other graph holds, in this process or another.

    Ids come from a counter starting at a random base; each is claimed with an exclusive lock on
    a file in the temp dir, held until the graph closes, so concurrent test runs on this machine
    (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST still spans processes) never share a domain.
    """
    for _ in range(130):
        domain = 100 + (_BASE + next(_COUNTER)) % 130
        handle = open(_LOCKS / f"reentry_estimator_test_domain_{domain}.lock", "w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        return domain, handle
    raise RuntimeError("no free ROS domain id in 100..229")


# Parameters and the offline core.


def file_params(*names):
    return load_params(*(CONFIG / n for n in names))


def table1_case(**changes):
    case = read_case(file_params("table1.yaml", "simulator.yaml"))
    return replace(case, **changes) if changes else case


def estimator_cfg(**changes):
    """The core's EstimatorConfig from the repo's files, as the node reads it by default."""
    params = file_params("table1.yaml", "estimator.yaml")
    params.update({k.replace("__", "."): v for k, v in changes.items()})
    return read_estimator(params)


def offline(cfg, samples):
    """The core alone on ``samples``: a list of (Estimate, P[:6, :6] flattened) per estimate."""
    est = Estimator(cfg)
    out = []
    for s in samples:
        e = est.add(s)
        if e is not None:
            out.append((e, [float(v) for v in est.ekf.P[:6, :6].reshape(-1)]))
    return out, est


# Messages.


def flight_messages(case=None, start_time=0.0):
    """Per sample k: {topic: message} as the simulator publishes them (IMU, velocity, both exos)."""
    case = case or table1_case()
    f = simulate(case)
    samples = flight_samples(f, start_time)
    frame = "base_link_frd"
    out = []
    for k, s in enumerate(samples):
        out.append(
            {
                "imu": convert.imu_message(
                    s.stamp,
                    frame,
                    s.measured[3:],
                    f.measured_specific_force[k],
                    case.sigma_rate**2,
                    case.sigma_specific_force**2,
                ),
                "velocity": convert.velocity_message(
                    s.stamp, frame, s.measured[:3], s.measured[3:], case.sigma_velocity**2, case.sigma_rate**2
                ),
                "lateral_acceleration": convert.lateral_message(s.stamp, frame, *f.measured_lateral[k]),
                "altitude": convert.altitude_message(s.stamp, s.altitude),
            }
        )
    return out


def sample_from_messages(imu, velocity, lateral=None, altitude=None):
    """One core Sample from the messages of one stamp, through messages/convert's converters."""
    stamp, rates, _, extras = convert.rates_from_imu(imu)
    vstamp, vel, _, _ = convert.velocity_from_twist(velocity)
    assert vstamp == stamp, (vstamp, stamp)
    a = convert.lateral_from_vector(lateral)[1][0] if lateral is not None else math.nan
    h = convert.altitude_from_point(altitude)[1][0] if altitude is not None else math.nan
    return Sample(
        stamp=stamp,
        measured=tuple(vel) + tuple(rates),
        lateral_acceleration=a,
        altitude=h,
        specific_force=extras["specific_force"],
        attitude=extras["attitude"],
    )


def samples_from_messages(per_sample):
    return [
        sample_from_messages(m["imu"], m["velocity"], m.get("lateral_acceleration"), m.get("altitude"))
        for m in per_sample
    ]


def join_recorded(imu, velocity, lateral, altitude):
    """Recorded simulator messages (lists, any order) -> per-sample dicts in stamp order."""
    by_stamp = {}
    for topic, msgs in (
        ("imu", imu),
        ("velocity", velocity),
        ("lateral_acceleration", lateral),
        ("altitude", altitude),
    ):
        for m in msgs:
            slot = by_stamp.setdefault(convert.from_time(m.header.stamp), {})
            assert topic not in slot, f"two {topic} messages at stamp {m.header.stamp}"
            slot[topic] = m
    return [by_stamp[k] for k in sorted(by_stamp)]


# Estimates as published, and their comparison with the offline core.


def published_estimates(rec, prefix=""):
    """[(stamp, coefficients(3), sigmas(3), state(6), covariance(36))] from a Recorder's lists."""
    c, s, st = (rec.msgs[prefix + t] for t in OUTPUTS)
    assert len(c) == len(s) == len(st), (len(c), len(s), len(st))
    out = []
    for mc, ms, mst in zip(c, s, st):
        stamp = convert.from_time(mc.header.stamp)
        assert convert.from_time(ms.header.stamp) == stamp == convert.from_time(mst.header.stamp)
        tw = mst.twist.twist
        out.append(
            (
                stamp,
                (mc.vector.x, mc.vector.y, mc.vector.z),
                (ms.vector.x, ms.vector.y, ms.vector.z),
                (tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.x, tw.angular.y, tw.angular.z),
                tuple(float(v) for v in mst.twist.covariance),
            )
        )
    return out


def expected_estimates(reference, cn_alpha):
    """The offline run in the form of published_estimates."""
    return [
        (e.stamp, (*e.coefficients, cn_alpha), (*e.coefficient_sigmas, 0.0), tuple(e.state), tuple(P))
        for e, P in reference
    ]


def max_difference(published, expected):
    """Largest |a - b| / max(1, |b|) over every number; asserts the stamps agree one to one."""
    assert [p[0] for p in published] == [e[0] for e in expected], (
        f"stamps differ: {len(published)} published vs {len(expected)} offline"
    )
    worst = 0.0
    for p, e in zip(published, expected):
        for pa, ea in zip(p[1:], e[1:]):
            for a, b in zip(pa, ea):
                worst = max(worst, abs(a - b) / max(1.0, abs(b)))
    return worst


# Nodes.


class Recorder(Node):
    """Subscribes to the given {topic: type} with reliable depth-1000 QoS and keeps every message."""

    def __init__(self, topics, name="recorder", qos=RELIABLE, context=None):
        super().__init__(name, context=context)
        self.msgs = {t: [] for t in topics}
        for topic, kind in topics.items():
            self.create_subscription(kind, topic, self.msgs[topic].append, qos)

    def count(self, topic):
        return len(self.msgs[topic])


class Feeder(Node):
    """A test publisher on the estimator's four input topics (global names)."""

    def __init__(self, name="feeder", context=None):
        super().__init__(name, context=context)
        kinds = {
            "imu": convert.Imu,
            "velocity": convert.TwistWithCovarianceStamped,
            "lateral_acceleration": convert.Vector3Stamped,
            "altitude": convert.PointStamped,
        }
        self.pubs = {t: self.create_publisher(kinds[t], "/" + t, RELIABLE) for t in INPUT_TOPICS}

    def publish(self, topic, msg):
        self.pubs[topic].publish(msg)

    def publish_sample(self, messages, skip=()):
        for topic in INPUT_TOPICS:
            if topic in messages and topic not in skip:
                self.publish(topic, messages[topic])


class Graph:
    """One Context, one domain id, one executor and the nodes on it; close() tears it all down."""

    def __init__(self, executor="single"):
        self.context = Context()
        self.domain_id, self._lock = next_domain_id()
        self.executor = None
        self.nodes = []
        try:
            rclpy.init(context=self.context, domain_id=self.domain_id)
            self.executor = (
                EXECUTORS[executor](context=self.context)
                if isinstance(executor, str)
                else executor(context=self.context)
            )
        except BaseException:
            self.close()
            raise

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def node(self, cls, *args, **kwargs):
        kwargs.setdefault("context", self.context)
        return self.add(cls(*args, **kwargs))

    def spin_until(self, condition, timeout, what):
        """Spin until condition(); ``what`` (a string, or a callable giving one at the deadline) says
        what was awaited in the failure message."""
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"timed out after {timeout} s (wall clock) waiting for {what() if callable(what) else what}"
                )
            self.executor.spin_once(timeout_sec=0.01)

    def spin_for(self, seconds):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def wait_matched(self, publishers, timeout=10.0):
        self.spin_until(
            lambda: all(p.get_subscription_count() > 0 for p in publishers),
            timeout,
            f"subscribers to {', '.join(p.topic_name for p in publishers)}",
        )

    def call(self, client, request, timeout=10.0):
        """A service call answered in this graph's executor, with a deadline."""
        self.spin_until(client.service_is_ready, timeout, f"service {client.srv_name}")
        future = client.call_async(request)
        self.spin_until(future.done, timeout, f"the answer of {client.srv_name}")
        return future.result()

    def close(self):
        errors = []
        if self.executor is not None:
            try:
                self.executor.shutdown()
            except Exception as error:
                errors.append(error)
        for node in reversed(self.nodes):
            try:
                node.destroy_node()
            except Exception as error:
                errors.append(error)
        self.nodes = []
        rclpy.try_shutdown(context=self.context)
        if self._lock is not None:
            self._lock.close()  # releases the domain id
            self._lock = None
        if errors:
            raise errors[0]


@pytest.fixture
def make_graph():
    """make_graph(executor='single'|'events') -> Graph; every graph made is closed at teardown."""
    graphs = []

    def make(executor="single"):
        g = Graph(executor)
        graphs.append(g)
        return g

    yield make
    for g in reversed(graphs):
        g.close()


@pytest.fixture
def graph(make_graph):
    """One Graph on a SingleThreadedExecutor."""
    return make_graph()


def estimator_node(g, model="ratio", namespace=None, sim_time=False, **params):
    """An EstimatorNode in graph ``g``; params as name__with__dots=value."""
    from reentry_estimator.nodes.estimator import EstimatorNode

    values = {"use_sim_time": sim_time, "estimator.model": model}
    values.update({k.replace("__", "."): v for k, v in params.items()})
    kwargs = dict(parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
    if namespace:
        kwargs.update(namespace=namespace, cli_args=GLOBAL_INPUTS)
    return g.node(EstimatorNode, node_name=f"est_{model}", **kwargs)


def recorded_estimators(g, models, sim_time=True, topics=None, **params):
    """Namespaced estimators of ``models`` and a Recorder of their estimates (and ``topics``),
    returned once every estimate publisher has the recorder matched."""
    ests = {m: estimator_node(g, m, namespace=m, sim_time=sim_time, **params) for m in models}
    recorded = dict(topics or {})
    for m in models:
        recorded.update(estimate_topics(f"/{m}/"))
    rec = g.node(Recorder, recorded)
    outs = [getattr(e, p) for e in ests.values() for p in ("pub_coefficients", "pub_coefficient_sigmas", "pub_state")]
    g.spin_until(lambda: all(p.get_subscription_count() > 0 for p in outs), 10.0, "the recorder")
    return ests, rec


def simulator_node(g, rate_factor=0.0, **params):
    from reentry_estimator.nodes.simulator import SimulatorNode

    overrides = [Parameter("simulator.rate_factor", value=float(rate_factor))]
    overrides += [Parameter(k.replace("__", "."), value=v) for k, v in params.items()]
    return g.node(SimulatorNode, parameter_overrides=overrides)


def simulator_when_matched(g, wanted, rate_factor=0.0, **params):
    """A SimulatorNode that joins g's executor only once its publishers have their subscribers.

    It publishes from the first spin, and a volatile message sent before a subscriber matched is
    lost: ``wanted`` maps publisher attributes (pub_imu, pub_clock, ...) to subscriber counts.
    """
    from reentry_estimator.nodes.simulator import SimulatorNode

    overrides = [Parameter("simulator.rate_factor", value=float(rate_factor))]
    overrides += [Parameter(k.replace("__", "."), value=v) for k, v in params.items()]
    sim = SimulatorNode(context=g.context, parameter_overrides=overrides)
    g.nodes.append(sim)
    pubs = [(sim.pub_clock if name == "/clock" else sim.publishers_by_topic[name], n) for name, n in wanted.items()]
    g.spin_until(
        lambda: all(p.get_subscription_count() >= n for p, n in pubs),
        10.0,
        "the simulator's subscribers: " + ", ".join(f"{n} on {p.topic_name}" for p, n in pubs),
    )
    g.executor.add_node(sim)
    return sim


def sim_wanted(models, sim_time=True, extra=0):
    """Subscriber counts for simulator_when_matched: estimators of ``models`` (+ ``extra`` recorders)."""
    wanted = {
        "imu": len(models) + extra,
        "velocity": len(models) + extra,
        "lateral_acceleration": extra,
        "altitude": models.count("kelsey") + extra,
    }
    if sim_time:
        wanted["/clock"] = len(models)
    return {k: v for k, v in wanted.items() if v}


def diagnostic_level(status):
    level = status.level
    return level[0] if isinstance(level, (bytes, bytearray)) else int(level)


def feed_topics(model, form="flight"):
    """The input topics the estimator of ``model`` subscribes to (the flight form's ratio model
    takes its accelerations from the IMU; the paper's takes A from lateral_acceleration)."""
    if model == "kelsey":
        return ("imu", "velocity", "altitude")
    return ("imu", "velocity") if form == "flight" else ("imu", "velocity", "lateral_acceleration")


def estimate_topics(prefix=""):
    return {prefix + t: k for t, k in OUTPUTS.items()}
