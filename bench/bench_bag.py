"""Benchmark: messages per second and peak memory of estimation from a bag, against a bare read.

Bags are made by script in a temporary folder (MCAP, zstd chunks, as ``reentry-estimator
simulate`` writes them): the 2 s Table 1 flight (101 samples x 6 topics), simulated with noise
seeds 1..8 (``--flights``; distinct data, so chunks compress as a real recording's would, not
as a repeated one's), written in turn over and over as a recording of a looping simulator
would hold them: log time (the receive time the bag is ordered, read and played by) goes on,
header stamps go back to the flight's start at each repetition. The estimator therefore
resets at each repetition, and each run is a Table 1 estimate (the first, seed 1, is the
``simulate`` command's flight: checked below). Stamps that went on instead would restart the
flight's state under a filter that believes it knows it: the innovations grow repetition after
repetition (mean NIS about 24 in the first, thousands by the fifth) and the node reports the
filter diverged, which is no workload to measure.

For each bag size, each measurement runs in a fresh Python process (so its peak memory is its
own), interleaved over the repeats, timed from opening the bag to the last message:

* bare read: ``BagReader.messages()`` over every message, raw CDR, nothing decoded;
* offline estimation: ``offline.estimate_bag`` with the default config (flight form, ratio
  model, inputs /imu and /velocity), the compiled filter loaded with the imports (its load from
  the cache is start-up, measured by bench/startup.py, not estimation);
* the same keeping every estimate in memory (``keep=True``, as a caller that wants the whole
  history in Python would): what grows with the bag is then the history, not the pipeline.

Printed: messages/s, median (min-max) over the repeats (one run for bags over 100k messages),
the ratio to the bare read of the same bag; samples/s of estimation (a sample: one IMU message
and its velocity), median (min-max), beside the bare read's (the bag's samples over its read
time) and their ratio; and the peak RSS of the process with its rise
over the process's RSS right after its imports (what the work itself takes); then the peak
memory of the largest bag over the smallest. Last, player -> estimator through the graph (one process,
EventsExecutor, player unpaced with wait_for_subscribers, one message a tick and ten
(``player.unpaced_burst``), estimator on sim time) on the smallest bag, messages/s beside its
bare read. Never asserts on time.

    .venv/bin/python bench/bench_bag.py [--sizes N ...] [--quick] [--graph-sizes N ...] [--repeats N]
"""

import argparse
import itertools
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

TOPICS_PER_SAMPLE = 6  # convert.FLIGHT_TOPICS
SINGLE_RUN_ABOVE = 100_000  # messages: bigger bags are measured once
KINDS = {"read": "bare read (raw CDR)", "estimate": "offline.estimate_bag", "keep": "  same, every estimate kept"}


# Memory. A child's ru_maxrss is no use here: Linux keeps the high-water mark across execve,
# so a process forked from this one (80 MiB with rclpy and numpy) reports at least that. The
# kernel's per-address-space figures are read instead: VmRSS (now) and VmHWM (peak), the
# latter reset after the imports (clear_refs 5) so that what the work itself reaches shows.


def _status():
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            fields = dict(line.split(":", 1) for line in f if ":" in line)
        return {k: int(fields[k].split()[0]) / 1024 for k in ("VmRSS", "VmHWM")}  # kB -> MiB
    except (OSError, KeyError, ValueError):  # no procfs: the best there is
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        return {"VmRSS": peak, "VmHWM": peak}


def memory_mark():
    """After the imports: RSS now and the peak so far; then the peak is reset if the kernel lets us."""
    s = _status()
    try:
        with open("/proc/self/clear_refs", "w", encoding="ascii") as f:
            f.write("5")
        reset = True
    except OSError:
        reset = False
    return dict(base=s["VmRSS"], import_peak=s["VmHWM"], reset=reset)


def memory_result(mark):
    """Peak RSS of the process and how far the work took it above the RSS after the imports."""
    work_peak = _status()["VmHWM"]
    return dict(peak=max(mark["import_peak"], work_peak), rise=work_peak - mark["base"], reset=mark["reset"])


# The measurements, each in its own process (``--child KIND BAG``): one JSON line on stdout.


def child_read(bag):
    from reentry_estimator.bag.reader import BagReader

    mark = memory_mark()
    start = time.perf_counter()
    n = 0
    with BagReader(bag) as reader:
        for _ in reader.messages():
            n += 1
        samples = reader.topics["/imu"].message_count
    return dict(elapsed=time.perf_counter() - start, messages=n, samples=samples, mark=mark)


def _config():
    from reentry_estimator.core.assembler import read_assembler
    from reentry_estimator.core.case import read_estimator
    from reentry_estimator.core.params import load_params
    from reentry_estimator.share import config_dir

    params = load_params(config_dir() / "table1.yaml", config_dir() / "estimator.yaml")
    return read_estimator(params), read_assembler(params)


def child_estimate(bag, keep=False):
    from reentry_estimator import offline
    from reentry_estimator.bag.reader import BagReader
    from reentry_estimator.core import kernels

    if kernels.wanted():
        from reentry_estimator.core.kernels import ekf  # noqa: F401 (loaded as an import is)
    cfg, input_cfg = _config()
    with BagReader(bag) as reader:
        n = reader.message_count
    mark = memory_mark()
    start = time.perf_counter()
    result = offline.estimate_bag(bag, cfg, input_cfg, keep=keep)
    elapsed = time.perf_counter() - start
    first = result.runs[0]
    return dict(
        elapsed=elapsed,
        messages=n,
        samples=result.counts["samples"],
        mark=mark,
        runs=len(result.runs),
        counts=result.counts,
        tf=first.tf,
        k=first.k,
        first_final=list(first.last.coefficients),
        final=list(result.runs[-1].last.coefficients),
    )


def child_graph(bag, domain_id, burst=1):
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.logging import LoggingSeverity, set_logger_level
    from rclpy.parameter import Parameter

    from reentry_estimator.bag.reader import BagReader
    from reentry_estimator.nodes.estimator import EstimatorNode
    from reentry_estimator.nodes.player import PlayerNode

    with BagReader(bag) as reader:
        total, n_samples = reader.message_count, reader.topics["/imu"].message_count
    mark = memory_mark()
    for name in ("player", "estimator"):  # one reset (two lines) per repetition otherwise
        set_logger_level(name, LoggingSeverity.WARN)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    est = EstimatorNode(context=ctx, parameter_overrides=[Parameter("use_sim_time", value=True)])
    inputs = len(est.assembler.required)
    player = PlayerNode(
        context=ctx,
        parameter_overrides=[
            Parameter("player.bag", value=str(bag)),
            Parameter("player.rate", value=0.0),
            Parameter("player.wait_for_subscribers", value=inputs),
            Parameter("player.unpaced_burst", value=burst),
        ],
    )
    executor = EventsExecutor(context=ctx)
    executor.add_node(player)
    executor.add_node(est)
    counts = est.assembler.counts  # kept across resets
    start = end = None
    deadline = time.monotonic() + max(60.0, total / 500)
    try:
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
            if start is None and player.count > 0:
                start = time.perf_counter()
            if counts["samples"] >= n_samples and player.count >= total:
                end = time.perf_counter()
                break
        if end is None or player.failed:
            raise RuntimeError(
                f"graph: {player.count} of {total} messages played, {counts['samples']} of "
                f"{n_samples} samples consumed{'; ' + player.failed if player.failed else ''}"
            )
        final = list(est.estimate.coefficients)
    finally:
        executor.shutdown()
        player.destroy_node()
        est.destroy_node()
        rclpy.shutdown(context=ctx)
    return dict(
        elapsed=end - start, messages=total, mark=mark, samples=counts["samples"], resets=counts["resets"], final=final
    )


def run_child(kind, bag, domain_id):
    command = [sys.executable, __file__, "--child", kind, str(bag), "--domain", str(domain_id)]
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{kind} on {bag} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def child_main(kind, bag, domain_id):
    if kind == "read":
        result = child_read(bag)
    elif kind == "estimate":
        result = child_estimate(bag)
    elif kind == "keep":
        result = child_estimate(bag, keep=True)
    elif kind.startswith("graph"):  # graph, or graph-N: player.unpaced_burst N
        result = child_graph(bag, domain_id, int(kind.partition("-")[2] or 1))
    else:
        raise SystemExit(f"unknown kind {kind!r}")
    result.update(memory_result(result.pop("mark")))
    print(json.dumps(result))


# The bags.


def flights(count):
    """``count`` Table 1 flights (noise seeds 1..count), each [(stamp, [(topic, CDR bytes)] * 6)]."""
    from rclpy.serialization import serialize_message

    from reentry_estimator.core.case import read_case
    from reentry_estimator.core.estimator import flight_samples
    from reentry_estimator.core.params import load_params
    from reentry_estimator.core.truth import simulate
    from reentry_estimator.messages import convert
    from reentry_estimator.share import config_dir

    params = load_params(config_dir() / "table1.yaml")
    out = []
    for seed in range(1, count + 1):
        flight = simulate(read_case({**params, "noise.seed": seed}))
        samples = flight_samples(flight)
        out.append(
            [
                (
                    s.stamp,
                    [("/" + t, serialize_message(m)) for t, m in convert.flight_messages(flight, samples, k).items()],
                )
                for k, s in enumerate(samples)
            ]
        )
    return out


def write_bag(path, flights_, size, compression):
    """About ``size`` messages (whole samples): the flights in turn, log time going on."""
    from reentry_estimator.bag.writer import BagWriter
    from reentry_estimator.messages import convert

    rows = flights_[0]
    period = rows[-1][0] - rows[0][0] + (rows[1][0] - rows[0][0])  # a repetition's log time span
    n_samples = math.ceil(size / TOPICS_PER_SAMPLE)
    with BagWriter(path, compression=compression) as bag:
        for topic, cls in convert.FLIGHT_TOPICS.items():
            bag.add_topic("/" + topic, convert.type_name(cls))
        for i in range(n_samples):
            repetition, k = divmod(i, len(rows))
            stamp, messages = flights_[repetition % len(flights_)][k]
            log_time = repetition * period + stamp
            for topic, data in messages:
                bag.write(topic, data, log_time)
        return bag.message_count


# The report.


def rates(results, per="messages"):
    return [r[per] / r["elapsed"] for r in results]


def rate_text(values):
    med = statistics.median(values)
    spread = f"({min(values):.0f}-{max(values):.0f})" if len(values) > 1 else "(1 run)"
    return med, f"{med:9.0f}/s {spread:<15}"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", help="bag sizes, messages (default 10000 1000000)")
    parser.add_argument("--quick", action="store_true", help="sizes 10000 and 100000")
    parser.add_argument(
        "--graph-sizes", type=int, nargs="*", help="bags to play through the graph (default: the smallest; none: skip)"
    )
    parser.add_argument("--repeats", type=int, default=3, help=f"runs per bag of up to {SINGLE_RUN_ABOVE} messages")
    parser.add_argument(
        "--flights", type=int, default=8, help="distinct flights (noise seeds 1..N) the bags cycle through"
    )
    parser.add_argument("--compression", choices=("none", "zstd", "lz4"), default="zstd")
    parser.add_argument("--child", nargs=2, metavar=("KIND", "BAG"), help=argparse.SUPPRESS)
    parser.add_argument("--domain", type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    domain = args.domain if args.domain is not None else (int(os.environ.get("ROS_DOMAIN_ID", "0")) or 231)
    if args.child:
        return child_main(args.child[0], Path(args.child[1]), domain)

    sizes = sorted(set(args.sizes or ([10_000, 100_000] if args.quick else [10_000, 1_000_000])))
    graph_sizes = sorted(set(args.graph_sizes if args.graph_sizes is not None else sizes[:1]))
    sizes = sorted(set(sizes) | set(graph_sizes))
    clock0 = time.perf_counter()
    flights_ = flights(args.flights)
    rows = flights_[0]
    dt = rows[1][0] - rows[0][0]
    per_flight = len(rows) * TOPICS_PER_SAMPLE
    with tempfile.TemporaryDirectory(prefix="bench_bag_") as tmp:
        bags, counts = {}, {}
        print(
            f"Bags: {args.flights} Table 1 flights ({(rows[-1][0] - rows[0][0]) * 1e-9:g} s, {per_flight} messages, "
            f"noise seeds 1-{args.flights}) in turn, log time going on,\nheader stamps back at each "
            f"repetition; MCAP, {args.compression} chunks"
        )
        for size in sizes:
            bags[size] = Path(tmp) / f"bag_{size}"
            start = time.perf_counter()
            counts[size] = write_bag(bags[size], flights_, size, args.compression)
            took = time.perf_counter() - start
            mib = sum(f.stat().st_size for f in bags[size].iterdir()) / 2**20
            print(
                f"  {counts[size]:>9} messages ({counts[size] / per_flight:6.1f} flights): {mib:7.1f} MiB, "
                f"written in {took:5.1f} s ({took / counts[size] * 1e6:.1f} us/message)"
            )

        results = {}
        for size in sizes:
            repeats = args.repeats if counts[size] <= SINGLE_RUN_ABOVE else 1
            runs = {kind: [] for kind in KINDS}
            for _ in range(repeats):
                for kind in KINDS:
                    runs[kind].append(run_child(kind, bags[size], domain))
            results[size] = runs
        print(
            f"\nMessages per second from opening the bag to its last message, median (min-max) over "
            f"{args.repeats} runs (1 above {SINGLE_RUN_ABOVE} messages), each in a fresh process; "
            f"peak RSS of that process, and (+) its rise over the process after its imports"
            + (
                ""
                if results[sizes[0]]["read"][0]["reset"]
                else " (peak not resettable here: the rise includes the imports' own peak)"
            )
            + ":"
        )
        for size in sizes:
            runs = results[size]
            base_rate = statistics.median(rates(runs["read"]))
            print(f"  {counts[size]} messages:")
            for kind, label in KINDS.items():
                med, text = rate_text(rates(runs[kind]))
                peak = max(r["peak"] for r in runs[kind])
                rise = max(r["rise"] for r in runs[kind])
                print(
                    f"    {label:<27} {text} {1e6 / med:6.1f} us/msg  x{med / base_rate:.3f} of bare read   "
                    f"peak {peak:6.1f} MiB (+{rise:6.1f})"
                )
            read_samples = statistics.median(rates(runs["read"], "samples"))
            print(f"    samples per second (bare read: {read_samples:.0f}/s, the bag's samples over its read time):")
            for kind in ("estimate", "keep"):
                med, text = rate_text(rates(runs[kind], "samples"))
                print(
                    f"    {KINDS[kind]:<27} {text} {1e6 / med:6.1f} us/sample  x{med / read_samples:.3f} of bare read"
                )
            e = runs["estimate"][0]
            c = e["counts"]
            dropped = c["incomplete"] + c["old"] + c["duplicate"] + c["nonfinite"]
            print(
                f"    {e['runs']} runs, samples {c['samples']}, dropped {dropped}; "
                f"run 1 (seed 1): Tf {e['tf']:.3f} s (k = {e['k']}), final Cm_alpha {e['first_final'][1]:.6f}"
            )
        if len(sizes) > 1:
            small, big = sizes[0], sizes[-1]
            print(
                f"  peak memory, {counts[big]} over {counts[small]} messages "
                f"(x{counts[big] / counts[small]:.0f} the messages):"
            )
            for kind, label in KINDS.items():
                peak = [max(r["peak"] for r in results[s][kind]) for s in (small, big)]
                rise = [max(r["rise"] for r in results[s][kind]) for s in (small, big)]
                print(
                    f"    {label.strip():<27} peak x{peak[1] / peak[0]:.2f}   rise over imports "
                    f"{rise[0]:.1f} -> {rise[1]:.1f} MiB"
                )

        if graph_sizes:
            print(
                "\nPlayer -> estimator through the graph (one process, EventsExecutor, player unpaced, "
                "estimator on sim time),\nfrom the first message published to the last sample consumed:"
            )
        for size, burst in itertools.product(graph_sizes, (1, 10)):
            repeats = args.repeats if counts[size] <= SINGLE_RUN_ABOVE else 1
            runs = [run_child(f"graph-{burst}", bags[size], domain) for _ in range(repeats)]
            base_rate = statistics.median(rates(results[size]["read"]))
            med, text = rate_text(rates(runs))
            g = runs[0]
            offline_final = results[size]["estimate"][0]["final"]
            same = g["final"] == offline_final  # the same arithmetic on the same messages: bit for bit
            print(
                f"  {counts[size]} messages, player.unpaced_burst {burst}: {text} {1e6 / med:6.1f} us/msg  "
                f"x{med / base_rate:.3f} of bare read "
                f"({base_rate:.0f}/s)   peak {max(r['peak'] for r in runs):6.1f} MiB "
                f"(+{max(r['rise'] for r in runs):5.1f})"
            )
            print(
                f"    {med / TOPICS_PER_SAMPLE * dt * 1e-9:.1f} x real time; samples {g['samples']}, resets "
                f"{g['resets']}; last estimate {'equals' if same else 'DIFFERS from'} offline's "
                f"(Cm_alpha {g['final'][1]:.6f} vs {offline_final[1]:.6f})"
            )
    print(f"\n(total {time.perf_counter() - clock0:.0f} s)")


if __name__ == "__main__":
    main()
