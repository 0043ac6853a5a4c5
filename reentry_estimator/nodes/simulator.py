"""``ros2 run reentry_estimator simulator``: flies the truth and publishes what the sensors see.

The whole flight is computed by the core at start-up; the node only paces it out, one
sample per timer tick (``unpaced_burst`` a tick when unpaced), stamped with the sample time.
It is the sim-time source: ``/clock`` follows every tick's last sample. After the last sample
the clock goes on for ``END_TICKS`` more sample intervals, at least ``END_TICK_PERIOD`` of wall
time apart: topics are not ordered against each other, so a sim-time timer downstream may hear
a sample's clock before its data, and these ticks let it run again once the last data are in.
"""

import sys
from dataclasses import dataclass, fields

from rclpy.clock import Clock as RclClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future

from ..core.case import CASE_NAMESPACES, read_case
from ..core.estimator import flight_samples, to_stamp
from ..core.params import Reader
from ..core.truth import simulate
from ..messages import convert, topics
from .parameters import declare_from_files
from .run import create_output, run_node

END_TICKS = 10
END_TICK_PERIOD = 0.01  # s of wall time


@dataclass(frozen=True)
class SimulatorSettings:
    rate_factor: float
    loop: bool
    start_time: float
    frame_id: str
    world_frame_id: str
    publish_orientation: bool
    velocity_type: str
    publish_clock: bool
    qos_depth: int
    wait_for_subscribers: int
    start_delay: float
    unpaced_burst: int


def read_settings(params):
    r = Reader(params, "simulator.")
    s = SimulatorSettings(**{f.name: r.get(f.name) for f in fields(SimulatorSettings)})
    r.check_unknown()
    return s


class SimulatorNode(Node):
    def __init__(self, **kwargs):
        super().__init__("simulator", automatically_declare_parameters_from_overrides=True, **kwargs)
        params = declare_from_files(
            self,
            ("table1.yaml", "simulator.yaml"),
            lambda p: (read_case(p), read_settings(p)),
            CASE_NAMESPACES + ("simulator.",),
            read_only=True,
        )
        self.case = read_case(params)
        self.settings = s = read_settings(params)
        self.flight = simulate(self.case)
        self.samples = flight_samples(self.flight, s.start_time)
        self.k = 0
        self.matched_at = None
        self.done = Future()
        qos = QoSProfile(depth=s.qos_depth, reliability=ReliabilityPolicy.RELIABLE)
        # The truth is for evaluation: it keeps its history for a late-joining evaluator.
        qos_truth = QoSProfile(
            depth=s.qos_depth, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        self.velocity_class = convert.VELOCITY_TYPES[s.velocity_type][0]
        classes = {**convert.FLIGHT_TOPICS, topics.VELOCITY: self.velocity_class}
        self.publishers_by_topic = {
            topic: create_output(self, cls, topic, qos_truth if topic in topics.TRUTH else qos)
            for topic, cls in classes.items()
        }
        self.pub_clock = create_output(self, convert.Clock, topics.CLOCK, qos) if s.publish_clock else None
        # One message per topic, refilled for every sample: publish copies it out.
        self.messages, self.velocity_msg, self.clock_msg = None, None, None
        period = 0.0 if s.rate_factor == 0.0 else self.case.dt / s.rate_factor
        # Pacing runs on the steady clock: this node is the sim-time source, not a follower.
        self.steady = RclClock(clock_type=ClockType.STEADY_TIME)
        self.timer = self.create_timer(period, self._tick, clock=self.steady)
        self.get_logger().info(
            f"flying {len(self.samples) - 1} intervals of {self.case.dt} s, atmosphere {self.case.atmosphere}, "
            f"rate factor {s.rate_factor or 'unpaced'}"
        )

    def _tick(self):
        if self.k == 0:
            if self.subscriptions_matched() < self.settings.wait_for_subscribers:
                return
            # Matching is seen from each side on its own: a reader may not yet know a writer that
            # already knows it, and would get the first messages late, resent out of order.
            if self.matched_at is None:
                self.matched_at = self.steady.now()
            if (self.steady.now() - self.matched_at).nanoseconds < self.settings.start_delay * 1e9:
                return
        n = len(self.samples)
        if self.k == n and self.settings.loop:
            self.k = 0
        if self.k < n:
            burst = min(self.settings.unpaced_burst, n - self.k) if self.settings.rate_factor == 0.0 else 1
            for j in range(burst):
                self.publish_sample(self.k + j, clock=j == burst - 1)
            self.k += burst - 1
        elif self.k - n < END_TICKS:
            if self.k == n and self.timer.timer_period_ns < END_TICK_PERIOD * 1e9:
                self.timer.cancel()
                self.timer = self.create_timer(END_TICK_PERIOD, self._tick, clock=self.steady)
            self.publish_clock(self.samples[-1].stamp + to_stamp((self.k - n + 1) * self.case.dt))
        else:
            self.timer.cancel()
            self.done.set_result(True)
            return
        self.k += 1

    def subscriptions_matched(self):
        """Subscriptions on the sensor topics (not the truth) of the nodes that read the IMU: a
        sample is lost to a subscriber of one topic that has not matched yet, even if the others
        have; and every estimator reads the IMU (its samples are the IMU's), where a tool
        watching one other topic (``ros2 topic hz /velocity``) does not, and is not waited for."""
        imu = self.publishers_by_topic[topics.IMU]
        readers = {(e.node_namespace, e.node_name) for e in self.get_subscriptions_info_by_topic(imu.topic_name)}
        return sum(
            sum((e.node_namespace, e.node_name) in readers for e in self.get_subscriptions_info_by_topic(p.topic_name))
            for t, p in self.publishers_by_topic.items()
            if t not in topics.TRUTH
        )

    def publish_sample(self, k, clock=True):
        """Every topic of sample k, then (``clock``) /clock at its stamp."""
        s = self.settings
        self.messages = msgs = convert.flight_messages(
            self.flight, self.samples, k, s.frame_id, s.world_frame_id, s.publish_orientation, self.messages
        )
        self.velocity_msg = convert.velocity_as(
            self.velocity_class, msgs[topics.VELOCITY], s.world_frame_id, self.velocity_msg
        )
        for topic, msg in msgs.items():
            self.publishers_by_topic[topic].publish(self.velocity_msg if topic == topics.VELOCITY else msg)
        if clock:
            self.publish_clock(self.samples[k].stamp)

    def publish_clock(self, stamp):
        if self.pub_clock:
            self.clock_msg = convert.clock_message(stamp, self.clock_msg)
            self.pub_clock.publish(self.clock_msg)


def main(args=None):
    return run_node("simulator", SimulatorNode, args, files=("table1.yaml", "simulator.yaml"), doc=__doc__)


if __name__ == "__main__":
    sys.exit(main())
