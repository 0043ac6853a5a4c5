"""``ros2 run reentry_estimator estimator``: the ratio-model (or K-model) EKF as a ROS node.

Subscriptions only hand their messages, decoded from their raw bytes as offline and
converted, to the core's sample assembler (a callback takes all that waits on every input);
the timer callback, on the steady clock, takes every complete sample in stamp order and steps
the filter over them (``Estimator.run``: many samples a kernel call), then publishes each
estimate with its own stamp. What the filter sees therefore depends on the messages alone,
never on when they arrived or how fast the graph ran.

Parameters: every key of config/table1.yaml (vehicle.*, initial.*) and config/estimator.yaml
(known.*, estimator.*, estimator_node.*). A change at runtime is validated as a whole and
refused with the reason if invalid; filter settings then take effect at the next reset
(``~/reset``, or time jumping back), ``estimator_node.*`` settings at once. The model and the
QoS settings are fixed at start-up (the model decides which topics the node subscribes to).

At DEBUG it logs what became of every input (accepted, held, dropped and why) and of every
sample (used, with its NIS; rejected, with why; a state jump); off, those lines cost nothing.
"""

import functools
import heapq
import math
import sys

from rclpy.clock import Clock as RclClock
from rclpy.clock import ClockType
from rclpy.logging import LoggingSeverity
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from ..bag.errors import BagError
from ..bag.messages import decode_light
from ..core.assembler import ACCEPTED, HELD, RESET, STAMP, SampleAssembler, read_assembler
from ..core.case import read_estimator, read_node_settings
from ..core.convergence import CONVERGES_ON
from ..core.errors import FAILURES
from ..core.estimator import Estimator, required_inputs
from ..core.health import ERROR, STALE, Health, converged_message, inputs_status, verdict
from ..messages import convert, topics
from .parameters import declare_from_files, validating_callback
from .run import create_output, drain, run_node

FILES = ("table1.yaml", "estimator.yaml")
OWNED = ("known.", "estimator.", "estimator_node.")


def read_all(params):
    """Everything the node needs, validated; raises ParameterError naming the culprit."""
    return read_estimator(params), read_assembler(params), read_node_settings(params)


def _first(item):
    return item[0]


class EstimatorNode(Node):
    def __init__(self, node_name="estimator", **kwargs):
        super().__init__(node_name, automatically_declare_parameters_from_overrides=True, **kwargs)
        self.params = declare_from_files(self, FILES, read_all, OWNED, read_only=False)
        self.cfg, self.input_cfg, self.settings = read_all(self.params)
        s = self.settings
        reliability = ReliabilityPolicy.RELIABLE if s.qos_reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT
        qos_in = QoSProfile(depth=s.qos_depth, reliability=reliability)
        # Outputs keep their history for late joiners (a recorder or monitor started after us).
        qos_out = QoSProfile(
            depth=s.qos_depth, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        latched = QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        self.assembler = None
        self._rejected_logged = 0
        self._stamps_logged = 0  # inputs dropped 'stamp' already warned about
        self.start_filter()
        self.inputs, self.input_types = {}, {}  # by input name: its subscription; (topic, type, converter)
        for name in self.assembler.required:
            topic, kind, to_values = convert.INPUTS[name]
            if name == "velocity":
                kind, to_values = convert.VELOCITY_TYPES[s.velocity_type]
            self.input_types[name] = (topic, convert.type_name(kind), to_values)
            # Raw: the CDR bytes are decoded by bag/cdr as offline (messages.decode_light), to the
            # values rclpy's message objects would hold, without building those objects.
            self.inputs[name] = self.create_subscription(kind, topic, self._input_callback(name), qos_in, raw=True)
        pub = functools.partial(create_output, self)
        self.pub_state = pub(convert.TwistWithCovarianceStamped, topics.STATE, qos_out)
        self.pub_coefficients = pub(convert.Vector3Stamped, topics.COEFFICIENTS, qos_out)
        self.pub_coefficient_sigmas = pub(convert.Vector3Stamped, topics.COEFFICIENT_SIGMAS, qos_out)
        self.pub_ratios = pub(convert.Vector3Stamped, topics.RATIOS, qos_out)
        self.pub_ratio_sigmas = pub(convert.Vector3Stamped, topics.RATIO_SIGMAS, qos_out)
        self.pub_converged = pub(convert.Bool, topics.CONVERGED, latched)
        self.pub_diagnostics = pub(convert.DiagnosticArray, topics.DIAGNOSTICS, latched)  # the latest, for late joiners
        self._out = {
            "state": convert.TwistWithCovarianceStamped(),
            **{k: convert.Vector3Stamped() for k in ("c", "cs", "r", "rs")},
        }
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.add_on_set_parameters_callback(validating_callback(lambda: self.params, self._validate, self._accept))
        self.pending_change = False
        self.errors = 0
        self.starts = 0  # samples that started a filter (every other one handed out
        # gives an estimate, is rejected, or failed: errors)
        self.converged_sent = None
        self._publish_converged(False)
        # The timer and liveness run on the steady clock: under sim time the node clock stops with
        # the replay, and a stopped replay must still turn stale and keep /diagnostics coming.
        self.steady = RclClock(clock_type=ClockType.STEADY_TIME)
        self.last_sample_steady = None  # steady clock, ns: when the inputs count as stale
        self.undecodable = 0  # input messages whose bytes did not decode
        self.inputs_taken = 0  # inputs handed to the assembler, and that count at the
        self._inputs_at_tick = 0  # last timer tick: data still flowing?
        self._quiet_ticks = 0
        self.last_diagnostics = None  # steady clock, ns
        self.last_level = None
        self.timer = None
        self._start_timer(s.timer_period)
        self.get_logger().info(
            f"{self.cfg.model} model, inputs: {', '.join(convert.INPUTS[n][0] for n in self.assembler.required)}"
        )

    def _start_timer(self, period):
        """The filter runs in the timer callback, on the steady clock whatever the node's clock.

        Under sim time the node's clock is /clock, which stops when a replay ends (its last
        samples must still be processed, /diagnostics must go on) and runs as fast as the replay:
        a timer on it would tick for every period of data at any speed, its cost paid again every
        sample or two of an unpaced flight. On the steady clock a tick takes whatever has arrived
        in one period of wall time: a faster replay's samples in larger batches, at real time
        about one. Which tick takes a sample changes nothing in the estimates: samples are taken
        in stamp order, and each estimate is published with its own stamp.
        """
        if self.timer is not None:
            self.destroy_timer(self.timer)
        self.timer = self.create_timer(period, self._on_timer, clock=self.steady)

    # Filter life cycle.

    def start_filter(self, keep_inputs=False):
        """A fresh filter; a fresh assembler too unless ``keep_inputs`` (its counters carry on, as
        the filter's counts of rejected samples do)."""
        previous = getattr(self, "estimator", None)
        self.estimator = Estimator(self.cfg)
        if previous is not None:
            self.estimator.rejected = previous.rejected
            self.estimator.last_rejection = previous.last_rejection  # what the count's warning names
        self.health = Health()
        self.estimate = None
        if not keep_inputs:
            self._new_assembler()

    def _new_assembler(self):
        """A fresh assembler (its settings may have changed), the counters carried on; what the
        old one still held is counted as discarded (assembler.discard), so every input stays
        accounted for."""
        previous = self.assembler
        self.assembler = SampleAssembler(required_inputs(self.cfg), self.input_cfg)
        if previous is not None:
            previous.discard()
            self.assembler.counts = previous.counts
            self._log_stamp_drops(previous)

    def reset(self, why, keep_inputs=False):
        """Restart the filter from the configuration now in force.

        ``keep_inputs``: the inputs waiting in the assembler belong to the new run (time went
        back, or a step failed); otherwise (``~/reset``) they are discarded.
        """
        if self.pending_change:
            self.cfg, self.input_cfg, _ = read_all(self.params)
            self.pending_change = False
        self.start_filter(keep_inputs)
        self._publish_converged(False)
        self.get_logger().info(f"filter reset: {why}")

    def _on_reset(self, request, response):
        """Restart the dynamic states from the next sample, keeping the parameters' estimates and
        covariance (``estimator_node.reset_keeps_parameters``, and no parameter change pending);
        else restart the filter whole. Either way the inputs waiting are discarded and the next
        ones start a new run, whatever their stamps."""
        self.assembler.counts["resets"] += 1
        if self.settings.reset_keeps_parameters and not self.pending_change and self.cfg.form == "flight":
            self._new_assembler()
            self.estimator.reset_states()
            self.get_logger().info(
                "filter reset (~/reset): the states restart from the next sample, the parameters keep their estimates"
            )
            response.success, response.message = True, "states reset, parameters kept"
        else:
            self.reset("~/reset service called")
            response.success, response.message = True, "filter reset"
        return response

    def _validate(self, proposed):
        read_all(proposed)  # read-only parameters (the table's): rclpy refuses them before this

    def _accept(self, proposed):
        old = self.params
        self.params = proposed
        filter_keys = [k for k in proposed if not k.startswith("estimator_node.") and proposed[k] != old.get(k)]
        self.pending_change = self.pending_change or bool(filter_keys)
        s = read_node_settings(proposed)
        if s.timer_period != self.settings.timer_period:
            self._start_timer(s.timer_period)
        self.settings = s
        if filter_keys:
            self.get_logger().info(f"{', '.join(filter_keys)} changed: takes effect at the next reset")

    # Inputs.

    def _input_callback(self, name):
        def callback(data):
            # Every input's queue is taken now, not this message alone (a burst costs one wait:
            # run.drain), and the queues merged in the order the messages were received, as one
            # by one they would have been taken: one topic's burst must not run ahead of the
            # others' data (by the assembler's timeout, it would give their samples up). This
            # message comes first, as the executor took it first (its own receive time is not
            # given: rclpy's EventsExecutor fails on callbacks that take the message info).
            queues = []
            for n, sub in self.inputs.items():
                queue = [(i["received_timestamp"], d, n) for d, i in drain(sub)]
                queues.append([(-1, data, n)] + queue if n == name else queue)
            debug = self._debug  # asked once a callback, not once a message
            for _, d, n in heapq.merge(*queues, key=_first):
                self._take(n, d, debug)

        return callback

    def _take(self, name, data, debug=False):
        """One input message's bytes to the assembler; bytes that do not decode are logged, counted
        and left out. ``debug``: log its outcome at DEBUG."""
        topic, type_name, to_values = self.input_types[name]
        self.inputs_taken += 1
        try:
            stamp, vals, variances, extras = to_values(decode_light(type_name, data))
        except BagError as error:
            self.undecodable += 1
            self.get_logger().error(
                f"dropped a message on '{topic}' that does not decode: {error}", throttle_duration_sec=1.0
            )
            return
        assembler = self.assembler
        last = assembler.last  # the last sample's stamp, for a reset's line
        outcome = assembler.add(name, stamp, vals, variances if self.settings.sigma_from_messages else None, **extras)
        if debug:
            self.get_logger().debug(
                f"input '{topic}' stamp {stamp * 1e-9:.6f} s: {outcome}"
                + (" (far from its topic's stream: the topic's next input decides)" if outcome == HELD else "")
            )
        self._log_stamp_drops(assembler)
        if outcome == RESET:
            after = (
                "" if last is None else f", {(stamp - last) * 1e-9:+.6g} s from the last sample at {last * 1e-9:.6f} s"
            )
            self.get_logger().info(f"time went back on '{topic}' (stamp {stamp * 1e-9:.6f} s{after}): a new run")
        elif outcome not in (ACCEPTED, HELD):
            self.get_logger().warning(
                f"dropped {'an' if outcome[0] in 'aeiou' else 'a'} {outcome} message on '{topic}' "
                f"(stamp {stamp * 1e-9:.6f} s); "
                f"dropped so far: {self.dropped()}",
                throttle_duration_sec=1.0,
            )

    def _log_stamp_drops(self, asm):
        """A throttled warning if ``asm`` dropped inputs as 'stamp' since the last one (at DEBUG, each)."""
        if asm.counts[STAMP] == self._stamps_logged:
            return
        name, stamp, stream = asm.last_outlier
        where = f"{stamp * 1e-9:.6f} s" + (
            "" if stream is None else f", {(stamp - stream) * 1e-9:+.6g} s from its stream at {stream * 1e-9:.6f} s"
        )
        self._stamps_logged = asm.counts[STAMP]
        text = (
            f"dropped a message on '{self.input_types[name][0]}' stamped {where}: far from its topic's stream "
            f"and not continued by its next input, one outlier; dropped so far: {self.dropped()}"
        )
        self.get_logger().warning(text, throttle_duration_sec=1.0)
        if self._debug:
            self.get_logger().debug(text)

    @property
    def _debug(self):
        """Whether DEBUG is on: checked before building a DEBUG line, so that off they cost nothing."""
        return self.get_logger().is_enabled_for(LoggingSeverity.DEBUG)

    def dropped(self):
        c = self.assembler.counts
        return {
            **{k: c[k] for k in ("nonfinite", "old", "duplicate", "stamp", "incomplete")},
            "undecodable": self.undecodable,
        }

    # The filter, in the timer callback.

    def _on_timer(self):
        # The steady clock is read once per tick, not per sample: a tick may take many samples.
        # Inputs gone quiet: settle what waits (a sample missing an input at the end of the data).
        used, debug = False, self._debug
        # Quiet is only a guess that the data ended: an input held for its stamp waits for its topic's next.
        ready = self.assembler.pop_ready(flush=self._give_up_waiting(self.steady_ns()), keep_held=True)
        self._log_stamp_drops(self.assembler)
        i = 0
        while i < len(ready):
            if ready[i] is RESET:
                self.reset("time went back", keep_inputs=True)
                i += 1
                continue
            end = next((j for j in range(i, len(ready)) if ready[j] is RESET), len(ready))
            # The samples up to the next reset, many a kernel call (Estimator.run); a failed step
            # resets the filter, and the samples after it go on into the new one.
            first, estimator = i, self.estimator
            seen = (0, estimator.jumps)  # DEBUG: samples consumed and jumps, logged so far
            try:
                for estimate in estimator.run(ready[i:end]):
                    used = True
                    if debug:
                        seen = self._debug_samples(ready[first:end], seen, estimator, estimate)
                    if estimate is None:
                        self.starts += 1
                    else:
                        self.estimate = estimate
                        self.health.update(estimate)
                        self._publish(estimate)
                if debug:
                    self._debug_samples(ready[first:end], seen, estimator)
                used |= end > i
                i = end  # every sample consumed, the rejected ones too
            except FAILURES as error:
                i = first + estimator.consumed
                self.errors += 1
                self.get_logger().error(f"filter step failed at {ready[i].stamp * 1e-9:.6f} s: {error}")
                self.reset("after a failed step", keep_inputs=True)
                i += 1
        rejected = sum(self.estimator.rejected.values())
        if rejected > self._rejected_logged:
            self._rejected_logged = rejected
            self.get_logger().warning(
                f"{self.estimator.last_rejection}; rejected so far: {self.estimator.rejected}",
                throttle_duration_sec=1.0,
            )
        now = self.steady_ns()
        if used:
            self.last_sample_steady = now
        self._maybe_diagnostics(now)

    def _debug_samples(self, samples, seen, estimator, estimate=False):
        """DEBUG lines for the ``samples`` that ``estimator.run(samples)`` consumed since ``seen``
        (consumed, jumps) was returned: the rejected ones with why, then, if ``estimate`` (False:
        none) was yielded, the last one's use with its NIS. Returns the new ``seen``."""
        logger, (done, jumps) = self.get_logger(), seen
        used = estimator.consumed - (estimate is not False)
        for sample in samples[done:used]:
            logger.debug(f"sample {sample.stamp * 1e-9:.6f} s rejected: {estimator.last_rejection}")
        if estimate is None:
            logger.debug(f"sample {samples[used].stamp * 1e-9:.6f} s used: the filter's first")
        elif estimate is not False:
            jumped = (
                (
                    f"; the state jumped (beyond the gate twice in a row): the states restarted from "
                    f"this sample, {estimator.jumps} jumps so far"
                )
                if estimator.jumps != jumps
                else ""
            )
            logger.debug(
                f"sample {estimate.stamp * 1e-9:.6f} s used: NIS {estimate.nis:.3g} ({estimate.nis_dof} "
                f"dof), windowed mean {estimate.nis_mean:.3g} (limit {estimate.nis_limit:.3g}), "
                f"{'converged' if estimate.converged else 'not converged'}{jumped}"
            )
        return estimator.consumed, estimator.jumps

    def steady_ns(self):
        return self.steady.now().nanoseconds

    def _publish(self, e):
        """Every output of one estimate, refilling one message per topic (publish copies it out).
        The covariance is the estimate's own, not the filter's: a batched step leaves the filter
        at its last sample."""
        frame, cna, out = self.settings.frame_id, self.cfg.cn_alpha, self._out
        cov = e.P[:6, :6].flatten()
        self.pub_state.publish(convert.state_message(e.stamp, frame, e.state, cov, out["state"]))
        c, s = e.coefficients, e.coefficient_sigmas
        self.pub_coefficients.publish(convert.vector_message(e.stamp, frame, *c, cna, out["c"]))
        self.pub_coefficient_sigmas.publish(convert.vector_message(e.stamp, frame, *s, 0.0, out["cs"]))
        ratios, ratio_sigmas = convert.ratio_vectors(e)
        self.pub_ratios.publish(convert.vector_message(e.stamp, frame, *ratios, out["r"]))
        self.pub_ratio_sigmas.publish(convert.vector_message(e.stamp, frame, *ratio_sigmas, out["rs"]))
        if e.converged and not self.converged_sent:
            estimates = ", ".join(
                f"{n} = {v:.6g} +- {sd:.2g}"
                + ("" if math.isnan(r) else f" (ratio {r:.6g})")
                + ("" if ok else " (not identified)")
                for n, v, sd, r, ok in zip(e.names, e.values, e.sigmas, e.ratios, e.identified)
            )
            self.get_logger().info(
                f"{converged_message(e)} at Tf = {self.estimator.tf:.3f} s "
                f"(k = {self.estimator.monitor.first}): {estimates}"
            )
        elif self.converged_sent and not e.converged:
            self.get_logger().warning(f"no longer converged at t = {e.t:.3f} s: {self.status()[1]}")
        self._publish_converged(e.converged)

    def _publish_converged(self, flag):
        if flag != self.converged_sent:
            self.pub_converged.publish(convert.Bool(data=flag))
            self.converged_sent = flag

    def _maybe_diagnostics(self, steady):
        """Every diagnostics period (``steady``: the steady clock now, ns), and at once when the
        level changes; an ERROR (inconsistent, diverged, stale) is logged when it begins, and its end."""
        level, message = self.status()
        inputs = inputs_status(self.inputs_stale(steady), self.settings.stale_timeout)
        levels = (level, inputs[0])
        due = self.last_diagnostics is None or steady - self.last_diagnostics >= self.settings.diagnostics_period * 1e9
        last = self.last_level or (None, None)
        if level != last[0]:
            if level == ERROR:
                self.get_logger().error(message)
            elif last[0] == ERROR:
                self.get_logger().info(f"recovered: {message}")
        if inputs[0] == STALE and last[1] != STALE:
            self.get_logger().warning(inputs[1])
        elif last[1] == STALE and inputs[0] != STALE:
            self.get_logger().info(inputs[1])
        if due or levels != last:
            self.last_diagnostics, self.last_level = steady, levels
            self.pub_diagnostics.publish(self.diagnostics(self.get_clock().now(), level, message, inputs))

    def _give_up_waiting(self, steady):
        """Whether the data have ended, so that what still waits for an input will never be
        completed: inputs stale (steady clock) and not one input taken over two timer ticks.

        Not the node's clock: under sim time /clock is a topic of its own, which a loaded machine
        delivers ahead of the data, and a sample whose last input was still in flight was given
        up (the rare lost sample of the multi-process flights). Two quiet ticks, not one: after the
        process was starved, the timer may run before the subscriptions' pending messages are taken.
        """
        flowing = self.inputs_taken != self._inputs_at_tick
        self._inputs_at_tick = self.inputs_taken
        self._quiet_ticks = 0 if flowing or not self.inputs_stale(steady) else self._quiet_ticks + 1
        return self._quiet_ticks >= 2

    def inputs_stale(self, steady):
        """No complete sample for ``stale_timeout`` of wall time (``steady``: the steady clock now,
        ns) after the first one."""
        return (
            self.last_sample_steady is not None and steady - self.last_sample_steady > self.settings.stale_timeout * 1e9
        )

    def status(self):
        """(level, message) of the filter; OK, converged, says what it covers and what is identified."""
        return verdict(self.health)

    def diagnostics(self, now, level, message, inputs):
        """/diagnostics: the filter's status (its verdict stands when the data end), then the
        inputs' own (STALE once no complete sample arrives)."""
        e, mon = self.estimate, self.estimator.monitor
        counts = self.assembler.counts
        items = [
            ("model", self.cfg.model),
            ("samples used", counts["samples"]),
            *((f"dropped {k}", v) for k, v in self.dropped().items()),
            *((f"rejected {k}", v) for k, v in self.estimator.rejected.items()),
            ("resets", counts["resets"]),
            ("filter starts", self.starts),
            ("failed steps", self.errors),
            ("state jumps", self.estimator.jumps),
            ("parameter change pending reset", self.pending_change),
        ]
        if e is not None:
            tf = self.estimator.tf
            items += [
                *convert.parameter_items(e),
                ("eps cm_alpha", e.eps[1]),
                ("convergence index", e.convergence_index),
                ("converged", e.converged),
                ("converged covers", ", ".join(CONVERGES_ON)),
                ("k", mon.first if mon.first else ""),
                ("Tf s", "" if tf is None else f"{tf:.6f}"),
                *convert.consistency_items(e),  # e is self.health's last estimate
            ]
        name, hardware = self.get_name(), self.get_fully_qualified_name()
        return convert.diagnostics_message(
            now.nanoseconds,
            f"{name}: aerodynamic estimator",
            hardware,
            level,
            message,
            items,
            more=[(f"{name}: inputs", *inputs, [("stale timeout s", self.settings.stale_timeout)])],
        )


def main(args=None):
    return run_node("estimator", EstimatorNode, args, files=FILES, doc=__doc__)


if __name__ == "__main__":
    sys.exit(main())
