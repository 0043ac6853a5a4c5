"""``estimate --out``'s estimates.mcap (issue 18, item 4): the estimator node's output topics as a
rosbag2 bag, read back by our reader, by rosbags and by mcap-ros2-support, each giving the values
of estimates.csv with the node's stamps; and config/foxglove_layout.json plots only what exists
in it or in the input bag."""

import csv
import itertools
import json
import math
import re
import shutil
import warnings
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from reentry_estimator import cli
from reentry_estimator.bag.messages import decode
from reentry_estimator.bag.reader import BagReader
from reentry_estimator.core.case import read_node_settings
from reentry_estimator.core.params import load_params

with warnings.catch_warnings():  # 0.6.0 warns on import (a copy of mcap_ros1's deprecation)
    warnings.simplefilter("ignore", DeprecationWarning)
    from mcap_ros2.reader import read_ros2_messages

ROOT = Path(__file__).resolve().parents[1]
GROUP1 = ROOT / "bags" / "table2_group1"
LAYOUT = ROOT / "config" / "foxglove_layout.json"
FILTER = "estimator: aerodynamic estimator"  # the node's status name (its name 'estimator')
# rosbags imports lark, which imports the deprecated sre_parse: noise, not ours.
pytestmark = pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning")


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    out = tmp_path_factory.mktemp("estimate")
    assert cli.main(["estimate", str(GROUP1), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def rows(out):
    with open(out / "estimates.csv", newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def ours(path):
    with BagReader(path) as reader:
        return [(m.topic, m.log_time, decode(m.type, m.data)) for m in reader.messages()]


def rosbags(path):
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        return [(c.topic, t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()]


def mcap_ros2(path):
    return [(m.channel.topic, m.log_time_ns, m.ros_msg) for m in read_ros2_messages(str(path))]


def same(a, b):
    return a == b or (math.isnan(a) and math.isnan(b))


def number(cell):
    return float(cell)


def diagnostics_values(msg):
    """{key: value} of the filter's status in a DiagnosticArray, with its level and message."""
    (status,) = [s for s in msg.status if s.name == FILTER]
    level = status.level[0] if isinstance(status.level, bytes) else int(status.level)
    return level, status.message, {kv.key: kv.value for kv in status.values}


@pytest.mark.parametrize("read", [ours, rosbags, mcap_ros2], ids=["ours", "rosbags", "mcap-ros2"])
def test_every_reader_gives_the_csv_values_with_the_node_stamps(out, rows, read):
    messages = read(out / "estimates.mcap")
    by_topic = {}
    for topic, log_time, msg in messages:
        by_topic.setdefault(topic, []).append((log_time, msg))
    assert sorted(by_topic) == [
        "/diagnostics",
        "/estimate/coefficient_sigmas",
        "/estimate/coefficients",
        "/estimate/converged",
        "/estimate/ratio_sigmas",
        "/estimate/ratios",
        "/estimate/state",
    ]
    params = load_params(*(str(ROOT / "config" / f) for f in ("table1.yaml", "estimator.yaml")))
    frame, cna = read_node_settings(params).frame_id, params["known.cn_alpha"]
    fields = {  # topic -> (message -> its values, the csv columns they are)
        "/estimate/coefficients": (lambda m: (m.vector.x, m.vector.y, m.vector.z), ("cl", "cm_alpha", None)),
        "/estimate/coefficient_sigmas": (lambda m: (m.vector.x, m.vector.y), ("cl_sigma", "cm_alpha_sigma")),
        "/estimate/ratios": (lambda m: (m.vector.x,), ("cx_ratio",)),
        "/estimate/ratio_sigmas": (
            lambda m: (m.vector.x, m.vector.y, m.vector.z),
            ("cx_ratio_sigma", "cl_ratio_sigma", "cm_alpha_ratio_sigma"),
        ),
        "/estimate/state": (
            lambda m: (
                *(getattr(m.twist.twist.linear, a) for a in "xyz"),
                *(getattr(m.twist.twist.angular, a) for a in "xyz"),
            ),
            ("u", "v", "w", "p", "q", "r"),
        ),
    }
    for topic, (values, columns) in fields.items():
        got = by_topic[topic]
        assert len(got) == len(rows), topic
        for (log_time, msg), row in zip(got, rows):
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            assert stamp == log_time == int(row["stamp_ns"]), topic
            assert msg.header.frame_id == frame
            for v, c in zip(values(msg), columns):
                want = cna if c is None else number(row[c])
                assert same(v, want), (topic, c, row["stamp_ns"], v, want)
    for (_, msg), row in zip(by_topic["/estimate/ratios"], rows):  # the filter's ratios; the csv's over CN_alpha
        assert msg.vector.y == pytest.approx(number(row["cl_ratio"]), rel=1e-12, abs=1e-15)
        assert msg.vector.z == pytest.approx(number(row["cm_alpha_ratio"]), rel=1e-12)
    for _, msg in by_topic["/estimate/state"][: len(rows)]:  # the estimate's covariance, 6x6
        assert len(msg.twist.covariance) == 36 and all(c == c for c in msg.twist.covariance)
    # converged: False at the start, then at each change, logged at the estimate that changed it
    flags = [(int(r["stamp_ns"]), r["converged"] == "1") for r in rows]
    changes = [flags[0][:1] + (False,)] + [f for p, f in itertools.pairwise(flags) if f[1] != p[1]]
    if flags[0][1]:
        changes.insert(1, flags[0])
    assert [(t, bool(m.data)) for t, m in by_topic["/estimate/converged"]] == changes
    assert any(f for _, f in changes), "a run that never converged checks only half of this"
    diagnostics = by_topic["/diagnostics"]
    assert len(diagnostics) == len(rows)
    for (log_time, msg), row in zip(diagnostics, rows):
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == log_time == int(row["stamp_ns"])
        level, message, values = diagnostics_values(msg)
        assert (cli.LEVEL_NAMES[level], message) == (row["level"], row["message"])
        assert float(values["nis mean"]) == number(row["nis_mean"])
        assert float(values["nis limit"]) == number(row["nis_limit"])
        assert float(values["cm_alpha"]) == number(row["cm_alpha"])
        assert int(values["state jumps"]) == int(row["state_jumps"])


# --- the Foxglove layout ------------------------------------------------------------------------


def script_topics(layout):
    """(inputs, outputs) of the layout's user scripts, as their sources declare them."""
    inputs, outputs = set(), set()
    for node in layout.get("userNodes", {}).values():
        source = node["sourceCode"]
        inputs |= set(re.findall(r'"(/[^"]+)"', re.search(r"inputs\s*=\s*\[([^\]]*)\]", source).group(1)))
        outputs.add(re.search(r'output\s*=\s*"(/[^"]+)"', source).group(1))
    return inputs, outputs


def resolve(msg, path):
    """The value at a Foxglove message path after its topic: fields, and ``[:]{key=="v"}`` filters
    of a sequence (the one element whose field ``key`` is "v"). A KeyError if it names nothing."""
    for part in re.findall(r'[A-Za-z_][A-Za-z0-9_]*(?:\[:\]\{[A-Za-z_]+=="[^"]*"\})?', path):
        name, _, rest = part.partition("[:]")
        msg = getattr(msg, name)
        if rest:
            key, value = re.fullmatch(r'\{([A-Za-z_]+)=="([^"]*)"\}', rest).groups()
            found = [item for item in msg if getattr(item, key) == value]
            if len(found) != 1:
                raise KeyError(f"{path}: {len(found)} elements with {key} == {value!r}")
            msg = found[0]
    return msg


def test_the_layout_plots_only_what_the_two_bags_hold(out):
    layout = json.loads(LAYOUT.read_text(encoding="utf-8"))
    firsts = {}
    for bag in (GROUP1, out / "estimates.mcap"):
        for topic, _, msg in ours(bag):
            firsts.setdefault(topic, msg)
    inputs, outputs = script_topics(layout)
    assert inputs and inputs <= set(firsts), inputs - set(firsts)
    panels = {k: v for k, v in layout["configById"].items() if k.startswith("Plot!")}
    assert {"Plot!cmalpha", "Plot!nis", "Plot!rates"} <= set(panels)
    for panel in panels.values():
        for series in panel["paths"]:
            topic, _, path = series["value"].partition(".")
            if topic in outputs:
                continue
            assert topic in firsts, f"{series['value']}: no topic {topic} in either bag"
            value = resolve(firsts[topic], path)
            assert isinstance(value, (float, str)) and not isinstance(value, bool), series["value"]
            float(value)  # a string is a number as Foxglove's plot reads it (+value)
    # every panel is placed in the layout tree
    placed, stack = set(), [layout["layout"]]
    while stack:
        node = stack.pop()
        if isinstance(node, str):
            placed.add(node)
        else:
            stack += [node["first"], node["second"]]
    assert set(layout["configById"]) == placed


# --- batch --------------------------------------------------------------------------------------


def test_batch_writes_each_bags_estimates_as_estimate_does(out, tmp_path, capsys):
    other = tmp_path / "elsewhere" / GROUP1.name  # bags of one name are kept apart by their row
    shutil.copytree(GROUP1.with_name("table2_group2"), other)
    assert cli.main(["batch", str(GROUP1), str(other), "--workers", "0", "--out", str(tmp_path / "out")]) == 0
    capsys.readouterr()
    written = tmp_path / "out" / "estimates"
    assert sorted(p.name for p in written.iterdir()) == ["1_table2_group1.mcap", "2_table2_group1.mcap"]
    assert ours(written / "1_table2_group1.mcap") == ours(out / "estimates.mcap")
    assert ours(written / "2_table2_group1.mcap") != ours(out / "estimates.mcap")


def test_identify_writes_each_bags_estimates_as_estimate_does(out, tmp_path, capsys):
    cli.main(["identify", str(GROUP1), "--out", str(tmp_path / "id")])  # its fit's verdict is not the point
    capsys.readouterr()
    assert ours(tmp_path / "id" / "table2_group1_estimates.mcap") == ours(out / "estimates.mcap")


# --- item 5: the node's outputs recorded live are estimates.mcap --------------------------------

STAMPED = (
    "/estimate/state",
    "/estimate/coefficients",
    "/estimate/coefficient_sigmas",
    "/estimate/ratios",
    "/estimate/ratio_sigmas",
)


def equal(a, b):
    """Decoded messages field by field (never their bytes: CDR padding is uninitialised); NaN equals NaN."""
    if hasattr(a, "get_fields_and_field_types"):
        return type(a) is type(b) and all(equal(getattr(a, f), getattr(b, f)) for f in a.get_fields_and_field_types())
    if isinstance(a, float):
        return same(a, b)
    if not isinstance(a, (str, bytes)) and hasattr(a, "__len__"):
        return len(a) == len(b) and all(equal(x, y) for x, y in zip(a, b))
    return a == b


def test_the_node_recorded_live_gives_estimates_mcap(out):
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from ros_fixtures import RELIABLE, Graph, Recorder
    from test_player import player_node, wait_done

    from reentry_estimator import estimates_bag as eb
    from reentry_estimator.messages import convert
    from reentry_estimator.nodes.estimator import EstimatorNode

    offline = {}
    for topic, _, msg in ours(out / "estimates.mcap"):
        offline.setdefault(topic, []).append(msg)
    # converged and /diagnostics are latched (depth 1, transient local): a recorder's own depth
    # keeps every one published after it joined, the one before it too.
    kept = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    g = Graph()
    try:
        # The node as its executable names it (its name is in /diagnostics), on the player's /clock.
        est = g.node(EstimatorNode, node_name=eb.NODE, parameter_overrides=[Parameter("use_sim_time", value=True)])
        rec = g.node(Recorder, {t: type(offline[t][0]) for t in STAMPED}, qos=RELIABLE)
        latched = g.node(
            Recorder, {eb.CONVERGED: convert.Bool, eb.DIAGNOSTICS: convert.DiagnosticArray}, name="latched", qos=kept
        )
        outs = [
            est.pub_state,
            est.pub_coefficients,
            est.pub_coefficient_sigmas,
            est.pub_ratios,
            est.pub_ratio_sigmas,
            est.pub_converged,
            est.pub_diagnostics,
        ]
        g.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in outs), 10.0, "the recorders")
        player = player_node(g, GROUP1, clock_subscribers=1, rate=0.0, wait_for_subscribers=2)
        wait_done(g, player)
        n = len(offline[eb.STATE])
        last_t = diagnostics_values(offline[eb.DIAGNOSTICS][-1])[2]["t s"]
        g.spin_until(
            lambda: (
                all(rec.count(t) >= n for t in STAMPED)
                and any(diagnostics_values(m)[2].get("t s") == last_t for m in latched.msgs[eb.DIAGNOSTICS])
            ),
            30.0,
            lambda: f"{n} estimates on each topic and the last one's /diagnostics ({[rec.count(t) for t in STAMPED]})",
        )
        g.spin_for(0.05)  # anything extra shows up in the counts
        live = {**rec.msgs, **latched.msgs}
    finally:
        g.close()
    for topic in STAMPED:
        assert len(live[topic]) == n, topic
        bad = [i for i, (a, b) in enumerate(zip(live[topic], offline[topic])) if not equal(a, b)]
        assert not bad, f"{topic}: live differs from estimates.mcap at estimates {bad[:5]} of {n}"
    assert [m.data for m in live[eb.CONVERGED]] == [m.data for m in offline[eb.CONVERGED]]
    # /diagnostics comes at the node's period, not per estimate: its status after the last estimate
    # holds every value estimates.mcap's last has, equal.
    (final,) = [m for m in live[eb.DIAGNOSTICS] if diagnostics_values(m)[2].get("t s") == last_t][-1:]
    level, message, values = diagnostics_values(final)
    want_level, want_message, want = diagnostics_values(offline[eb.DIAGNOSTICS][-1])
    assert (level, message) == (want_level, want_message)
    assert {k: values.get(k) for k in want} == want
