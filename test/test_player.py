"""The bag player node: real bags played into a graph, and Table 2 reproduced from bags alone.

Each test builds its own graph (ros_fixtures: one Context and claimed domain id, deadlines on
every spin) with the player, a recorder and, for the estimation tests, estimator nodes on sim
time, all in one executor. What arrives is compared with what ``rosbags`` (an independent
reader) reads from the same files, field by field, never as bytes (CDR padding is
uninitialised). Broken bags are given to the installed ``player`` executable, run as a process
in its own domain with a timeout, so a hang fails rather than blocks; so is the player facing a
subscriber process that stops itself (SIGSTOP) and so acknowledges nothing, as a process a loaded
machine does not run.

Playback is unpaced, with ``player.wait_for_subscribers`` so that nothing goes out before the
subscriptions match; that parameter counts the played topics only, so the player also joins the
executor only once its /clock has the subscribers the test needs (``player_node``). Timing is
asserted only as a loose sanity bound on one paced run.

Table 2 is reproduced from the recorded bags in bags/ (each with its group's estimator
parameters, bags/table2_groupN.yaml): offline with ``offline.estimate_bag`` for every group, and
through the player and both estimator nodes on sim time for some, which must equal offline.

"""

import functools
import os
import random
import re
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import pytest
from rclpy.parameter import Parameter
from ros_fixtures import (
    CONFIG,
    Graph,
    Recorder,
    convert,
    estimate_topics,
    estimator_node,
    make_graph,  # noqa: F401 - the fixture
    max_difference,
    published_estimates,
    recorded_estimators,
)
from std_msgs.msg import String
from test_bag_reader import BAGS, FIXTURES, assert_same, text, write_mcap
from test_processes import ros_env  # noqa: F401 - the fixture

from reentry_estimator.bag.errors import BagError
from reentry_estimator.bag.messages import message_class
from reentry_estimator.bag.reader import BagReader
from reentry_estimator.core.assembler import read_assembler
from reentry_estimator.core.case import read_estimator
from reentry_estimator.core.estimator import to_stamp
from reentry_estimator.core.paper import REFERENCE_TABLE2
from reentry_estimator.core.parameters import MODELS
from reentry_estimator.core.params import load_params
from reentry_estimator.nodes.player import PlayerNode
from reentry_estimator.nodes.simulator import END_TICK_PERIOD, END_TICKS
from reentry_estimator.offline import estimate_bag

# rosbags imports lark, which imports the deprecated sre_parse: noise, not ours.
pytestmark = pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning")

REPO = Path(__file__).resolve().parents[1]
OUR_BAGS = REPO / "bags"

GROUPS = tuple(range(1, 8))
NODE_GROUPS = (1, 2, 3, 5)  # through the nodes (time budget); every group offline
# The graph has traffic of its own on these names (every node's logs and parameter
# declarations), so the bags' recordings of them are played, and recorded, under others.
GRAPH_OWN = {"/rosout": "/bag/rosout", "/parameter_events": "/bag/parameter_events"}
JACKAL = "imu/jackal_rl_test2"
WRITE_SPLIT = "rosbag2_interfaces/msg/WriteSplitEvent"


@pytest.fixture(scope="module")
def fixtures():
    assert FIXTURES.is_dir(), f"the real bags are not here: {FIXTURES} (test/fixtures, in the repository)"
    return FIXTURES


# ----------------------------------------------------------------------------- helpers


@functools.cache
def rosbags_messages(bag):
    """topic -> [(log_time, rosbags message)] of a fixture bag, in log-time order, read by rosbags."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out = defaultdict(list)
    with AnyReader([FIXTURES / p for p in BAGS[bag][1]], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        for connection, log_time, raw in r.messages():
            out[connection.topic].append((log_time, r.deserialize(raw, connection.msgtype)))
    return dict(out)


def player_node(g, bag, clock_subscribers=0, **params):
    """A PlayerNode of ``bag`` in graph ``g``, params as name=value under ``player.``.

    It joins the executor, and so starts playing, once ``clock_subscribers`` subscriptions to its
    /clock have matched (``player.wait_for_subscribers`` waits for the played topics only). It
    waits for no topic unless ``wait_for_topics`` is given (the default waits for an estimator).
    """
    params.setdefault("wait_for_topics", [""])
    overrides = [Parameter("player.bag", value=str(bag))]
    overrides += [Parameter(f"player.{k}", value=v) for k, v in params.items()]
    player = PlayerNode(context=g.context, parameter_overrides=overrides)
    g.nodes.append(player)
    if clock_subscribers:
        g.spin_until(
            lambda: player.pub_clock.get_subscription_count() >= clock_subscribers,
            10.0,
            f"{clock_subscribers} subscriber(s) to the player's /clock",
        )
    g.executor.add_node(player)
    return player


def wait_done(g, player, timeout=30.0, rec=None):
    """Spin until the player has finished and, given its recorder ``rec``, until ``rec`` holds as
    many messages as the player sent (on its topics other than /clock) and the player's last
    /clock tick: a finished player's last messages may still be on their way, the more so on a
    busy machine, so the test waits for them, not for a time."""
    g.spin_until(player.done.done, timeout, lambda: f"the player to finish ({player.count} messages sent)")
    if rec is not None:
        last_tick = player.last_time + int(END_TICKS * END_TICK_PERIOD * 1e9) if player.count else None

        def delivered():
            clocks = rec.msgs.get("/clock")
            clock_done = not clocks or last_tick is None or convert.from_time(clocks[-1].clock) >= last_tick
            return sum(len(m) for t, m in rec.msgs.items() if t != "/clock") >= player.count and clock_done

        g.spin_until(delivered, timeout, lambda: f"the recorder to receive the {player.count} messages sent")
    g.spin_for(0.05)  # anything late or extra shows up in the counts


def clock_stamps(rec):
    return [convert.from_time(m.clock) for m in rec.msgs["/clock"]]


def with_tail(log_times):
    """The /clock stamps of a played run: one per message, then END_TICKS ticks after the last."""
    return log_times + [log_times[-1] + round(i * END_TICK_PERIOD * 1e9) for i in range(1, END_TICKS + 1)]


def assert_delivered(got, expected, where):
    """Recorded rclpy messages, in arrival order, vs [(log_time, rosbags message)] in log-time order."""
    assert len(got) == len(expected), f"{where}: {len(got)} delivered, {len(expected)} in the bag"
    for i, (ours, (_, other)) in enumerate(zip(got, expected)):
        assert_same(ours, other, f"{where}#{i}")


def installed_topics(reader):
    """topic -> message class of the bag's topics whose type is installed here."""
    classes = {name: message_class(t.type) for name, t in reader.topics.items()}
    return {name: cls for name, cls in classes.items() if cls is not None}


@pytest.fixture(scope="module")
def player_executable():
    """The installed ``player``, found as ``ros2 run`` does; skipped if the package is not installed."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    from reentry_estimator.executables import PACKAGE, find_executable

    try:
        get_package_prefix(PACKAGE)
    except (PackageNotFoundError, OSError) as error:
        pytest.skip(f"the package is not installed ({error}): `make test` installs it into .venv")
    return find_executable("player")


def run_player(executable, env, *args, timeout=30.0):
    """The player executable run to its end; ``--no-wait`` (no estimator listens) unless it is told
    what to wait for."""
    start = time.monotonic()
    args = (*args, *([] if {"--wait-for-topics", "--no-wait"} & set(map(str, args)) else ["--no-wait"]))
    run = subprocess.run(
        [executable, *map(str, args)],
        env=env,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    return run, time.monotonic() - start


# ----------------------------------------------------------------------------- the real bags


@pytest.mark.parametrize("bag", BAGS)
def test_every_fixture_plays_in_log_time_order_with_the_payloads_rosbags_reads(fixtures, make_graph, bag):
    with BagReader(fixtures / BAGS[bag][0]) as reader:
        installed = installed_topics(reader)
        log_times = [m.log_time for m in reader.messages(topics=list(installed))]
    theirs = rosbags_messages(bag)
    assert sum(len(theirs.get(t, [])) for t in installed) == len(log_times) > 0
    g = make_graph()
    played = {GRAPH_OWN.get(name, name): cls for name, cls in installed.items()}
    rec = g.node(Recorder, {**played, "/clock": convert.Clock})
    start = time.monotonic()
    player = player_node(
        g,
        fixtures / BAGS[bag][0],
        clock_subscribers=1,
        rate=0.0,
        remap=[f"{a}:={b}" for a, b in GRAPH_OWN.items() if a in installed] or [""],
        wait_for_subscribers=len(played),
    )
    wait_done(g, player, rec=rec)
    wall = time.monotonic() - start
    assert player.done.result() is True and player.count == len(log_times)
    for name in installed:
        # Per topic, arrival order is the bag's log-time order, payloads as rosbags decodes them.
        assert_delivered(rec.msgs[GRAPH_OWN.get(name, name)], theirs.get(name, []), name)
    assert clock_stamps(rec) == with_tail(log_times)  # non-decreasing, one per message, then the tail
    print(f"{bag}: {len(log_times)} messages of {len(installed)} topics unpaced in {wall:.2f} s")


def test_a_type_not_installed_is_skipped_with_one_warning_while_the_rest_plays(fixtures, make_graph, tmp_path, capfd):
    """The real schema of rosbag2's WriteSplitEvent, with messages between /chatter's."""
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    with open(fixtures / "rosbag2/only_topics.mcap", "rb") as handle:
        schema = next(s for s in make_reader(handle).get_summary().schemas.values() if s.name == WRITE_SPLIT)
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(schema.data.decode(), WRITE_SPLIT))
    event = bytes(
        store.serialize_cdr(store.types[WRITE_SPLIT](closed_file="a.mcap", opened_file="b.mcap"), WRITE_SPLIT)
    )
    bag = write_mcap(
        tmp_path / "split_events.mcap",
        [
            ("/chatter", 1, text("a")),
            ("/events/write_split", 2, event),
            ("/chatter", 3, text("b")),
            ("/events/write_split", 4, event),
            ("/chatter", 5, text("c")),
        ],
        channels={"/events/write_split": (WRITE_SPLIT, schema.data)},
    )
    g = make_graph()
    rec = g.node(Recorder, {"/chatter": String, "/clock": convert.Clock})
    player = player_node(g, bag, clock_subscribers=1, rate=0.0, wait_for_subscribers=1)
    wait_done(g, player, rec=rec)
    assert [m.data for m in rec.msgs["/chatter"]] == ["a", "b", "c"]
    assert clock_stamps(rec) == with_tail([1, 3, 5])
    assert player.done.result() is True and list(player.publishers_by_topic) == ["/chatter"]
    warnings = [line for line in capfd.readouterr().err.splitlines() if WRITE_SPLIT in line]
    assert len(warnings) == 1, warnings
    assert (
        "WARN" in warnings[0]
        and "topic '/events/write_split' skipped: type rosbag2_interfaces/msg/WriteSplitEvent is not installed"
        in warnings[0]
    )
    assert str(bag) in warnings[0]


def test_topic_selection_remap_and_start_offset_at_twenty_times_the_pace(fixtures, make_graph, capfd):
    """Only /imu/data (named without its slash), played on /imu, from 45 s on, at rate 20."""
    offset, rate = 45.0, 20.0
    with BagReader(fixtures / JACKAL) as reader:
        start = reader.start_time + to_stamp(offset)
    expected = [(t, m) for t, m in rosbags_messages("imu")["/imu/data"] if t >= start]
    before = len(rosbags_messages("imu")["/imu/data"]) - len(expected)
    assert before > 2000 and len(expected) > 500
    g = make_graph()
    rec = g.node(
        Recorder,
        {
            "/imu": convert.Imu,
            "/imu/data": convert.Imu,
            "/jackal_velocity_controller/odom": convert.Odometry,
            "/clock": convert.Clock,
        },
    )
    began = time.monotonic()
    player = player_node(
        g,
        fixtures / JACKAL,
        clock_subscribers=1,
        rate=rate,
        start_offset=offset,
        topics=["imu/data", "/no/such/topic"],
        remap=["/imu/data:=/imu"],
        wait_for_subscribers=1,
    )
    wait_done(g, player, timeout=60.0, rec=rec)
    wall = time.monotonic() - began
    assert player.done.result() is True and player.count == len(expected)
    assert rec.count("/imu/data") == 0 and rec.count("/jackal_velocity_controller/odom") == 0
    assert_delivered(rec.msgs["/imu"], expected, "/imu")
    assert clock_stamps(rec) == with_tail([t for t, _ in expected])
    # The pace, loosely: a message is never sent before its time, and nothing takes ages.
    schedule = (expected[-1][0] - start) / rate * 1e-9
    assert 0.9 * schedule <= wall <= 10.0 * schedule + 10.0, f"{wall:.2f} s for a {schedule:.2f} s schedule"
    assert "topic '/no/such/topic' skipped: not in the bag" in capfd.readouterr().err
    print(f"{len(expected)} messages from {offset} s at rate {rate:g}: {wall:.2f} s wall for {schedule:.2f} s due")


def test_a_start_offset_into_a_split_bag_plays_from_there(fixtures, make_graph):
    offset = 3.0  # in the second of the three files
    with BagReader(fixtures / BAGS["multiple_files"][0]) as reader:
        start = reader.start_time + to_stamp(offset)
    chatter = rosbags_messages("multiple_files")["/chatter"]
    expected = [(t, m) for t, m in chatter if t >= start]
    assert 1324 < len(chatter) - len(expected) < 2 * 1324
    g = make_graph()
    rec = g.node(Recorder, {"/chatter": String, "/clock": convert.Clock})
    player = player_node(
        g,
        fixtures / BAGS["multiple_files"][0],
        clock_subscribers=1,
        rate=0.0,
        start_offset=offset,
        wait_for_subscribers=1,
    )
    wait_done(g, player, rec=rec)
    assert_delivered(rec.msgs["/chatter"], expected, "/chatter")
    assert clock_stamps(rec) == with_tail([t for t, _ in expected])


def test_wait_for_subscribers_holds_playback_until_they_match(fixtures, make_graph):
    g = make_graph()
    player = player_node(g, fixtures / BAGS["talker"][0], rate=0.0, topics=["/topic"], wait_for_subscribers=1)
    g.spin_for(0.3)
    assert player.count == 0 and not player.done.done()
    rec = g.node(Recorder, {"/topic": String})
    wait_done(g, player, rec=rec)
    assert_delivered(rec.msgs["/topic"], rosbags_messages("talker")["/topic"], "/topic")


def test_unpaced_bursts_play_everything_with_a_clock_per_burst(fixtures, make_graph):
    """player.unpaced_burst 7: every message, in order, and /clock at each burst's last message
    (and the bag's last), then the tail."""
    with BagReader(fixtures / BAGS["talker"][0]) as reader:
        log_times = [m.log_time for m in reader.messages(topics=["/topic"])]
    g = make_graph()
    rec = g.node(Recorder, {"/topic": String, "/clock": convert.Clock})
    player = player_node(
        g,
        fixtures / BAGS["talker"][0],
        clock_subscribers=1,
        rate=0.0,
        topics=["/topic"],
        wait_for_subscribers=1,
        unpaced_burst=7,
    )
    wait_done(g, player, rec=rec)
    assert_delivered(rec.msgs["/topic"], rosbags_messages("talker")["/topic"], "/topic")
    lasts = sorted(set(log_times[6::7]) | {log_times[-1]})
    assert clock_stamps(rec) == with_tail(lasts)


def test_waiting_gives_up_after_its_timeout_naming_what_it_waited_for(fixtures, make_graph):
    g = make_graph()
    began = time.monotonic()
    player = player_node(
        g, fixtures / BAGS["talker"][0], rate=0.0, topics=["topic"], wait_for_subscribers=2, wait_timeout=0.5
    )
    wait_done(g, player, timeout=10.0)
    assert 0.5 <= time.monotonic() - began < 5.0 and player.count == 0
    assert player.done.result() is False
    assert player.failed == "waited 0.5 s for 2 subscription(s) to /topic; 0 matched"


def test_nothing_playable_is_an_error_not_a_wait(fixtures, make_graph):
    g = make_graph()
    with pytest.raises(BagError, match=r"talker: no topic to play: topic '/no/such' skipped: not in the bag$"):
        player_node(g, fixtures / BAGS["talker"][0], topics=["no/such"], wait_for_subscribers=1)


def test_topics_named_without_a_slash_play_select_and_remap(tmp_path, make_graph):
    """'AAA' and 'groundtruth', as other writers store them: resolved to /AAA and /groundtruth."""
    bag = write_mcap(
        tmp_path / "relative.mcap",
        [("AAA", 1, text("a1")), ("groundtruth", 2, text("g1")), ("AAA", 3, text("a2")), ("other", 4, text("o1"))],
    )
    g = make_graph()
    rec = g.node(
        Recorder,
        {"/renamed": String, "/groundtruth": String, "/other": String, "/AAA": String, "/clock": convert.Clock},
    )
    player = player_node(
        g,
        bag,
        clock_subscribers=1,
        rate=0.0,
        topics=["AAA", "/groundtruth"],
        remap=["AAA:=renamed"],
        wait_for_subscribers=2,
    )
    wait_done(g, player, rec=rec)
    assert player.done.result() is True and sorted(player.publishers_by_topic) == ["/AAA", "/groundtruth"]
    assert [m.data for m in rec.msgs["/renamed"]] == ["a1", "a2"]
    assert [m.data for m in rec.msgs["/groundtruth"]] == ["g1"]
    assert rec.count("/other") == 0 and rec.count("/AAA") == 0
    assert clock_stamps(rec) == with_tail([1, 2, 3])


# ----------------------------------------------------------------------------- broken bags, as a process


def truncated(fixtures, tmp_path):
    data = (fixtures / JACKAL / "rl_test2.mcap").read_bytes()
    path = tmp_path / "cut.mcap"
    path.write_bytes(data[: len(data) // 2])
    return path, path


def garbage(fixtures, tmp_path):
    path = tmp_path / "garbage.mcap"
    path.write_bytes(random.Random(1).randbytes(4096))
    return path, path


def framed_garbage(fixtures, tmp_path):
    magic = b"\x89MCAP0\r\n"
    path = tmp_path / "framed.mcap"
    path.write_bytes(magic + random.Random(2).randbytes(4096) + magic)
    return path, path


def missing(fixtures, tmp_path):
    return tmp_path / "no_such_bag", tmp_path / "no_such_bag"


def wrong_encoding(fixtures, tmp_path):
    folder = fixtures / "rosbag2/wrong_rmw_test"
    return folder, folder


@pytest.mark.parametrize(
    "make_bag, shown",
    [
        (wrong_encoding, ": no topic to play: topic '/array_topic' skipped: message encoding 'wrong_format'"),
        (truncated, ": truncated: it does not end with an MCAP footer"),
        (garbage, ": not an MCAP file"),
        (framed_garbage, ": corrupt MCAP file (reading the header and summary)"),
        (missing, ": no such file or folder"),
    ],
    ids=["wrong_encoding", "truncated", "garbage", "framed_garbage", "missing"],
)
def test_an_unreadable_bag_stops_the_executable_naming_the_file(
    fixtures, tmp_path, player_executable, ros_env, make_bag, shown
):
    bag, named = make_bag(fixtures, tmp_path)
    run, wall = run_player(player_executable, ros_env, bag, "--rate", "0")
    assert run.returncode == 2, run.stdout + run.stderr
    assert f"player: error: {named}{shown}" in run.stderr, run.stderr
    print(f"{bag.name}: exit {run.returncode} after {wall:.2f} s: {run.stderr.strip()}")


def test_a_corrupt_chunk_met_while_playing_stops_the_executable_naming_the_file(
    fixtures, tmp_path, player_executable, ros_env
):
    from mcap.reader import make_reader

    source = fixtures / JACKAL / "rl_test2.mcap"
    with open(source, "rb") as handle:
        chunks = make_reader(handle).get_summary().chunk_indexes
    data = bytearray(source.read_bytes())
    frame = chunks[1].chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4 + (4 + 4) + 8  # the second chunk's zstd frame
    assert data[frame : frame + 4] == b"\x28\xb5\x2f\xfd"
    data[frame : frame + 4] = bytes(4)
    bag = tmp_path / "bad_chunk.mcap"
    bag.write_bytes(bytes(data))
    run, wall = run_player(player_executable, ros_env, bag, "--rate", "0")
    assert run.returncode == 1, run.stdout + run.stderr
    assert f"stopped: {bag}: corrupt MCAP file (reading messages)" in run.stderr, run.stderr
    print(f"{bag.name}: exit {run.returncode} after {wall:.2f} s")


def test_a_damaged_bag_stops_the_player_and_salvage_plays_the_rest_saying_what_was_lost(
    tmp_path, player_executable, ros_env
):
    import struct

    from test_bag_integrity import chunk_indexes, message_records, rosbag2_layout

    mcap = rosbag2_layout(tmp_path / "flight")
    data = bytearray(mcap.read_bytes())
    chunk = chunk_indexes(mcap)[3]
    at, length = message_records(data, chunk)[2]
    struct.pack_into("<Q", data, at + 1, length + 40)  # a record length, in a chunk with CRC 0
    mcap.write_bytes(bytes(data))
    run, _ = run_player(player_executable, ros_env, mcap.parent, "--rate", "0")
    assert run.returncode == 1, run.stdout + run.stderr
    assert (
        f"stopped: {mcap}: corrupt MCAP file (reading messages): the chunk at byte {chunk.chunk_start_offset}"
        in run.stderr
        and "Traceback" not in run.stderr
    ), run.stderr
    run, _ = run_player(player_executable, ros_env, mcap.parent, "--rate", "0", "--salvage")
    assert run.returncode == 0 and "Traceback" not in run.stderr, run.stdout + run.stderr
    warnings = [line for line in run.stderr.splitlines() if "WARN" in line]
    assert f"{mcap}: damaged the chunk at byte {chunk.chunk_start_offset}" in warnings[0], warnings
    assert any(
        f"{mcap}: topic '/" in line and "': recovered " in line and " of its 101 messages (" in line
        for line in warnings
    ), warnings


def test_a_good_bag_plays_to_the_end_and_exits_zero(fixtures, player_executable, ros_env):
    run, wall = run_player(player_executable, ros_env, fixtures / BAGS["talker"][0], "--rate", "0")
    assert run.returncode == 0, run.stdout + run.stderr
    assert "error" not in run.stderr.lower(), run.stderr
    print(f"talker: exit 0 after {wall:.2f} s")


def test_a_type_name_that_cannot_be_a_ros_type_is_reported_naming_the_file(tmp_path, player_executable, ros_env):
    bag = write_mcap(
        tmp_path / "odd_type.mcap",
        [("/chatter", 1, text("a")), ("/odd", 2, text("b"))],
        channels={"/odd": ("not_a_type", b"string data\n")},
    )
    run, _ = run_player(player_executable, ros_env, bag, "--rate", "0")
    assert "Traceback" not in run.stderr, run.stderr
    # Skipped with a warning as a type not installed is, or refused: either way the file is named.
    assert str(bag) in run.stderr and "not_a_type" in run.stderr, run.stderr


def test_a_topic_name_invalid_in_ros2_is_reported_naming_the_file_and_topic(tmp_path, player_executable, ros_env):
    bag = write_mcap(tmp_path / "ros1_names.mcap", [("/chatter", 1, text("a")), ("/camera/2d_points", 2, text("b"))])
    run, _ = run_player(player_executable, ros_env, bag, "--rate", "0")
    assert "Traceback" not in run.stderr, run.stderr[-2000:]
    assert run.returncode in (0, 2), run.stderr[-2000:]  # skipped with a warning, or refused
    assert str(bag) in run.stderr and "/camera/2d_points" in run.stderr, run.stderr[-2000:]


def test_a_remap_to_an_invalid_topic_name_is_a_parameter_error(fixtures, player_executable, ros_env):
    run, _ = run_player(
        player_executable, ros_env, fixtures / BAGS["talker"][0], "--rate", "0", "--remap", "/topic:=/1bad"
    )
    assert "Traceback" not in run.stderr, run.stderr[-2000:]
    assert run.returncode == 2 and "player: error: parameter 'player.remap'" in run.stderr, run.stderr[-2000:]


def test_a_burst_of_none_is_a_parameter_error(fixtures, player_executable, ros_env):
    run, _ = run_player(player_executable, ros_env, fixtures / BAGS["talker"][0], "--rate", "0", "--unpaced-burst", "0")
    assert "Traceback" not in run.stderr, run.stderr[-2000:]
    assert run.returncode == 2 and "parameter 'player.unpaced_burst'" in run.stderr, run.stderr[-2000:]


# ----------------------------------------------------------------------------- a subscriber that stops acknowledging

# A subscriber process that stops itself (SIGSTOP) once it has taken its first message: the player
# then gets no acknowledgement from it, as from a process a loaded machine does not run. It prints
# every message it takes and exits once it has them all. Its own queue (KEEP_LAST, that deep) loses
# nothing, so whatever it misses is the player's.
STOPPING_SUBSCRIBER = """
import os, signal, sys
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
reliability, expected = sys.argv[1], int(sys.argv[2])
rclpy.init()
node = rclpy.create_node("stopping_subscriber")
got = []
def on_message(msg):
    got.append(msg.data)
    print(msg.data, flush=True)
    if len(got) == 1:
        os.kill(os.getpid(), signal.SIGSTOP)
node.create_subscription(String, "/chatter", on_message,
                         QoSProfile(depth=expected, reliability=ReliabilityPolicy[reliability]))
while len(got) < expected:
    rclpy.spin_once(node, timeout_sec=0.1)
"""
DEPTH = 10  # player.qos_depth: it may have 10 messages unacknowledged, so it waits at the 11th
GAP = 0.3  # s from the first message to the rest: the subscriber has stopped long before
UNCONFIRMED = r"10 message\(s\) of /chatter from log time (?P<at>\d+) ns \((?P<offset>\S+) s into the bag\)"


def stopping_subscriber_and_player(tmp_path, player_executable, env, reliability, *args):
    """A bag of 1000 messages on /chatter, the first GAP s before the rest (0.1 ms apart, faster than
    the player goes); the stopping subscriber (its ``reliability``) and the player (rate 1, qos_depth
    DEPTH, waiting for the subscriber, ``args`` more) started; returns once the subscriber has
    stopped itself. (The bag's log times, the subscriber, the player.)"""
    from test_edges import Process

    log_times = [1_000_000_000] + [1_000_000_000 + round((GAP + i * 1e-4) * 1e9) for i in range(999)]
    bag = write_mcap(tmp_path / "chatter.mcap", [("/chatter", t, text(str(i))) for i, t in enumerate(log_times)])
    sub = Process([sys.executable, "-c", STOPPING_SUBSCRIBER, reliability, str(len(log_times))], env)
    player = Process(
        [
            player_executable,
            str(bag),
            "--rate",
            "1",
            "--no-clock",
            "--wait-for-topics",
            "/chatter",
            *args,
            "--ros-args",
            "-p",
            f"player.qos_depth:={DEPTH}",
        ],
        env,
    )
    sub.wait_until(lambda: stopped(sub.pid), "the subscriber to stop itself at its first message")
    return log_times, sub, player


def stopped(pid):
    with open(f"/proc/{pid}/stat") as handle:
        return handle.read().rsplit(")", 1)[1].split()[0] == "T"


def end(*processes):
    """Killed (SIGKILL ends a stopped process too) and reaped."""
    for process in processes:
        process.popen.kill()
        process.popen.wait()


def first_unconfirmed(said, log_times):
    """The log time a report names as the first unconfirmed message: one that began a window of DEPTH."""
    at, offset = int(said["at"]), float(said["offset"])
    assert at in log_times[::DEPTH] and offset == pytest.approx((at - log_times[0]) * 1e-9, abs=1e-9), said[0]
    return at


def test_a_reliable_subscriber_that_stops_acknowledging_is_waited_for_and_gets_every_message(
    tmp_path, player_executable, ros_env
):
    """Without the wait, the 999 messages sent while it is stopped overflow its transport queue (the
    shared-memory port drops what does not fit: 487 lost in a try) and the player's history of 10
    no longer holds them when it asks again; with it, playback holds, says so, and goes on when the
    subscriber does."""
    log_times, sub, player = stopping_subscriber_and_player(tmp_path, player_executable, ros_env, "RELIABLE")
    try:
        player.wait_until(lambda: "to acknowledge" in player.stderr, "the player to wait for the subscriber")
        waiting = re.search(r"waiting up to 10 s for the subscribers to acknowledge " + UNCONFIRMED, player.stderr)
        assert waiting and first_unconfirmed(waiting, log_times) < log_times[-1], player.stderr
        os.kill(sub.pid, signal.SIGCONT)
        assert sub.finish(60.0) == 0 and [line.strip() for line in sub.out] == [str(i) for i in range(1000)], (
            len(sub.out),
            player.stderr,
        )
        assert player.finish(30.0) == 0, player.stderr
    finally:
        end(sub, player)


def test_a_subscriber_stopped_past_ack_timeout_stops_the_player_naming_what_is_unconfirmed(
    tmp_path, player_executable, ros_env
):
    log_times, sub, player = stopping_subscriber_and_player(
        tmp_path, player_executable, ros_env, "RELIABLE", "--ack-timeout", "1"
    )
    try:
        player.wait_until(lambda: "stopped: " in player.stderr, "the player to give up")
        os.kill(sub.pid, signal.SIGCONT)  # so that its exit need not wait for them either
        assert player.finish(30.0) == 1, player.stderr
        said = re.search(
            r"\[ERROR\] .*\[player\]: stopped: (.*): not acknowledged by the subscribers in 1 s, so "
            r"perhaps not delivered: " + UNCONFIRMED + "$",
            player.stderr,
            re.MULTILINE,
        )
        assert said and said[1] == str(tmp_path / "chatter.mcap"), player.stderr
        first_unconfirmed(said, log_times)
        assert "Traceback" not in player.stderr
    finally:
        end(sub, player)


def test_a_best_effort_subscriber_that_stops_is_not_waited_for(tmp_path, player_executable, ros_env):
    _log_times, sub, player = stopping_subscriber_and_player(
        tmp_path, player_executable, ros_env, "BEST_EFFORT", "--ack-timeout", "1"
    )
    try:
        assert player.finish(30.0) == 0, player.stderr
        assert "acknowledge" not in player.stderr and stopped(sub.pid), player.stderr
    finally:
        end(sub, player)


def test_the_player_process_writers_announce_what_they_sent_within_one_wait_for_acknowledgements():
    """The Fast DDS profile the player executable gives its process (unless one is set): its writers'
    heartbeat, which a subscriber needs before it asks again for what it missed and acknowledges,
    comes within one ACK_SLICE, not after Fast DDS's 3 s (bench_nodes.py: the waits' cost)."""
    import xml.etree.ElementTree as ElementTree

    from reentry_estimator.nodes.player import ACK_SLICE
    from reentry_estimator.share import config_dir

    ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    writers = ElementTree.parse(config_dir() / "player_fastdds.xml").getroot().findall("p:data_writer", ns)
    assert [w.get("is_default_profile") for w in writers] == ["true"]
    period = writers[0].find("p:times/p:heartbeatPeriod", ns)
    assert int(period.find("p:sec", ns).text) + int(period.find("p:nanosec", ns).text) * 1e-9 < ACK_SLICE


# ----------------------------------------------------------------------------- estimation from bags


def group_params(group, model):
    """The flat parameters of a Table 2 group as the offline CLI reads them (repo config + the bag's file)."""
    params = load_params(CONFIG / "table1.yaml", CONFIG / "estimator.yaml", OUR_BAGS / f"table2_group{group}.yaml")
    params["estimator.model"] = model
    return params


def group_overrides(group):
    """bags/table2_groupN.yaml as estimator_node keyword overrides."""
    return {k.replace(".", "__"): v for k, v in load_params(OUR_BAGS / f"table2_group{group}.yaml").items()}


@functools.cache
def offline_run(group, model):
    params = group_params(group, model)
    result = estimate_bag(OUR_BAGS / f"table2_group{group}", read_estimator(params), read_assembler(params), keep=True)
    assert all(run.estimates and len(run.estimates) == run.count for run in result.runs)
    return result


def as_published(run, cn_alpha):
    """An offline run's estimates in the form of published_estimates (without the covariance)."""
    return [(e.stamp, (*e.coefficients, cn_alpha), (*e.coefficient_sigmas, 0.0), tuple(e.state)) for e in run.estimates]


def without_covariance(published):
    return [p[:4] for p in published]


def check_table2(group, model, tf, cm_alpha):
    """Tf within 0.15 s of the paper's (range), Cm_alpha at convergence within 1% of the truth."""
    low, high = REFERENCE_TABLE2[group][model][0]
    assert tf is not None, f"group {group} {model}: never converged"
    assert low - 0.15 <= tf <= high + 0.15, f"group {group} {model}: Tf {tf} s vs the paper's {low}..{high} s"
    assert abs(cm_alpha / -0.7 - 1.0) < 0.01, f"group {group} {model}: Cm_alpha at convergence {cm_alpha}"


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("group", GROUPS)
def test_table2_offline_from_the_bags(group, model):
    result = offline_run(group, model)
    assert len(result.runs) == 1 and result.truth == (0.0, -0.7, 4.0)
    counts = result.counts
    assert counts["samples"] == len(result.runs[0].estimates) + 1, counts
    assert not any(counts[k] for k in ("nonfinite", "old", "duplicate", "incomplete", "resets")), counts
    run = result.runs[0]
    assert run.at_convergence is run.estimates[run.k - 1] and run.last is run.estimates[-1]
    check_table2(group, model, run.tf, run.at_convergence.coefficients[1])
    print(
        f"group {group} {model}: Tf {run.tf:.2f} s (k {run.k}; paper {REFERENCE_TABLE2[group][model][0]}), "
        f"Cm_alpha {run.at_convergence.coefficients[1]:.4f}"
    )


@functools.cache
def played_group(group):
    """Table 2 group ``group`` played unpaced into both estimators on sim time; plain data out."""
    g = Graph()
    try:
        ests, rec = recorded_estimators(g, MODELS, **group_overrides(group))
        n = {m: len(offline_run(group, m).runs[0].estimates) for m in MODELS}
        start = time.monotonic()
        player = player_node(
            g,
            OUR_BAGS / f"table2_group{group}",
            clock_subscribers=len(MODELS),
            rate=0.0,
            wait_for_subscribers=3 * len(MODELS),
        )
        wait_done(g, player)
        g.spin_until(
            lambda: all(rec.count(t) >= n[t.split("/")[1]] for t in rec.msgs),
            10.0,
            lambda: f"the estimates of both models ({n}; have {[rec.count(t) for t in rec.msgs]})",
        )
        wall = time.monotonic() - start
        g.spin_for(0.05)
        return {
            "wall": wall,
            "sent": player.count,
            **{
                m: {
                    "published": published_estimates(rec, f"/{m}/"),
                    "tf": e.estimator.tf,
                    "k": e.estimator.monitor.first,
                    "counts": dict(e.assembler.counts),
                    "cfg": e.cfg,
                    "errors": e.errors,
                }
                for m, e in ests.items()
            },
        }
    finally:
        g.close()


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("group", NODE_GROUPS)
def test_table2_through_the_player_and_estimator_nodes_equals_offline(group, model):
    data = played_group(group)
    r, offline_result = data[model], offline_run(group, model)
    run = offline_result.runs[0]
    assert r["cfg"] == read_estimator(group_params(group, model))
    assert r["errors"] == 0 and r["counts"] == offline_result.counts, (r["counts"], offline_result.counts)
    expected = as_published(run, r["cfg"].cn_alpha)
    diff = max_difference(without_covariance(r["published"]), expected)
    assert diff <= 1e-12, f"group {group} {model}: the node differs from estimate_bag by {diff:.3e}"
    assert (r["tf"], r["k"]) == (run.tf, run.k)
    at = r["published"][r["k"] - 1]
    assert at[0] == run.estimates[0].stamp - to_stamp(run.estimates[0].t) + to_stamp(r["tf"])
    check_table2(group, model, r["tf"], at[1][1])
    exact = without_covariance(r["published"]) == expected
    print(
        f"group {group} {model}: Tf {r['tf']:.2f} s, Cm_alpha at convergence {at[1][1]:.6f}; node vs offline "
        f"max difference {diff:.1e} ({'identical' if exact else 'not identical'}); "
        f"{data['sent']} messages played in {data['wall']:.2f} s"
    )


def test_a_looping_bag_plays_twice_and_both_passes_give_identical_estimates(make_graph):
    group, model = 1, "ratio"
    g = make_graph()
    est = estimator_node(g, model, sim_time=True, **group_overrides(group))
    rec = g.node(Recorder, estimate_topics("/"))
    g.wait_matched([est.pub_coefficients, est.pub_coefficient_sigmas, est.pub_state])
    run = offline_run(group, model).runs[0]
    n = len(run.estimates)
    player = player_node(
        g, OUR_BAGS / f"table2_group{group}", clock_subscribers=1, rate=0.0, loop=True, wait_for_subscribers=3
    )
    g.spin_until(
        lambda: all(rec.count(t) >= 2 * n for t in rec.msgs),
        30.0,
        lambda: f"{2 * n} estimates (two passes; have {[rec.count(t) for t in rec.msgs]})",
    )
    g.executor.remove_node(player)
    assert not player.done.done()  # a looping player never ends by itself
    published = without_covariance(published_estimates(rec, "/"))
    first, second = published[:n], published[n : 2 * n]
    assert first == second, "the second pass differs from the first"
    diff = max_difference(first, as_published(run, est.cfg.cn_alpha))
    assert diff <= 1e-12, f"the looping node differs from estimate_bag by {diff:.3e}"
    assert est.assembler.counts["resets"] >= 1, est.assembler.counts
    print(
        f"loop: {player.count} messages sent, resets {est.assembler.counts['resets']}, "
        f"{len(published)} estimates, pass 1 == pass 2, vs offline {diff:.1e}"
    )


def real_layout_bag(tmp_path):
    """A flight recorded as a real vehicle's would be: sensor_msgs/Imu on /imu/data (rates and
    specific force, no orientation) and a navigation solution as nav_msgs/Odometry on /odom."""
    from ros_fixtures import flight_messages

    from reentry_estimator.bag.writer import BagWriter

    bag = tmp_path / "real_layout"
    with BagWriter(bag) as out:
        out.add_topic("/imu/data", "sensor_msgs/msg/Imu")
        out.add_topic("/odom", "nav_msgs/msg/Odometry")
        for m in flight_messages():
            stamp = convert.from_time(m["imu"].header.stamp)
            out.write("/imu/data", m["imu"], stamp)
            out.write("/odom", convert.velocity_as(convert.Odometry, m["velocity"]), stamp)
    return bag


def test_a_real_recording_layout_gives_the_same_estimates_offline_and_through_the_nodes(tmp_path):
    """Imu + Odometry, remapped onto the inputs: the flight form needs nothing else, `estimate`
    gives our own layout's numbers, and player -> estimator (velocity_type Odometry) gives estimate's."""
    from reentry_estimator.nodes.estimator import EstimatorNode

    bag = real_layout_bag(tmp_path)
    params = load_params(CONFIG / "table1.yaml", CONFIG / "estimator.yaml")
    cfg, inputs = read_estimator(params), read_assembler(params)
    ours = tmp_path / "ours"
    from reentry_estimator import cli

    assert cli.main(["simulate", "--out", str(ours)]) == 0
    reference = estimate_bag(ours, cfg, inputs, keep=True).runs[0].estimates
    offline = estimate_bag(bag, cfg, inputs, remaps=["/imu/data:=/imu", "/odom:=/velocity"], keep=True)
    assert offline.topics == {"rates": "/imu/data", "velocity": "/odom"}
    assert [(e.stamp, e.coefficients, e.coefficient_sigmas) for e in offline.runs[0].estimates] == [
        (e.stamp, e.coefficients, e.coefficient_sigmas) for e in reference
    ]
    g = Graph()
    try:
        est = g.node(
            EstimatorNode,
            node_name="est_real",
            parameter_overrides=[
                Parameter("use_sim_time", value=True),
                Parameter("estimator_node.velocity_type", value="Odometry"),
            ],
            cli_args=["--ros-args", "-r", "imu:=/imu/data", "-r", "velocity:=/odom"],
        )
        rec = g.node(Recorder, estimate_topics("/"))
        g.spin_until(lambda: est.pub_coefficients.get_subscription_count() > 0, 10.0, "the recorder")
        player = player_node(g, bag, clock_subscribers=1, rate=0.0, wait_for_subscribers=2)
        wait_done(g, player)
        n = len(reference)
        g.spin_until(lambda: all(rec.count(t) >= n for t in rec.msgs), 10.0, f"{n} estimates")
        published = [(p[0], p[1][:2], p[2][:2]) for p in published_estimates(rec, "/")]
        assert published == [(e.stamp, e.coefficients, e.coefficient_sigmas) for e in offline.runs[0].estimates]
    finally:
        g.close()
