"""Benchmark: samples per second through the estimator node, against a pass-through node.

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

    .venv/bin/python bench/bench_nodes.py [--repeats N] [--duration S]
"""

import argparse
import itertools
import os
import statistics
import sys
import time
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from reentry_estimator.core.case import read_estimator  # noqa: E402
from reentry_estimator.core.estimator import required_inputs  # noqa: E402
from reentry_estimator.core.params import load_params  # noqa: E402
from reentry_estimator.nodes import convert  # noqa: E402
from reentry_estimator.nodes.estimator import EstimatorNode  # noqa: E402
from reentry_estimator.nodes.run import drain  # noqa: E402
from reentry_estimator.nodes.simulator import SimulatorNode  # noqa: E402


REPO = Path(__file__).resolve().parent.parent
# The inputs the estimator node subscribes to with its default configuration (the flight form).
INPUTS = required_inputs(read_estimator(load_params(REPO / "config" / "table1.yaml",
                                                    REPO / "config" / "estimator.yaml")))


class PassThrough(Node):
    """Receives what the estimator receives (its default inputs), and does nothing with it."""

    def __init__(self, **kwargs):
        super().__init__("pass_through", **kwargs)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.count = 0
        self.inputs = {}
        for name in INPUTS:
            topic, kind, _ = convert.INPUTS[name]
            self.inputs[name] = self.create_subscription(kind, topic, self._on_message(name), qos)

    def _on_message(self, name):
        def callback(msg):        # the estimator drains its inputs (run.drain): so does this
            self.count += 1 + sum(1 for _ in drain(self.inputs[name]))
        return callback

    def consumed(self):
        return self.count // len(INPUTS)


def run_graph(executor_class, consumer, duration, domain_id, burst=1):
    """Seconds for the whole flight to be consumed, and the number of samples."""
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    overrides = [Parameter("sampling.duration", value=duration), Parameter("simulator.rate_factor", value=0.0),
                 Parameter("simulator.wait_for_subscribers", value=len(INPUTS)),
                 Parameter("simulator.unpaced_burst", value=burst)]
    sim = SimulatorNode(context=ctx, parameter_overrides=overrides)
    if consumer == "estimator":
        node = EstimatorNode(context=ctx, parameter_overrides=[Parameter("use_sim_time", value=True),
                                                               Parameter("sampling.duration", value=duration)])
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


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="runs per configuration (the median and range are reported)")
    parser.add_argument("--duration", type=float, default=10.0, help="flight seconds per run")
    parser.add_argument("--bursts", type=int, nargs="+", default=[1, 10],
                        help="simulator.unpaced_burst values: samples published per simulator tick")
    args = parser.parse_args()
    domain = int(os.environ.get("ROS_DOMAIN_ID", "0")) or 232
    dt = 0.02
    print(f"Samples per second, simulator unpaced, {args.duration:g} s flights (Dt = {dt} s), "
          f"{args.repeats} runs each: median (min-max)")
    for executor_class, burst in itertools.product((SingleThreadedExecutor, EventsExecutor), args.bursts):
        rates = {}
        for consumer in ("pass-through", "estimator"):
            runs = [run_graph(executor_class, consumer, args.duration, domain, burst) for _ in range(args.repeats)]
            rates[consumer] = [n / t for t, n in runs]
        med = {k: statistics.median(v) for k, v in rates.items()}
        print(f"  {executor_class.__name__}, simulator.unpaced_burst {burst}:")
        for k, v in rates.items():
            print(f"    {k:<13} {med[k]:8.0f}/s ({min(v):.0f}-{max(v):.0f})   {med[k] * dt:6.1f} x real time")
        print(f"    estimator / pass-through: {med['estimator'] / med['pass-through']:.2f}"
              f"   (targets: >= 0.60, and >= 50 x real time)")
        print(f"    the estimator's own cost: {1e6 / med['estimator'] - 1e6 / med['pass-through']:.0f} us per sample")


if __name__ == "__main__":
    main()
