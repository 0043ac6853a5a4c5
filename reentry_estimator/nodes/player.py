"""``ros2 run reentry_estimator player BAG``: plays a rosbag2 MCAP bag onto its topics.

Messages go out in log-time order, as the recorded serialized CDR (nothing is decoded), at
the recorded pace times ``rate``, or unpaced (``unpaced_burst`` messages a timer tick).
``/clock`` follows every message (unpaced, each tick's last), so sim-time nodes see them, and
goes on for ``END_TICKS`` more ticks after the last (see the
simulator). Topic names are matched as ROS resolves them (``imu`` is ``/imu``). A topic whose
type is not installed, or whose channel cannot be read (not CDR, no schema), is skipped with one
warning while the rest plays; a bag with nothing to play is an error. A bag that cannot be read
(missing, not MCAP, corrupt) stops the player with an error naming the file, unless ``salvage``
plays what is left, warning what was lost. By default it holds playback until each topic of
``wait_for_topics`` that it plays has a subscriber (a flight-form estimator's ``/imu`` and
``/velocity``), so an estimator started with it gets the whole flight; it says what it waits
for, and never hangs: waiting gives up after ``wait_timeout`` s, naming what it waited for.

Every topic is published reliable, volatile, KEEP_LAST ``qos_depth`` (the bag's offered QoS is
not used). A KEEP_LAST writer drops its oldest sample to make room, acknowledged or not: a
reliable subscriber that falls behind (its process not scheduled, under load) would lose, with
nothing said, each message its transport dropped meanwhile, which the writer no longer holds to
send again. So a topic never has more than ``qos_depth`` messages out that its reliable
subscribers have not all acknowledged: at that count, and at the end, the player waits for their
acknowledgements (best-effort subscribers send none and are not waited for; nor is /clock, a value
whose next sample supersedes a lost one). A wait longer than ``ACK_SLICE`` (0.1 s) is logged; one
longer than ``ack_timeout`` stops the player (exit 1) naming each topic whose messages are not
confirmed, how many and from where in the bag. The executable's writers tell their subscribers
what was sent every 50 ms (``use_player_profile``), so a wait that needs a repair is not left to
Fast DDS's 3 s.
"""

import argparse
import os
import sys
from dataclasses import dataclass, fields

from rclpy.clock import Clock as RclClock
from rclpy.clock import ClockType
from rclpy.duration import Duration
from rclpy.exceptions import InvalidTopicNameException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from rclpy.validate_topic_name import validate_topic_name

from ..bag.errors import BagError, printable
from ..bag.messages import message_class
from ..bag.reader import BagReader
from ..core.params import ParameterError, Reader
from ..executables import plain
from ..messages import convert
from ..messages.topics import CLOCK, parse_remaps, resolve_topic
from .parameters import declare_from_files
from .run import run_node
from .simulator import END_TICK_PERIOD, END_TICKS

# s one tick waits for acknowledgements before it lets the executor run (signals, other nodes) and
# waits again: a wait returns as soon as they arrive, so this bounds only a stalled one's turn.
ACK_SLICE = 0.1


@dataclass(frozen=True)
class PlayerSettings:
    bag: str
    rate: float
    start_offset: float
    loop: bool
    topics: tuple
    remaps: dict
    clock: bool
    qos_depth: int
    wait_for_subscribers: int
    wait_for_topics: tuple
    wait_timeout: float
    ack_timeout: float
    salvage: bool
    unpaced_burst: int


def read_settings(params):
    r = Reader(params, "player.")
    if not params.get("player.bag"):
        raise ParameterError("parameter 'player.bag' is empty: name the bag to play (player BAG)")
    try:
        remaps = parse_remaps(r.get("remap"))
        for name in remaps.values():
            validate_topic_name(name)
    except (ValueError, InvalidTopicNameException) as error:
        raise ParameterError(f"parameter 'player.remap': {error}") from None
    direct = {f.name: r.get(f.name) for f in fields(PlayerSettings) if f.name not in ("remaps", "wait_for_topics")}
    s = PlayerSettings(**direct, remaps=remaps, wait_for_topics=tuple(map(resolve_topic, r.get("wait_for_topics"))))
    r.check_unknown()
    return s


class PlayerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("player", automatically_declare_parameters_from_overrides=True, **kwargs)
        self.settings = s = read_settings(
            declare_from_files(self, ("player.yaml",), read_settings, ("player.",), read_only=True)
        )
        self.reader = BagReader(s.bag, salvage=self.get_logger().warning if s.salvage else None)
        qos = QoSProfile(depth=s.qos_depth, reliability=ReliabilityPolicy.RELIABLE)
        self.publishers_by_topic = {}
        skipped = []
        names = (
            dict.fromkeys(map(resolve_topic, s.topics))
            if s.topics
            else sorted({*self.reader.topics, *self.reader.skipped})
        )
        for name in names:
            info = self.reader.topics.get(name)
            try:
                if info is None:
                    raise BagError(self.reader.skipped.get(name, "not in the bag"))
                cls = message_class(info.type)
                if cls is None:
                    raise BagError(f"type {info.type} is not installed")
                self.publishers_by_topic[info.name] = self.create_publisher(
                    cls, s.remaps.get(info.name, info.name), qos
                )
            except (BagError, InvalidTopicNameException) as error:  # e.g. a ROS 1 topic name
                skipped.append(f"topic '{printable(name)}' skipped: {printable(error)}")
                self.get_logger().warning(f"{s.bag}: {skipped[-1]}")
        if not self.publishers_by_topic:
            raise BagError(f"{s.bag}: no topic to play: {'; '.join(skipped) or 'the bag has none'}")
        self.pub_clock = self.create_publisher(convert.Clock, CLOCK, qos) if s.clock else None
        # The topics to hold playback for, as published (after --remap): those of wait_for_topics it plays.
        published = {s.remaps.get(name, name): pub for name, pub in self.publishers_by_topic.items()}
        self.wait_for = {t: published[t] for t in s.wait_for_topics if t in published}
        self.start = self.reader.start_time + round(s.start_offset * 1e9)
        self.count = 0
        # Per topic: messages sent since its subscribers last acknowledged all, and the first one's log time.
        self.unconfirmed = dict.fromkeys(self.publishers_by_topic, 0)
        self.first_unconfirmed = {}
        self.stalled_since = None  # steady time the current wait for acknowledgements began
        self.done = Future()
        self.failed = None
        self._begin()
        self.steady = RclClock(clock_type=ClockType.STEADY_TIME)
        self.waiting_since = self.steady.now().nanoseconds
        self.timer = self.create_timer(0.0 if s.rate == 0.0 else 0.001, self._tick, clock=self.steady)
        self.get_logger().info(
            f"playing {s.bag}: {len(self.publishers_by_topic)} of {len(self.reader.topics)} "
            f"topics, rate {s.rate or 'unpaced'}"
        )
        if self._waiting_for():
            self.get_logger().info(f"waiting up to {s.wait_timeout:g} s for {self._waiting_for()}")

    def _begin(self):
        self.messages = self.reader.messages(topics=list(self.publishers_by_topic), start_time=self.start)
        self.next = next(self.messages, None)
        self.wall0 = None  # steady time of the first message of this pass
        self.tail = 0

    def _matched(self):
        return sum(p.get_subscription_count() for p in self.publishers_by_topic.values())

    def _waiting_for(self):
        """What playback still waits for, in words ('' once nothing)."""
        missing = [t for t, p in self.wait_for.items() if p.get_subscription_count() == 0]
        needed = self.settings.wait_for_subscribers
        matched = self._matched() if needed else 0
        parts = [f"a subscriber on {', '.join(map(printable, missing))}"] if missing else []
        if matched < needed:
            parts.append(
                f"{needed} subscription(s) to {', '.join(map(printable, self.publishers_by_topic))}; {matched} matched"
            )
        return " and ".join(parts)

    def _tick(self):
        try:
            self._play()
        except BagError as error:
            self.failed = str(error)
            self.get_logger().error(f"stopped: {error}")
            self._finish()

    def _play(self):
        if self.wall0 is None:
            waiting = self._waiting_for()
            if waiting:
                if self.steady.now().nanoseconds - self.waiting_since > self.settings.wait_timeout * 1e9:
                    raise BagError(f"waited {self.settings.wait_timeout:g} s for {waiting}")
                return
            self.wall0 = self.steady.now().nanoseconds
        rate, burst, sent = self.settings.rate, self.settings.unpaced_burst, 0
        while self.next is not None:
            msg = self.next
            if rate:
                due = self.wall0 + (msg.log_time - self.start) / rate
                if self.steady.now().nanoseconds < due:
                    return
            elif sent == burst:
                return
            if self.unconfirmed[msg.topic] >= self.settings.qos_depth and not self._acknowledged(msg.topic):
                return
            self.publishers_by_topic[msg.topic].publish(msg.data)
            if not self.unconfirmed[msg.topic]:
                self.first_unconfirmed[msg.topic] = msg.log_time
            self.unconfirmed[msg.topic] += 1
            self.last_time = msg.log_time
            self.count += 1
            sent += 1
            self.next = next(self.messages, None)
            if self.pub_clock and (rate or sent == burst or self.next is None):
                self.pub_clock.publish(convert.clock_message(msg.log_time))
        if self.settings.loop and self.count:
            self._begin()
            return
        if not all(self._acknowledged(t) for t, n in self.unconfirmed.items() if n):
            return
        if self.tail == 0 and self.timer.timer_period_ns < END_TICK_PERIOD * 1e9:
            self.timer.cancel()
            self.timer = self.create_timer(END_TICK_PERIOD, self._tick, clock=self.steady)
        if self.tail < END_TICKS and self.pub_clock and self.count:
            self.tail += 1
            self.pub_clock.publish(convert.clock_message(self.last_time + int(self.tail * END_TICK_PERIOD * 1e9)))
            return
        self._finish()

    def _acknowledged(self, topic):
        """Whether ``topic``'s subscribers have acknowledged every message it sent (then none is
        unconfirmed), after waiting up to ACK_SLICE; BagError once a wait has lasted ack_timeout."""
        began = self.stalled_since or self.steady.now().nanoseconds
        if self.publishers_by_topic[topic].wait_for_all_acked(Duration(seconds=ACK_SLICE)):
            self.unconfirmed[topic] = 0
            self.stalled_since = None
            return True
        if self.stalled_since is None:
            self.stalled_since = began
            self.get_logger().info(
                f"waiting up to {self.settings.ack_timeout:g} s for the subscribers to "
                f"acknowledge {self._unconfirmed(topic)}"
            )
        if self.steady.now().nanoseconds - began > self.settings.ack_timeout * 1e9:
            late = [topic] + [
                t
                for t, n in self.unconfirmed.items()
                if n and t != topic and not self.publishers_by_topic[t].wait_for_all_acked(Duration())
            ]
            raise BagError(
                f"{self.settings.bag}: not acknowledged by the subscribers in "
                f"{self.settings.ack_timeout:g} s, so perhaps not delivered: " + "; ".join(map(self._unconfirmed, late))
            )
        return False

    def _unconfirmed(self, topic):
        """``topic``'s unconfirmed messages in words: how many, and from where in the bag."""
        first = self.first_unconfirmed[topic]
        return (
            f"{self.unconfirmed[topic]} message(s) of {printable(topic)} from log time {first} ns "
            f"({(first - self.reader.start_time) * 1e-9:.9f} s into the bag)"
        )

    def _finish(self):
        self.timer.cancel()
        self.reader.close()
        if not self.done.done():
            self.done.set_result(self.failed is None)


def parse_args(argv):
    """``player BAG [--rate R] ...`` as parameter overrides (the ros2 bag play habits)."""
    from ..share import config_dir

    parser = argparse.ArgumentParser(
        prog="player",
        description=plain(__doc__.splitlines()[0]),
        epilog=f"Every option is a parameter of the node 'player' (defaults in {config_dir() / 'player.yaml'}); "
        "ROS arguments follow: --ros-args --params-file F -p player.rate:=2.0",
    )
    parser.add_argument("bag", nargs="?", help="a .mcap file, a bag folder or a folder of split .mcap files")
    parser.add_argument("--rate", type=float, help="1: recorded pace; 0: unpaced")
    parser.add_argument("--start-offset", type=float, help="s after the bag's first message")
    parser.add_argument(
        "--loop",
        action="store_true",
        default=None,
        help="play again from the start offset at each end (time goes back: a new flight)",
    )
    parser.add_argument("--topics", nargs="+", help="topics to play (default: all)")
    parser.add_argument("--remap", nargs="+", metavar="FROM:=TO", help="publish a topic under another name")
    parser.add_argument("--no-clock", dest="clock", action="store_false", default=None, help="do not publish /clock")
    parser.add_argument(
        "--wait-for-subscribers",
        type=int,
        metavar="N",
        help="hold playback until N subscriptions to the played topics are matched",
    )
    parser.add_argument(
        "--wait-for-topics",
        nargs="+",
        metavar="TOPIC",
        help="hold playback until each of these topics it plays (as published) has a "
        "subscriber (default /imu /velocity: a flight-form estimator's inputs)",
    )
    parser.add_argument(
        "--no-wait",
        action="store_true",
        default=None,
        help="play at once: wait for no topic (--wait-for-subscribers still holds)",
    )
    parser.add_argument("--wait-timeout", type=float, help="s to wait for them before giving up")
    parser.add_argument(
        "--ack-timeout",
        type=float,
        help="s to wait for reliable subscribers to acknowledge a topic's last qos_depth "
        "messages before stopping (exit 1), naming what is unconfirmed",
    )
    parser.add_argument("--unpaced-burst", type=int, help="messages per tick when unpaced (/clock after the last)")
    parser.add_argument(
        "--salvage",
        action="store_true",
        default=None,
        help="play what a damaged bag still holds, warning what was lost (default: stop)",
    )
    from .run import split_ros_args

    # Only what is outside --ros-args: rcl would take '--remap FROM:=TO' for its deprecated syntax.
    args = parser.parse_args(split_ros_args(argv)[0][1:])
    values = {
        "bag": args.bag,
        "rate": args.rate,
        "start_offset": args.start_offset,
        "loop": args.loop,
        "topics": args.topics,
        "remap": args.remap,
        "clock": args.clock,
        "wait_for_subscribers": args.wait_for_subscribers,
        "wait_timeout": args.wait_timeout,
        "ack_timeout": args.ack_timeout,
        "wait_for_topics": [""] if args.no_wait else args.wait_for_topics,
        "salvage": args.salvage,
        "unpaced_burst": args.unpaced_burst,
    }
    return [Parameter(f"player.{k}", value=v) for k, v in values.items() if v is not None]


def use_player_profile():
    """Fast DDS tells a subscriber what was sent (so that it asks for what it missed, and acknowledges)
    every 3 s by default, which a wait for acknowledgements would then last: this process's writers
    do it every 50 ms (config/player_fastdds.xml), unless a profiles file is already given. Before
    the process's first rclpy.init: Fast DDS reads the file once."""
    from ..share import config_dir

    os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(config_dir() / "player_fastdds.xml"))


def main(argv=None):
    argv = sys.argv if argv is None else argv
    overrides = parse_args(argv)
    use_player_profile()
    return run_node("player", PlayerNode, argv, node_kwargs={"parameter_overrides": overrides})


if __name__ == "__main__":
    sys.exit(main())
