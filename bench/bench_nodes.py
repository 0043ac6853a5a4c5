"""Benchmark: samples per second through the estimator node, against a pass-through node; the player.

Both graphs run in one process on one executor, the simulator unpaced (as fast as the graph
takes it): simulator -> estimator (ratio model, sim time, as deployed) and simulator -> a
node that only receives the same input topics. Each is timed from the first sample to the
last one consumed, several times; we print medians and spreads, the ratio of the two, the
real-time factor at Dt, and the difference of their times per sample: what the estimator
adds to the graph's cost (the ratio also moves with the simulator's cost, which both graphs
pay). SingleThreadedExecutor and EventsExecutor both, with the simulator publishing one
sample per tick (its default) and ten (``simulator.unpaced_burst``): with one, every sample
costs the graph a whole executor wait, which a SingleThreadedExecutor rebuilds in Python; with
ten, a wait serves ten samples, as both consumers drain their inputs (run.drain). Never asserts
on time.

Then the player: a bag of Table 1 flights (bench_bag's, 6 topics, 20004 messages) played by a
PlayerNode (SingleThreadedExecutor, default qos_depth 1000), each run in a process of its own, to a
subscriber of every topic in another process (reliable, as deep as the bag so that its own queue
drops nothing, draining; across processes, where an acknowledgement takes a round trip through the
transport, as it does not between nodes of one process): delivered messages/s from the first
message sent to the last one received, median (min-max), at ``--rate 100`` (behind its schedule
from the start, so it sends as fast as it can in one callback) and unpaced (one message a tick),
for the player as its executable runs (waiting for acknowledgements, its Fast DDS profile), the
same without the profile (Fast DDS's 3 s heartbeat), and the old player (``_acknowledged`` always
true; here only), interleaved; their ratios; and what the subscriber lacked when it did not get
everything (counted after a 10 s grace).

    .venv/bin/python bench/bench_nodes.py [--repeats N] [--duration S] [--parts graph player]
                                          [--player-repeats N]
"""

import argparse
import itertools
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.logging import LoggingSeverity, set_logger_level
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from reentry_estimator.core.case import read_estimator
from reentry_estimator.core.estimator import required_inputs
from reentry_estimator.core.params import load_params
from reentry_estimator.messages import convert
from reentry_estimator.nodes.estimator import EstimatorNode
from reentry_estimator.nodes.player import PlayerNode, use_player_profile
from reentry_estimator.nodes.run import drain
from reentry_estimator.nodes.simulator import SimulatorNode

REPO = Path(__file__).resolve().parent.parent
# The inputs the estimator node subscribes to with its default configuration (the flight form).
INPUTS = required_inputs(
    read_estimator(load_params(REPO / "config" / "table1.yaml", REPO / "config" / "estimator.yaml"))
)


class PassThrough(Node):
    """Receives what the estimator receives (its default inputs; or ``topics``, {topic: type}), and
    does nothing with it."""

    def __init__(self, topics=None, depth=1000, **kwargs):
        super().__init__("pass_through", **kwargs)
        qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        self.count = 0
        self.inputs = {}
        topics = topics or {convert.INPUTS[name][0]: convert.INPUTS[name][1] for name in INPUTS}
        for topic, kind in topics.items():
            self.inputs[topic] = self.create_subscription(kind, topic, self._on_message(topic), qos)

    def _on_message(self, name):
        def callback(msg):  # the estimator drains its inputs (run.drain): so does this
            self.count += 1 + sum(1 for _ in drain(self.inputs[name]))

        return callback

    def consumed(self):
        return self.count // len(self.inputs)


def run_graph(executor_class, consumer, duration, domain_id, burst=1):
    """Seconds for the whole flight to be consumed, and the number of samples."""
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    overrides = [
        Parameter("sampling.duration", value=duration),
        Parameter("simulator.rate_factor", value=0.0),
        Parameter("simulator.wait_for_subscribers", value=len(INPUTS)),
        Parameter("simulator.unpaced_burst", value=burst),
    ]
    sim = SimulatorNode(context=ctx, parameter_overrides=overrides)
    if consumer == "estimator":
        node = EstimatorNode(
            context=ctx,
            parameter_overrides=[Parameter("use_sim_time", value=True), Parameter("sampling.duration", value=duration)],
        )
        consumed = lambda: node.assembler.counts["samples"]  # noqa: E731
    else:
        node = PassThrough(context=ctx)
        consumed = node.consumed
    executor = executor_class(context=ctx)
    executor.add_node(sim)
    executor.add_node(node)
    n = len(sim.samples)
    start = None
    deadline = time.monotonic() + 120.0
    try:
        while consumed() < n and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
            if start is None and sim.k > 0:
                start = time.perf_counter()
        if consumed() < n:
            raise RuntimeError(f"{consumer}: only {consumed()} of {n} samples consumed in 120 s")
        elapsed = time.perf_counter() - start
    finally:
        executor.shutdown()
        sim.destroy_node()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    return elapsed, n


PLAYED = {"/" + name: cls for name, cls in convert.FLIGHT_TOPICS.items()}


def subscriber_main(expected, domain_id):
    """The other process: a PassThrough of every played topic; prints 'done' once it has
    ``expected`` messages, or its count when its stdin closes."""
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = PassThrough(PLAYED, depth=expected, context=ctx)  # so its own queue drops nothing
    closed = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), closed.set()), daemon=True).start()
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    while node.count < expected and not closed.is_set():
        executor.spin_once(timeout_sec=0.05)
    print("done" if node.count >= expected else f"got {node.count}", flush=True)


class Unguarded(PlayerNode):
    """The player as it was: it never waits for acknowledgements (for this comparison only)."""

    def _acknowledged(self, topic):
        return True


def run_player(bag, total, rate, guarded, domain_id):
    """(seconds from the first message sent to the last received by the other process, or None;
    messages it lacked)."""
    child = subprocess.Popen(
        [sys.executable, __file__, "--subscriber", str(total), "--domain", str(domain_id)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    said = []
    reader = threading.Thread(
        target=lambda: said.extend((line.strip(), time.monotonic()) for line in child.stdout), daemon=True
    )
    reader.start()
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    set_logger_level("player", LoggingSeverity.WARN)  # its 'waiting ...' lines, one per stall
    player = (PlayerNode if guarded else Unguarded)(
        context=ctx,
        parameter_overrides=[
            Parameter("player.bag", value=str(bag)),
            Parameter("player.rate", value=rate),
            Parameter("player.wait_for_topics", value=list(PLAYED)),
            Parameter("player.clock", value=False),
        ],
    )
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(player)
    deadline = time.monotonic() + 120.0
    try:
        while not player.done.done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
        if not player.done.done() or player.failed:
            raise RuntimeError(f"player: {player.count} of {total} sent; {player.failed or 'not done in 120 s'}")
        grace = time.monotonic() + 10.0
        while not said and time.monotonic() < grace:  # the executor still serves repairs
            executor.spin_once(timeout_sec=0.01)
    finally:
        child.stdin.close()
        child.wait(30.0)
        reader.join(5.0)
        executor.shutdown()
        player.destroy_node()
        rclpy.shutdown(context=ctx)
    line, at = said[0]
    start = player.wall0 * 1e-9  # steady time of the first message: CLOCK_MONOTONIC, as time.monotonic
    return (at - start, 0) if line == "done" else (None, total - int(line.split()[1]))


MODES = {"waits": "waits for acks", "waits, 3 s": "  same, Fast DDS's 3 s heartbeat", "old": "old (no wait)"}


def player_child(mode, bag, total, rate, domain_id):
    """One run in a process of its own (the heartbeat is set per process, at its first rclpy.init):
    'waits' as the player executable runs, 'waits, 3 s' without its Fast DDS profile, 'old' neither."""
    if mode == "waits":
        use_player_profile()
    print(json.dumps(run_player(bag, total, rate, mode != "old", domain_id)))


def bench_player(repeats, domain_id, size=20_000):
    from bench_bag import flights, write_bag

    with tempfile.TemporaryDirectory(prefix="bench_nodes_") as tmp:
        bag = Path(tmp) / "flights"
        total = write_bag(bag, flights(8), size, "zstd")
        print(
            f"\nPlayer -> a subscriber in another process, {total} messages (6 topics), qos_depth 1000, "
            f"delivered messages/s: median (min-max)"
        )
        for rate in (100.0, 0.0):
            runs = {mode: [] for mode in MODES}
            for _, mode in itertools.product(range(repeats), MODES):
                child = subprocess.run(
                    [
                        sys.executable,
                        __file__,
                        "--player-run",
                        mode,
                        str(bag),
                        str(total),
                        str(rate),
                        "--domain",
                        str(domain_id),
                    ],
                    capture_output=True,
                    text=True,
                )
                if child.returncode:
                    raise RuntimeError(f"player run ({mode}, rate {rate:g}) failed:\n{child.stderr[-3000:]}")
                runs[mode].append(json.loads(child.stdout.splitlines()[-1]))
            print(f"  --rate {rate:g}{' (unpaced)' if not rate else ''}:")
            med = {}
            for mode, label in MODES.items():
                rates = [total / t for t, _ in runs[mode] if t]
                lost = [n for _, n in runs[mode] if n]
                med[mode] = statistics.median(rates) if rates else float("nan")
                text = f"{med[mode]:8.0f}/s ({min(rates):.0f}-{max(rates):.0f})" if rates else "      none complete"
                print(
                    f"    {label:<33} {text}   {len(rates)} of {repeats} runs complete"
                    + (f"; messages lacking in the others: {lost}" if lost else "")
                )
            print(
                f"    waits / old: {med['waits'] / med['old']:.2f}; with the 3 s heartbeat: "
                f"{med['waits, 3 s'] / med['old']:.2f}"
            )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--repeats", type=int, default=5, help="runs per graph configuration (the median and range are reported)"
    )
    parser.add_argument("--duration", type=float, default=10.0, help="flight seconds per run")
    parser.add_argument(
        "--bursts",
        type=int,
        nargs="+",
        default=[1, 10],
        help="simulator.unpaced_burst values: samples published per simulator tick",
    )
    parser.add_argument(
        "--parts",
        nargs="+",
        choices=("graph", "player"),
        default=["graph", "player"],
        help="what to measure: the estimator graph, the player, or both",
    )
    parser.add_argument(
        "--player-repeats", type=int, default=3, help="runs per player configuration (each starts two processes)"
    )
    parser.add_argument("--subscriber", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--player-run", nargs=4, metavar=("MODE", "BAG", "TOTAL", "RATE"), help=argparse.SUPPRESS)
    parser.add_argument("--domain", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    domain = args.domain or int(os.environ.get("ROS_DOMAIN_ID", "0")) or 232
    if args.subscriber:
        return subscriber_main(args.subscriber, domain)
    if args.player_run:
        mode, bag, total, rate = args.player_run
        return player_child(mode, bag, int(total), float(rate), domain)
    if "graph" in args.parts:
        bench_graph(args.repeats, args.duration, args.bursts, domain)
    if "player" in args.parts:
        bench_player(args.player_repeats, domain)


def bench_graph(repeats, duration, bursts, domain):
    dt = 0.02
    print(
        f"Samples per second, simulator unpaced, {duration:g} s flights (Dt = {dt} s), "
        f"{repeats} runs each: median (min-max)"
    )
    for executor_class, burst in itertools.product((SingleThreadedExecutor, EventsExecutor), bursts):
        rates = {}
        for consumer in ("pass-through", "estimator"):
            runs = [run_graph(executor_class, consumer, duration, domain, burst) for _ in range(repeats)]
            rates[consumer] = [n / t for t, n in runs]
        med = {k: statistics.median(v) for k, v in rates.items()}
        print(f"  {executor_class.__name__}, simulator.unpaced_burst {burst}:")
        for k, v in rates.items():
            print(f"    {k:<13} {med[k]:8.0f}/s ({min(v):.0f}-{max(v):.0f})   {med[k] * dt:6.1f} x real time")
        print(
            f"    estimator / pass-through: {med['estimator'] / med['pass-through']:.2f}"
            f"   (targets: >= 0.60, and >= 50 x real time)"
        )
        print(f"    the estimator's own cost: {1e6 / med['estimator'] - 1e6 / med['pass-through']:.0f} us per sample")


if __name__ == "__main__":
    main()
