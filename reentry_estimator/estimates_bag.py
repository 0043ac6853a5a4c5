"""The estimator node's outputs, written offline as a rosbag2 MCAP bag (``estimate --out``'s estimates.mcap).

Opened beside the input bag in Foxglove or PlotJuggler, inputs and estimates share one time axis:
every estimate is written on the node's own topics, with the node's types, QoS, frame and message
builders (messages/convert.py), its header stamp the sample's stamp as the node publishes it, and its
log time the same stamp (the time a recorder of the replay, on /clock, would give it).

Two outputs cannot be reproduced exactly offline, and are written as follows:

* ``estimate/converged`` (a Bool, no stamp): as the node publishes it, False when the filter starts
  and again at every change, logged at the stamp of the estimate that changed it (the first
  False at the run's first estimate);
* ``/diagnostics``: the node publishes it every ``diagnostics.period`` of wall time and on a change
  of level, which depends on how fast the replay ran. Here one DiagnosticArray per estimate,
  stamped with it: the filter's status (level and message by the same verdict, core/health.py)
  with what the estimate and the offline run know (every parameter, eps, NIS, the counts of
  state jumps and rejected samples); the input counters and the inputs' staleness, which are the
  node's wall-clock view of its subscriptions, are not there.
"""

from .bag.qos import OfferedQos
from .bag.writer import BagWriter
from .core.estimator import IMPLAUSIBLE, OUTLIER
from .messages import convert, topics

NODE = "estimator"  # the node's name; its outputs are relative to its namespace, here /
STATE, COEFFICIENTS, COEFFICIENT_SIGMAS, RATIOS, RATIO_SIGMAS, CONVERGED, DIAGNOSTICS = map(
    topics.resolve_topic,
    (
        topics.STATE,
        topics.COEFFICIENTS,
        topics.COEFFICIENT_SIGMAS,
        topics.RATIOS,
        topics.RATIO_SIGMAS,
        topics.CONVERGED,
        topics.DIAGNOSTICS,
    ),
)


class EstimatesBag:
    """A bag of the node's outputs being written: ``add(run, estimate, status)`` is an offline sink
    (offline.estimate_bag), ``close()`` finishes it. ``frame_id`` and ``depth``: the node's
    estimator_node.frame_id and qos_depth; ``cn_alpha``: the filter's (estimate/coefficients' z).
    The file is made at the first estimate: a bag without one leaves nothing behind.
    """

    def __init__(self, path, frame_id, depth, cn_alpha):
        self.path, self.frame_id, self.depth, self.cn_alpha = path, frame_id, depth, cn_alpha
        self.writer = None
        self.run = None
        self.converged = None

    def _open(self):
        self.writer = BagWriter(self.path)
        # The node's output QoS: reliable, transient local, its depth; the latched ones depth 1.
        history = OfferedQos(depth=self.depth, durability="transient_local")
        latched = OfferedQos(depth=1, durability="transient_local")
        for topic, cls, qos in (
            (STATE, convert.TwistWithCovarianceStamped, history),
            *((t, convert.Vector3Stamped, history) for t in (COEFFICIENTS, COEFFICIENT_SIGMAS, RATIOS, RATIO_SIGMAS)),
            (CONVERGED, convert.Bool, latched),
            (DIAGNOSTICS, convert.DiagnosticArray, latched),
        ):
            self.writer.add_topic(topic, convert.type_name(cls), qos)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        if self.writer is not None:
            self.writer.close()

    def add(self, run, e, status):
        """Every output of one Estimate and its offline Status, as the node's ``_publish`` builds them."""
        if self.writer is None:
            self._open()
        stamp, frame, write = e.stamp, self.frame_id, self.writer.write
        if run != self.run:  # a new filter: the node publishes False as it starts one
            self.run, self.converged = run, None
            self._converged(False, stamp)
        write(STATE, convert.state_message(stamp, frame, e.state, e.P[:6, :6].flatten()), stamp)
        write(COEFFICIENTS, convert.vector_message(stamp, frame, *e.coefficients, self.cn_alpha), stamp)
        write(COEFFICIENT_SIGMAS, convert.vector_message(stamp, frame, *e.coefficient_sigmas, 0.0), stamp)
        ratios, ratio_sigmas = convert.ratio_vectors(e)
        write(RATIOS, convert.vector_message(stamp, frame, *ratios), stamp)
        write(RATIO_SIGMAS, convert.vector_message(stamp, frame, *ratio_sigmas), stamp)
        self._converged(e.converged, stamp)
        items = [
            ("state jumps", status.jumps),
            (f"rejected {IMPLAUSIBLE}", status.rejected[0]),
            (f"rejected {OUTLIER}", status.rejected[1]),
            *convert.parameter_items(e),
            ("eps cm_alpha", e.eps[1]),
            ("convergence index", e.convergence_index),
            ("converged", e.converged),
            *convert.consistency_items(e),
        ]
        write(
            DIAGNOSTICS,
            convert.diagnostics_message(
                stamp, f"{NODE}: aerodynamic estimator", f"/{NODE}", status.level, status.message, items
            ),
            stamp,
        )

    def _converged(self, flag, stamp):
        if flag != self.converged:
            self.writer.write(CONVERGED, convert.Bool(data=flag), stamp)
            self.converged = flag
