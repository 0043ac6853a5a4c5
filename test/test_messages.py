"""The message layer: the IMU's specific force and orientation reach the core as the flight form needs them;
remaps and names resolve as ROS resolves them; the offline path needs neither rclpy nor the nodes."""

import math
import subprocess
import sys

import pytest

from reentry_estimator.core.truth import quaternion_from_euler
from reentry_estimator.messages import convert, topics


@pytest.mark.parametrize("phi, theta, psi", [(0.0, -0.5, 0.0), (2.9, 0.3, -1.0), (-3.0, -1.2, 2.5), (20.0, -0.5, 0.1)])
def test_roll_and_pitch_come_back_from_the_quaternion(phi, theta, psi):
    got = convert.euler_from_quaternion(*quaternion_from_euler(phi, theta, psi))
    assert math.remainder(got[0] - phi, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
    assert got[1] == pytest.approx(theta, abs=1e-12)


def test_the_imu_gives_rates_specific_force_and_only_a_provided_orientation():
    """REP 145: orientation_covariance[0] = -1 marks the orientation as not provided."""
    none = convert.imu_message(20_000_000, "base_link_frd", (10.0, 0.1, -0.2), (-7.2, 0.5, -3.9), 0.01, 0.0025)
    stamp, rates, variances, extras = convert.rates_from_imu(none)
    assert stamp == 20_000_000 and rates == (10.0, 0.1, -0.2)
    assert variances == (0.01, 0.01, 0.01, 0.0025, 0.0025, 0.0025)  # gyros, then accelerometers
    assert extras == {"specific_force": (-7.2, 0.5, -3.9), "attitude": None}
    given = convert.imu_message(
        20_000_000,
        "base_link_frd",
        (10.0, 0.1, -0.2),
        (-7.2, 0.5, -3.9),
        0.01,
        0.0025,
        orientation=quaternion_from_euler(1.0, -0.5, 0.2),
    )
    attitude = convert.rates_from_imu(given)[3]["attitude"]
    assert attitude == pytest.approx((1.0, -0.5), abs=1e-12)


@pytest.mark.parametrize("kind", [convert.TwistWithCovarianceStamped, convert.TwistStamped, convert.Odometry])
def test_refilled_messages_equal_new_ones(kind):
    """The simulator refills one message per topic: what it publishes must not depend on what it
    published before (here a sample with an orientation, in other frames), and the velocity in
    another layout must leave the message it comes from as it was."""
    from ros_fixtures import table1_case

    from reentry_estimator.core.estimator import flight_samples
    from reentry_estimator.core.truth import simulate

    flight = simulate(table1_case(duration=0.2))
    samples = flight_samples(flight, 0.0)
    out = convert.flight_messages(flight, samples, 2, "body", "world", publish_orientation=True)
    velocity = convert.velocity_as(kind, out["velocity"], "world")
    for k in range(len(samples)):
        out = convert.flight_messages(flight, samples, k, out=out)
        new = convert.flight_messages(flight, samples, k)
        assert out == new
        velocity = convert.velocity_as(kind, out["velocity"], out=velocity)
        assert velocity == convert.velocity_as(kind, new["velocity"])
        assert out["velocity"] == convert.flight_messages(flight, samples, k)["velocity"]


def test_remaps_resolve_both_names_and_refuse_a_malformed_one():
    assert topics.parse_remaps(["imu/data:=/imu", "/odom:=velocity"]) == {"/imu/data": "/imu", "/odom": "/velocity"}
    assert topics.parse_remaps(None) == {}
    for bad in ("imu", ":=/imu", "/imu:=", "/imu=/velocity"):
        with pytest.raises(ValueError, match="FROM:=TO"):
            topics.parse_remaps([bad])


def test_the_inputs_are_on_the_topics_the_simulator_publishes():
    """The estimator subscribes where the simulator publishes (both relative: a namespace moves both)."""
    for topic, cls, _ in convert.INPUTS.values():
        assert convert.FLIGHT_TOPICS.get(topic) is cls and not topic.startswith("/")


@pytest.mark.parametrize(
    "modules", ["reentry_estimator.messages.convert, reentry_estimator.offline", "reentry_estimator.cli"]
)
def test_the_offline_path_imports_neither_rclpy_nor_the_nodes(modules):
    """Estimating a bag needs no ROS graph: the message layer and offline.py stand below the nodes,
    and the command line imports a node only in the one command that runs one (watch)."""
    code = (
        f"import sys, {modules}\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[:1] == ['rclpy']\n"
        "             or m.split('.')[:2] == ['reentry_estimator', 'nodes'])\n"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
