"""``reentry-estimator watch [--namespace NS]``: the live estimates and health in a terminal.

For the pip set-up, which has no ``ros2 topic echo``: a compact table of what an estimator
says, in the order it said it: the sample time (the stamp, s), the ratios Cx/CN_alpha,
Cl/CN_alpha and Cm_alpha/CN_alpha (with its sigma), Cm_alpha with its sigma ('-' for what
the filter does not estimate), the convergence flag and the level of its health. Estimates
are shown at most every ``--period`` s of data time, the last one before the data end always;
a change of level, message or of the parameters not identified is a line of its own, with the
message and the parameters not identified, at the estimate it was published after.

A /diagnostics status belongs to the newest estimate the estimator had published (its values
are that estimate's, exactly), which may still be on its way on the estimate topics: it is held
until that estimate has arrived, and the estimates that came before it are shown first. So the
lines are in the order the estimator published them, each estimate line with the health
published before it (none yet: '-'), whichever topic the executor serves first, and for late
joiners too (the estimator's outputs are transient local: the history it keeps, then its
latched status). The inputs' STALE status marks the end of the data: the final estimate, then
the STALE line.
"""

import math
import sys
import time

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from ..core.health import LEVEL_NAMES, OK, STALE
from ..messages import convert, topics

HEADER = (
    f"{'t s':>8} {'Cx/CNa':>10} {'Cl/CNa':>10} {'Cma/CNa':>10} {'+-':>8} {'Cm_alpha':>10} {'+-':>8} "
    f"{'conv':>4}  {'level':<5} message"
)
TOPICS = {"c": topics.COEFFICIENTS, "s": topics.COEFFICIENT_SIGMAS, "r": topics.RATIOS, "rs": topics.RATIO_SIGMAS}
# The /diagnostics values that tell which estimate a status is of: Cm_alpha's ratio and its sigma,
# exactly as estimate/ratios and estimate/ratio_sigmas carry them (z).
KEYS = ("cm_alpha ratio", "cm_alpha ratio sigma")
QUIET_FLUSH = 2.0  # s without a status after which the command shows what it holds (an estimator gone, or
#                     its /diagnostics not heard: a live one publishes one every diagnostics.period, 1 s)


def _cell(value, width, spec):
    return f"{'-' if math.isnan(value) else format(value, spec):>{width}}"


def _same(a, b):
    """Equal floats, NaN equal to NaN (a diverged filter's status still finds its estimate)."""
    return a == b or (math.isnan(a) and math.isnan(b))


class Watch(Node):
    """Joins the estimate topics by stamp; ``emit(line)`` gets each line of the table."""

    def __init__(self, namespace="", period=0.1, emit=print, **kwargs):
        super().__init__("estimate_watch", **kwargs)
        ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
        self.namespace, self.period_ns, self.emit = ns, int(period * 1e9), emit
        history = QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        for kind, topic in TOPICS.items():
            self.create_subscription(
                convert.Vector3Stamped, f"{ns}/{topic}", lambda m, kind=kind: self._on_vector(kind, m), history
            )
        self.create_subscription(
            convert.DiagnosticArray,
            topics.DIAGNOSTICS,
            self._on_diagnostics,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL),
        )
        self.pending = {}  # stamp -> {kind of TOPICS: vector}, until every topic has it
        self.arrived = []  # (stamp, numbers) of the whole estimates not yet shown or passed
        self.held = []  # statuses waiting for their estimate: (kind, level, message, values)
        self.level, self.message, self.converged, self.unidentified = None, "", None, ()
        self.shown_level = None  # the level of the newest status of an estimate (the estimate lines')
        self.inputs_level = None
        self.last = None  # (stamp, numbers, shown) of the newest estimate passed
        self.last_shown = None  # stamp of the last estimate shown
        self.lines = 0
        self.statuses = 0  # statuses of this estimator taken
        self.emit(HEADER)

    def _on_vector(self, kind, msg):
        stamp = convert.from_time(msg.header.stamp)
        entry = self.pending.setdefault(stamp, {})
        entry[kind] = msg.vector
        if len(entry) == len(TOPICS):
            del self.pending[stamp]
            c, s, r, rs = (entry[k] for k in TOPICS)
            self.arrived.append((stamp, (r.x, r.y, r.z, rs.z, c.y, s.y)))
            self._release()

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.hardware_id.rpartition("/")[0] != self.namespace:
                continue  # another node's, or a node's in another namespace
            level = status.level[0] if isinstance(status.level, (bytes, bytearray)) else int(status.level)
            kind = "inputs" if status.name.endswith(convert.INPUTS_STATUS) else "filter"
            self.statuses += 1
            self.held.append((kind, level, status.message, {kv.key: kv.value for kv in status.values}))
        self._release()

    def _release(self, everything=False):
        """Show, in order, every held status whose estimate has arrived, the estimates before it
        first; ``everything``: the rest too, each status where its estimate is, else after all."""
        while self.held:
            kind, level, message, values = self.held[0]
            if kind == "filter":
                at = self._find(values)
                if at is None and not everything:
                    if not any(self._find(v) is not None for k, _, _, v in self.held[1:] if k == "filter"):
                        return  # its estimate is still on its way
                    at = -1  # a later one's has come: its own will not (shown already)
                self._pass(len(self.arrived) - 1 if at is None else at)
            self.held.pop(0)
            if kind == "inputs":
                self._inputs(level, message)
            else:
                self._filter(level, message, values)
        if everything:
            self._pass(len(self.arrived) - 1)

    def flush(self):
        """Show all that is held, in order: for the command when no status has come for a while (an
        estimator gone, whose last estimates no status will follow, or its /diagnostics not heard)."""
        self._release(everything=True)

    def _find(self, values):
        """The index in ``arrived`` of the newest estimate that /diagnostics ``values`` are of (a
        status of no estimate: after all that came); -1 for the newest one already passed; None if
        it has not arrived."""
        if "t s" not in values:
            return len(self.arrived) - 1
        key = tuple(float(values.get(k, "nan")) for k in KEYS)
        for i in range(len(self.arrived) - 1, -1, -1):
            if all(map(_same, self.arrived[i][1][2:4], key)):
                return i
        return -1 if self.last is not None and all(map(_same, self.last[1][2:4], key)) else None

    def _pass(self, at):
        """The estimates in ``arrived`` up to index ``at``, in order."""
        for stamp, numbers in self.arrived[: at + 1]:
            self._estimate(stamp, numbers)
        del self.arrived[: at + 1]

    def _estimate(self, stamp, numbers):
        """An estimate passed in order: a line if ``--period`` of data time has passed since the
        last one shown (or the stamps went back: a new run)."""
        due = self.last_shown is None or not 0 <= stamp - self.last_shown < self.period_ns
        if due:
            self.last_shown = stamp
            self._line(stamp * 1e-9, numbers, level=self.shown_level)
        self.last = (stamp, numbers, due)

    def _filter(self, level, message, values):
        of_estimate = "t s" in values
        converged = values.get("converged") == "True" if of_estimate else None
        names = values.get("parameters", "")
        unidentified = tuple(n for n in names.split(", ") if values.get(f"{n} identified") == "not identified")
        self.shown_level = level if of_estimate else None
        if (level, message, converged, unidentified) == (self.level, self.message, self.converged, self.unidentified):
            return
        self.level, self.message, self.converged, self.unidentified = level, message, converged, unidentified
        if unidentified and level != OK:  # an OK message names them itself
            message += f" (not identified: {', '.join(unidentified)})"
        if of_estimate and self.last is not None:
            self._line(self.last[0] * 1e-9, self.last[1], message, level)
        else:
            self._line(None, (math.nan,) * 6, message, level)

    def _inputs(self, level, message):
        """The inputs' own status: a line when they turn STALE (after the final estimate, shown
        whatever the period) and when they come back; the filter's verdict left as it stands."""
        if level == self.inputs_level:
            return
        if level == STALE and self.last is not None and not self.last[2]:
            stamp, numbers, _ = self.last
            self.last_shown, self.last = stamp, (stamp, numbers, True)
            self._line(stamp * 1e-9, numbers, level=self.shown_level)
        if self.inputs_level is not None or level != OK:
            self._line(None, (math.nan,) * 6, message, level)
        self.inputs_level = level

    def _line(self, t, numbers, message="", level=None):
        """One line: (Cx/CNa, Cl/CNa, Cma/CNa, its sigma, Cm_alpha, its sigma) at ``t``, at ``level``."""
        when = "-" if t is None else f"{t:.3f}"
        conv = "-" if self.converged is None else ("yes" if self.converged else "no")
        rx, ry, rz, srz, cma, scma = numbers
        cells = (
            _cell(rx, 10, ".4g"),
            _cell(ry, 10, ".4g"),
            _cell(rz, 10, ".6g"),
            _cell(srz, 8, ".2g"),
            _cell(cma, 10, ".6g"),
            _cell(scma, 8, ".2g"),
        )
        line = f"{when:>8} {' '.join(cells)} {conv:>4}  {LEVEL_NAMES.get(level, '-'):<5} {message}"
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
        node = Watch.__new__(Watch)  # recorded before it is built: destroyed if cut short
        graph.append(node)
        node.__init__(args.namespace, args.period, lambda line: print(line, flush=True))
        executor = new_executor(graph)
        executor.add_node(node)
        seen, since = node.lines, time.monotonic()
        statuses, quiet = node.statuses, since
        while args.count is None or node.lines < args.count:
            executor.spin_once(timeout_sec=0.1)
            if node.statuses != statuses:
                statuses, quiet = node.statuses, time.monotonic()
            elif time.monotonic() - quiet >= QUIET_FLUSH and (node.arrived or node.held):
                node.flush()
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
        if not received:  # a real failure: its traceback is wanted
            raise
        signum = received[0]  # something shut down under a call, on the signal
    finally:
        hold_signals()
        release(graph)
    return interrupted("watch", signum) if signum else 0
