"""``reentry-estimator watch [--namespace NS]``: the live estimates and health in a terminal.

For the pip set-up, which has no ``ros2 topic echo``: one line per change of what an
estimator says, as a compact table: the sample time, the ratios Cx/CN_alpha, Cl/CN_alpha and
Cm_alpha/CN_alpha (with its sigma), Cm_alpha with its sigma ('-' for what the filter does not
estimate), the convergence flag and the /diagnostics level. Estimates are shown at most every
``--period`` s of data time; a change of level, message or of the parameters not identified
always prints, with the message and the parameters not identified (the message, long, only
there). Late joiners see the history the estimator keeps (its outputs are transient local).
"""

import math
import sys
import time

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from ..core.health import ERROR, OK, WARN
from . import convert

LEVELS = {OK: "OK", WARN: "WARN", ERROR: "ERROR", 3: "STALE"}
HEADER = (f"{'t s':>8} {'Cx/CNa':>10} {'Cl/CNa':>10} {'Cma/CNa':>10} {'+-':>8} {'Cm_alpha':>10} {'+-':>8} "
          f"{'conv':>4}  {'level':<5} message")
TOPICS = {"c": "coefficients", "s": "coefficient_sigmas", "r": "ratios", "rs": "ratio_sigmas"}   # estimate/*


def _cell(value, width, spec):
    return f"{'-' if math.isnan(value) else format(value, spec):>{width}}"


class Watch(Node):
    """Joins the estimate topics by stamp; ``emit(line)`` gets each line of the table."""

    def __init__(self, namespace="", period=0.1, emit=print, **kwargs):
        super().__init__("estimate_watch", **kwargs)
        ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
        self.namespace, self.period_ns, self.emit = ns, int(period * 1e9), emit
        history = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        for kind, topic in TOPICS.items():
            self.create_subscription(convert.Vector3Stamped, f"{ns}/estimate/{topic}",
                                     lambda m, kind=kind: self._on_vector(kind, m), history)
        self.create_subscription(convert.DiagnosticArray, "/diagnostics", self._on_diagnostics,
                                 QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.pending = {}            # stamp -> {kind of TOPICS: vector}
        self.level, self.message, self.converged, self.unidentified = None, "", None, ()
        self.inputs_level = None
        self.last_shown = None       # stamp of the last estimate shown
        self.lines = 0
        self.emit(HEADER)

    def _on_vector(self, kind, msg):
        stamp = convert.from_time(msg.header.stamp)
        entry = self.pending.setdefault(stamp, {})
        entry[kind] = msg.vector
        if len(entry) == len(TOPICS):
            del self.pending[stamp]
            due = self.last_shown is None or stamp - self.last_shown >= self.period_ns
            if due:
                self.last_shown = stamp
                c, s, r, rs = (entry[k] for k in TOPICS)
                self._line(stamp * 1e-9, (r.x, r.y, r.z, rs.z, c.y, s.y))

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if not status.hardware_id.startswith(self.namespace + "/"):
                continue
            level = status.level[0] if isinstance(status.level, (bytes, bytearray)) else int(status.level)
            if status.name.endswith(convert.INPUTS_STATUS):
                # The inputs' own status: a line when they turn STALE and when they come back,
                # the filter's verdict left as it stands.
                if level != self.inputs_level:
                    if self.inputs_level is not None or level != OK:
                        self._line(None, (math.nan,) * 6, status.message, level)
                    self.inputs_level = level
                continue
            values = {kv.key: kv.value for kv in status.values}
            converged = values.get("converged") == "True"
            names = values.get("parameters", "")
            unidentified = tuple(n for n in names.split(", ") if values.get(f"{n} identified") == "not identified")
            if (level, status.message, converged, unidentified) != \
                    (self.level, self.message, self.converged, self.unidentified):
                self.level, self.message, self.converged = level, status.message, converged
                self.unidentified = unidentified
                keys = ("cx ratio", "cl ratio", "cm_alpha ratio", "cm_alpha ratio sigma", "cm_alpha", "cm_alpha sigma")
                message = status.message
                if unidentified and level != OK:       # an OK message names them itself
                    message += f" (not identified: {', '.join(unidentified)})"
                self._line(float(values["t s"]) if "t s" in values else None,
                           tuple(float(values.get(k, "nan")) for k in keys), message)

    def _line(self, t, numbers, message="", level=None):
        """One line: (Cx/CNa, Cl/CNa, Cma/CNa, its sigma, Cm_alpha, its sigma) at ``t``, at the
        filter's level or ``level``."""
        when = "-" if t is None else f"{t:.3f}"
        conv = "-" if self.converged is None else ("yes" if self.converged else "no")
        rx, ry, rz, srz, cma, scma = numbers
        line = (f"{when:>8} {_cell(rx, 10, '.4g')} {_cell(ry, 10, '.4g')} {_cell(rz, 10, '.6g')} {_cell(srz, 8, '.2g')} "
                f"{_cell(cma, 10, '.6g')} {_cell(scma, 8, '.2g')} {conv:>4}  {LEVELS.get(self.level if level is None else level, '-'):<5} {message}")
        self.emit(line.rstrip())
        self.lines += 1


def run(args):
    """The ``watch`` command (cli.py): 0 after ``--count`` lines, 1 on ``--timeout``; on SIGINT or
    SIGTERM one line and 130 / 143, as the node executables."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    from ..executables import handle_signals, hold_signals, interrupted, interruption, received
    from .run import new_executor, release
    handle_signals()
    graph, signum = [], None
    try:
        # Without rclpy's signal handlers, which shut the context down at once, under whatever
        # call is running (an executor being built fails in rcl, with tracebacks from its
        # __del__): the signal is raised by ours, in this thread, held while an executor is built
        # (new_executor), within 0.1 s of the wait it interrupts.
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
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
    except Exception:
        if not received:         # a real failure: its traceback is wanted
            raise
        signum = received[0]     # something shut down under a call, on the signal
    finally:
        hold_signals()
        release(graph)
    return interrupted("watch", signum) if signum else 0
