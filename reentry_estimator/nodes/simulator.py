"""``ros2 run reentry_estimator simulator``: flies the truth and publishes what the sensors see.

The whole flight is computed by the core at start-up; the node only paces it out, one
sample per timer tick, stamped with the sample time. It is the sim-time source: ``/clock``
follows every sample, and one more tick a sample interval after the last one lets
sim-time timers downstream run once more and see the end of the data.
"""

import sys
from dataclasses import dataclass

import rclpy
from rclpy.clock import Clock as RclClock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.task import Future

from ..core.case import read_case
from ..core.estimator import flight_samples, to_stamp
from ..core.params import ParameterError, Reader
from ..core.truth import quaternion_from_euler, simulate
from . import convert
from .parameters import declare_from_files


@dataclass(frozen=True)
class SimulatorSettings:
    rate_factor: float
    loop: bool
    start_time: float
    frame_id: str
    world_frame_id: str
    publish_orientation: bool
    publish_clock: bool
    qos_depth: int


def read_settings(params):
    r = Reader(params, "simulator.")
    s = SimulatorSettings(rate_factor=r.number("rate_factor", nonnegative=True), loop=r.flag("loop"),
                          start_time=r.number("start_time", nonnegative=True),
                          frame_id=r.text("frame_id"), world_frame_id=r.text("world_frame_id"),
                          publish_orientation=r.flag("publish_orientation"),
                          publish_clock=r.flag("publish_clock"),
                          qos_depth=r.integer("qos_depth", minimum=1))
    r.check_unknown()
    return s


class SimulatorNode(Node):
    def __init__(self, **kwargs):
        super().__init__("simulator", **kwargs)
        params = declare_from_files(self, ("table1.yaml", "simulator.yaml"), read_only=True)
        self.case = read_case(params)
        self.settings = s = read_settings(params)
        self.flight = simulate(self.case)
        self.samples = flight_samples(self.flight, s.start_time)
        self.k = 0
        self.done = Future()
        qos = QoSProfile(depth=s.qos_depth, reliability=ReliabilityPolicy.RELIABLE)
        pub = self.create_publisher
        self.pub_imu = pub(convert.Imu, "imu", qos)
        self.pub_velocity = pub(convert.TwistWithCovarianceStamped, "velocity", qos)
        self.pub_lateral = pub(convert.Vector3Stamped, "lateral_acceleration", qos)
        self.pub_altitude = pub(convert.PointStamped, "altitude", qos)
        self.pub_truth = pub(convert.Odometry, "truth/state", qos)
        self.pub_coefficients = pub(convert.Vector3Stamped, "truth/coefficients", qos)
        self.pub_clock = pub(convert.Clock, "/clock", qos) if s.publish_clock else None
        period = 0.0 if s.rate_factor == 0.0 else self.case.dt / s.rate_factor
        # Pacing runs on the steady clock: this node is the sim-time source, not a follower.
        self.timer = self.create_timer(period, self._tick, clock=RclClock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f"flying {len(self.samples) - 1} intervals of {self.case.dt} s, atmosphere {self.case.atmosphere}, "
            f"rate factor {s.rate_factor or 'unpaced'}")

    def _tick(self):
        if self.k == len(self.samples):
            if self.settings.loop:
                self.k = 0
            else:
                if self.pub_clock:
                    self.pub_clock.publish(convert.clock_message(self.samples[-1].stamp + to_stamp(self.case.dt)))
                self.timer.cancel()
                self.done.set_result(True)
                return
        self.publish_sample(self.k)
        self.k += 1

    def publish_sample(self, k):
        """Every topic of sample k, then /clock at its stamp."""
        c, s, f = self.case, self.settings, self.flight
        sample = self.samples[k]
        stamp, frame = sample.stamp, s.frame_id
        truth = f.truth[k]
        quaternion = quaternion_from_euler(*truth[6:9])
        self.pub_imu.publish(convert.imu_message(
            stamp, frame, sample.measured[3:], f.measured_specific_force[k], c.sigma_rate ** 2,
            c.sigma_specific_force ** 2, quaternion if s.publish_orientation else None))
        self.pub_velocity.publish(convert.velocity_message(
            stamp, frame, sample.measured[:3], sample.measured[3:], c.sigma_velocity ** 2, c.sigma_rate ** 2))
        self.pub_lateral.publish(convert.lateral_message(stamp, frame, *f.measured_lateral[k]))
        self.pub_altitude.publish(convert.altitude_message(stamp, sample.altitude))
        self.pub_truth.publish(convert.truth_state_message(stamp, s.world_frame_id, frame, truth, quaternion))
        a = c.aero
        self.pub_coefficients.publish(convert.vector_message(stamp, frame, a.cl, a.cm_alpha, a.cn_alpha))
        if self.pub_clock:
            self.pub_clock.publish(convert.clock_message(stamp))


def main(args=None):
    rclpy.init(args=args)
    try:
        node = SimulatorNode()
    except (ParameterError, ValueError) as error:
        print(f"simulator: error: {error}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    try:
        rclpy.spin_until_future_complete(node, node.done)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
