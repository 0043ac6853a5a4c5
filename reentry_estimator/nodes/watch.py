"""``reentry-estimator watch [--namespace NS]``: the live estimates and health in a terminal.

For the pip set-up, which has no ``ros2 topic echo``: one line per change of what an
estimator says, as a compact table: the sample time, Cl and Cm_alpha with their sigmas, the
convergence flag and the /diagnostics level and message. Estimates are shown at most every
``--period`` s of data time (the first and any that change the flag always); a level change
always prints. Late joiners see the history the estimator keeps (its outputs are transient local).
"""

import sys
import time

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from . import convert

LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
HEADER = f"{'t s':>8} {'Cl':>10} {'+-':>8} {'Cm_alpha':>10} {'+-':>8} {'conv':>4}  {'level':<5} message"


class Watch(Node):
    """Joins coefficients and sigmas by stamp; ``emit(line)`` gets each line of the table."""

    def __init__(self, namespace="", period=0.1, emit=print, **kwargs):
        super().__init__("estimate_watch", **kwargs)
        ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
        self.namespace, self.period_ns, self.emit = ns, int(period * 1e9), emit
        history = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.create_subscription(convert.Vector3Stamped, f"{ns}/estimate/coefficients",
                                 lambda m: self._on_vector("c", m), history)
        self.create_subscription(convert.Vector3Stamped, f"{ns}/estimate/coefficient_sigmas",
                                 lambda m: self._on_vector("s", m), history)
        self.create_subscription(convert.DiagnosticArray, "/diagnostics", self._on_diagnostics,
                                 QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.pending = {}            # stamp -> {"c": vector, "s": vector}
        self.level, self.message, self.converged = None, "", None
        self.last_shown = None       # stamp of the last estimate shown
        self.lines = 0
        self.emit(HEADER)

    def _on_vector(self, kind, msg):
        stamp = convert.from_time(msg.header.stamp)
        entry = self.pending.setdefault(stamp, {})
        entry[kind] = msg.vector
        if len(entry) == 2:
            del self.pending[stamp]
            self._estimate(stamp, entry["c"], entry["s"])

    def _estimate(self, stamp, c, s):
        due = self.last_shown is None or stamp - self.last_shown >= self.period_ns
        if due:
            self.last_shown = stamp
            self._line(stamp * 1e-9, c, s)

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if not status.hardware_id.startswith(self.namespace + "/"):
                continue
            level = status.level[0] if isinstance(status.level, (bytes, bytearray)) else int(status.level)
            values = {kv.key: kv.value for kv in status.values}
            converged = values.get("converged") == "True"
            if (level, status.message, converged) != (self.level, self.message, self.converged):
                self.level, self.message, self.converged = level, status.message, converged
                self._line(float(values["t s"]) if "t s" in values else None, None, None, values)

    def _line(self, t, c, s, values=None):
        if c is None and values and "cl" in values:
            cl, cma = float(values["cl"]), float(values["cm_alpha"])
            scl, scma = float(values["cl sigma"]), float(values["cm_alpha sigma"])
        elif c is not None:
            cl, cma, scl, scma = c.x, c.y, s.x, s.y
        else:
            cl = cma = scl = scma = float("nan")
        when = "-" if t is None else f"{t:.3f}"
        conv = "-" if self.converged is None else ("yes" if self.converged else "no")
        level = LEVELS.get(self.level, "-")
        self.emit(f"{when:>8} {cl:>10.4g} {scl:>8.2g} {cma:>10.6g} {scma:>8.2g} {conv:>4}  {level:<5} {self.message}")
        self.lines += 1


def run(args):
    """The ``watch`` command (cli.py): 0 after ``--count`` lines, 1 on ``--timeout``; on SIGINT or
    SIGTERM one line and 130 / 143, as the node executables."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from ..executables import handle_signals, hold_signals, interrupted, interruption, received
    from .run import new_executor, release
    handle_signals()
    graph, signum = [], None
    try:
        rclpy.init()
        node = Watch.__new__(Watch)         # recorded before it is built: destroyed if cut short
        graph.append(node)
        node.__init__(args.namespace, args.period, lambda line: print(line, flush=True))
        executor = new_executor(graph)
        executor.add_node(node)
        seen, since = node.lines, time.monotonic()
        while args.count is None or node.lines < args.count:
            executor.spin_once(timeout_sec=0.1)
            if node.lines != seen:
                seen, since = node.lines, time.monotonic()
            elif args.timeout is not None and time.monotonic() - since >= args.timeout:
                print(f"watch: nothing from '{node.namespace or '/'}' for {args.timeout:g} s", file=sys.stderr)
                return 1
        return 0
    except KeyboardInterrupt as error:
        signum = interruption(error)
    except ExternalShutdownException:
        signum = received[0] if received else None
    finally:
        hold_signals()
        release(graph)
    return interrupted("watch", signum) if signum else 0
