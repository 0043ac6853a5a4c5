"""``ros2 run reentry_estimator flight``: the Table 1 flight through the nodes, in three processes.

Starts the ``simulator`` and two ``estimator`` processes (ratio model in ``/ratio``, K-model in
``/kelsey``, both on sim time), found the way ``ros2 run`` finds them, and watches their
estimates from this process until each has published one per sample interval of the flight.
It then prints each model's estimates against the truth (the flight's own parameters) and
its convergence time beside the paper's Table 2, group 1, and with ``--json`` writes them to
a file. Everything talks over DDS on this machine only.
"""

import argparse
import itertools
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from ..core.case import read_case, read_estimator
from ..core.estimator import required_inputs
from ..core.paper import REFERENCE_TABLE2
from ..core.parameters import MODELS
from ..core.params import ParameterError, load_params
from ..executables import (
    deferred_signals,
    find_executable,
    handle_signals,
    hold_signals,
    interrupted,
    interruption,
    plain,
    received,
    say,
)
from ..messages import convert, topics
from ..share import config_dir
from .run import new_executor, release, split_ros_args

STALL = 3.0  # s without a new estimate, once the simulator is done: give up


class Watcher(Node):
    """Records the truth and every estimate the estimators publish."""

    def __init__(self):
        super().__init__("flight_watcher")
        qos = QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )  # the estimators' history too
        latched = QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        self.coefficients = {m: [] for m in MODELS}
        self.converged = dict.fromkeys(MODELS, False)
        self.diagnostics = {}
        for m in MODELS:
            self.create_subscription(
                convert.Vector3Stamped, f"/{m}/{topics.COEFFICIENTS}", lambda msg, m=m: self._on_estimate(m, msg), qos
            )
            self.create_subscription(
                convert.Bool,
                f"/{m}/{topics.CONVERGED}",
                lambda msg, m=m: self.converged.__setitem__(m, msg.data),
                latched,
            )
        # One reader for both estimators' latched diagnostics: deep enough that one writer's
        # message never pushes the other's out before it is taken.
        self.create_subscription(
            convert.DiagnosticArray,
            topics.DIAGNOSTICS,
            self._on_diagnostics,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL),
        )

    def _on_estimate(self, model, msg):
        self.coefficients[model].append((convert.from_time(msg.header.stamp), msg.vector.x, msg.vector.y))

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name.endswith(convert.INPUTS_STATUS):
                continue
            model = status.name.split(":")[0].replace("estimator_", "")
            self.diagnostics[model] = {kv.key: kv.value for kv in status.values} | {
                "level": status.level[0],
                "message": status.message,
            }

    def settle(self, executor, quiet=0.3, patience=10.0):
        """Spin ``quiet`` s for the latched flags and diagnostics, longer (up to ``patience``) until
        every estimator's diagnostics are those of its last estimate (their ``stamp ns``): an
        earlier one may say a parameter is not yet identified. Discovery can be slow on a loaded
        machine."""

        def complete(m):
            d = self.diagnostics.get(m)
            return (
                d is not None and bool(self.coefficients[m]) and d.get("stamp ns") == str(self.coefficients[m][-1][0])
            )

        start = time.monotonic()
        while time.monotonic() - start < quiet or (
            not all(complete(m) for m in MODELS) and time.monotonic() - start < patience
        ):
            executor.spin_once(timeout_sec=0.05)

    def subscribed(self):
        return all(self.count_publishers(f"/{m}/{topics.COEFFICIENTS}") for m in MODELS)

    def result(self, model):
        series, diag = self.coefficients[model], self.diagnostics.get(model, {})
        tf = float(diag["Tf s"]) if diag.get("Tf s") else None
        out = {
            "model": model,
            "samples": len(series),
            "converged": self.converged[model],
            "Tf_s": tf,
            "k": int(diag["k"]) if diag.get("k") else None,
            "dropped": {k[8:]: int(v) for k, v in diag.items() if k.startswith("dropped ")},
            "diagnostics": diag.get("message"),
            "diagnostics_stamp_ns": int(diag["stamp ns"]) if diag.get("stamp ns") else None,
        }
        if series:
            t0 = series[0][0]
            final = series[-1]
            out |= {
                "Cl_final": final[1],
                "Cma_final": final[2],
                "first_stamp_ns": t0,
                "last_stamp_ns": final[0],
                "gaps_s": [
                    round((b[0] - a[0]) * 1e-9, 6)
                    for a, b in itertools.pairwise(series)
                    if b[0] - a[0] > 1.5 * (series[1][0] - series[0][0])
                ],
            }
            if tf is not None:
                dt = (series[1][0] - t0) if len(series) > 1 else 0
                at = min(series, key=lambda s: abs((s[0] - t0 + dt) * 1e-9 - tf))
                out |= {"Cl_at_convergence": at[1], "Cma_at_convergence": at[2]}
        return out


def json_problem(path):
    """Why ``--json path`` cannot be written (it is checked before the flight, not after), or None:
    it must be a file path (not a folder) in an existing, writable folder."""
    target = Path(path)
    folder = target.parent
    if target.is_dir():
        return "is a folder; give the path of a file"
    if target.exists() and not target.is_file():
        return "is not a regular file"
    if not folder.is_dir():
        return f"no folder {folder} to write it in"
    if not os.access(folder, os.W_OK | os.X_OK) or (target.exists() and not os.access(target, os.W_OK)):
        return "not writable"
    return None


def write_json(path, data):
    """``data`` to ``path`` whole or not at all: a temporary file beside it, renamed into place."""
    target = Path(path)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.partial")
    try:
        with open(tmp, "w", encoding="utf-8") as handle:
            json.dump(data, handle, indent=2)
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def start(name, args, env):
    return subprocess.Popen(
        [find_executable(name), "--ros-args", *args], env=env, stdin=subprocess.DEVNULL, start_new_session=True
    )


def stop(procs, timeout=5.0):
    """SIGTERM to each child still running, SIGKILL after ``timeout``; every one is reaped. SIGTERM,
    not SIGINT: a child still importing its modules dies quietly, where Ctrl-C prints a traceback."""
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + timeout
    for p in procs:
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def report(results, truth, form):
    lines = [
        f"Table 1 flight through the nodes (simulator -> estimators over DDS), the {form} form of the filter;",
        "the paper's columns are its Table 2, group 1 (its form and rule: 'reentry-estimator paper'):",
        f"{'model':<7} {'Tf s':>5} {'k':>4} | {'paper':>5} {'k':>3} | {'Cm_alpha':>9} {'/ true':>7}"
        f" {'Cl':>10} | {'paper':>7} | {'final Cma':>9}  diagnostics",
    ]
    for r in results:
        ref = REFERENCE_TABLE2[1][r["model"]]
        tf = "never" if r["Tf_s"] is None else f"{r['Tf_s']:.2f}"
        cma = r.get("Cma_at_convergence", r.get("Cma_final", float("nan")))
        cl = r.get("Cl_at_convergence", r.get("Cl_final", float("nan")))
        lines.append(
            f"{r['model']:<7} {tf:>5} {r['k'] or '-':>4} | {ref[0][0]:>5.2f} {ref[1][0]:>3} |"
            f" {cma:>9.4f} {cma / truth[1]:>7.4f} {cl:>10.2e} | {ref[4]:>7.3f} |"
            f" {r.get('Cma_final', float('nan')):>9.4f}  {r['diagnostics']}"
        )
    lines.append(f"truth: Cl = {truth[0]}, Cm_alpha = {truth[1]}, CN_alpha = {truth[2]}")
    return "\n".join(lines)


def main(argv=None):
    """0 on success, 1 if the flight failed, 2 on bad arguments; on SIGINT / SIGTERM at any moment
    the children are stopped first, then one line and 128 + the signal number (130 / 143)."""
    handle_signals()
    argv = list(sys.argv if argv is None else argv)
    own, ros = split_ros_args(argv)
    parser = argparse.ArgumentParser(prog="flight", description=plain(__doc__.splitlines()[0]))
    parser.add_argument("--rate-factor", type=float, default=1.0, help="1: real time; 0: unpaced")
    parser.add_argument(
        "--params-file", action="append", default=[], help="extra params file for all three nodes (repeatable)"
    )
    parser.add_argument(
        "--json",
        metavar="FILE",
        help="write the results to this file (its folder must exist; checked before the flight)",
    )
    parser.add_argument("--timeout", type=float, default=60.0, help="give up after this many seconds")
    procs, graph, signum = [], [], None
    try:
        args = parser.parse_args(own[1:])
        problem = args.json and json_problem(args.json)
        if problem:  # before the flight, not after it
            say(f"flight: error: --json {args.json}: {problem}")
            code = 2
        else:
            code = fly(args, own[:1] + ros, procs, graph)
    except KeyboardInterrupt as error:
        signum = interruption(error)
    except ParameterError as error:  # a params file that cannot be read or used
        say(f"flight: error: {error}")
        code = 2
    except Exception:
        if not received:
            raise
        signum = received[0]  # rclpy shut the context down under a call
    finally:
        hold_signals()  # the children must be stopped, whatever comes
        stop(procs)
        release(graph)  # the executor, then the watcher
    if signum or received:  # the last line, after the children's
        return interrupted("flight", signum or received[0])
    return code


def fly(args, rcl_args, procs, graph):
    """The flight; every child started is in ``procs`` and the watcher's graph in ``graph``
    (for main to clean up, even when interrupted half-way)."""
    params = load_params(config_dir() / "table1.yaml", config_dir() / "estimator.yaml", *args.params_file)
    case, cfg = read_case(params), read_estimator(params)
    # The simulator waits for every input subscription of both estimators (their form decides which).
    subscriptions = sum(len(required_inputs(replace(cfg, model=m))) for m in MODELS)
    env = dict(os.environ)
    files = [a for f in args.params_file for a in ("--params-file", f)]
    remaps = [a for t, _, _ in convert.INPUTS.values() for a in ("-r", f"{t}:=/{t}")]  # each estimator reads /imu, ...
    rclpy.init(args=rcl_args)
    watcher = Watcher.__new__(Watcher)  # recorded before it is built: destroyed if cut short
    graph.append(watcher)
    watcher.__init__()
    executor = new_executor(graph)
    executor.add_node(watcher)
    for m in MODELS:
        with deferred_signals():  # never a child started but not in procs
            procs.append(
                start(
                    "estimator",
                    [
                        *files,
                        "-r",
                        f"__node:=estimator_{m}",
                        "-r",
                        f"__ns:=/{m}",
                        *remaps,
                        "-p",
                        f"estimator.model:={m}",
                        "-p",
                        "use_sim_time:=true",
                    ],
                    env,
                )
            )
    deadline = time.monotonic() + args.timeout
    while not watcher.subscribed() and time.monotonic() < deadline:  # hear the estimators first
        executor.spin_once(timeout_sec=0.05)
    with deferred_signals():
        procs.append(
            start(
                "simulator",
                [
                    *files,
                    "-p",
                    f"simulator.rate_factor:={args.rate_factor}",
                    "-p",
                    f"simulator.wait_for_subscribers:={subscriptions}",
                    "-p",
                    "simulator.start_delay:=0.5",
                ],
                env,
            )
        )
    expected = round(case.duration / case.dt)  # one estimate per sample interval
    progress, last_progress = None, time.monotonic()
    while min(len(c) for c in watcher.coefficients.values()) < expected:
        counts = {m: len(c) for m, c in watcher.coefficients.items()}
        if tuple(counts.values()) != progress:
            progress, last_progress = tuple(counts.values()), time.monotonic()
        if procs[-1].poll() is not None and time.monotonic() - last_progress > STALL:
            # The flight is over and no more estimates come: samples were dropped (counted
            # in the diagnostics); report what there is, if every estimator said something.
            print(f"flight: {counts} of {expected} estimates; see 'dropped' below", file=sys.stderr)
            if not all(counts.values()):
                return 1
            break
        if time.monotonic() > deadline:
            print(f"flight: gave up after {args.timeout} s with {counts} of {expected} estimates", file=sys.stderr)
            return 1
        executor.spin_once(timeout_sec=0.05)
    watcher.settle(executor)
    for p, name in zip(procs, ("estimator_ratio", "estimator_kelsey", "simulator")):
        if p.poll() not in (None, 0):
            print(f"flight: {name} exited with {p.returncode}", file=sys.stderr)
            return 1
    results = [watcher.result(m) for m in MODELS]
    truth = (case.aero.cl, case.aero.cm_alpha, case.aero.cn_alpha)
    print(report(results, truth, cfg.form))
    if args.json:
        try:
            write_json(args.json, {"truth": truth, "results": results})
        except OSError as error:  # checked before the flight, but the disk may fill
            say(f"flight: error: --json {args.json}: {error.strerror or error}")
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
