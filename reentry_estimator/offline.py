"""Estimation straight over a recorded bag, without a ROS graph.

The same arithmetic as the estimator node, in the same order: bag messages (log-time order,
which keeps each topic in its own order) are converted by ``messages/convert``, joined into
samples by the core's assembler and stepped through the core's filter. So a bag estimated
here and replayed through the player and estimator nodes gives the same numbers.
"""

import math
import sys
from dataclasses import dataclass, field

from .bag.errors import BagError, printable
from .bag.messages import decode_light
from .bag.reader import BagReader
from .core import output_error as oe
from .core.assembler import RESET, SampleAssembler
from .core.estimator import BATCH, IMPLAUSIBLE, OUTLIER, Estimator, required_inputs
from .core.health import LEVEL_NAMES, Health, verdict
from .core.smoother import smooth_records
from .messages import convert
from .messages.topics import TRUTH_COEFFICIENTS, parse_remaps, resolve_topic

TRUTH_TOPIC = resolve_topic(TRUTH_COEFFICIENTS)
# Samples are handed to the filter a batch (estimator.BATCH) at once: one call of the compiled
# filter steps them, as reading and stepping in turn would make each evict the other's data from
# the caches. The assembler decides
# on each input as it comes, never on when it is asked, so the samples, and so the estimates, are
# the same.


@dataclass
class Run:
    """One filter run over (part of) a bag: a bag that loops holds several.

    Only a summary is kept unless the caller asks for every estimate (``keep``), so memory
    stays flat however long the bag; ``sink`` sees every estimate as it comes.
    """

    count: int  # estimates in this run
    at_convergence: object  # the Estimate at (first) convergence, or None
    last: object  # the last Estimate, or None
    tf: float  # s from the first sample to the first convergence, or None
    k: int  # samples to convergence, or None
    tc: float  # measured filter wall time up to convergence (or over the run), s
    estimates: list  # every Estimate if kept, else empty
    smoothed: list = field(default_factory=list)  # with smoothing: Smoothed per estimate
    status: object = None  # the Status the run ends with (None without an estimate)
    statuses: list = field(default_factory=list)  # with ``keep``: the Status of each estimate
    losses: int = 0  # times the convergence flag fell after it was set
    lost: float = None  # t of the last fall, s
    since: float = None  # t from which the flag held to the end, s (None: not converged at the end)
    samples: list = field(default_factory=list)  # with ``samples``: the run's samples (output error fits them)
    start: object = None  # with ``samples`` and smoothing: output error's start (core/output_error.smoothed_start)

    @property
    def held_tf(self):
        """Tf, only if the convergence flag held from it to the end of the run: a flag that fell
        afterwards makes the first convergence no time at which the estimate could be trusted."""
        return self.tf if self.losses == 0 else None


@dataclass(frozen=True)
class Smoothed:
    """The fixed-interval smoother's estimate of one sample, in coefficient form."""

    coefficients: tuple  # (Cl, Cm_alpha)
    coefficient_sigmas: tuple
    state: tuple  # u v w p q r


def smooth(history, estimator):
    """RTS over one run's (x, P, x-, P-, Phi) records (core/smoother.py): a Smoothed per record,
    read where the run's ``estimator`` keeps Cl and Cm_alpha (Cl known: its value, sigma 0, as
    in the filter's Estimate). The flight form's smoothed in ratio coordinates (smooth_records'
    ``model``), where Cl/CN_alpha is constant: in the filter's, the product's dynamics linearised
    at the first, far-off estimates put t0's Cl 7 sigma from the next sample's."""
    xs, Ps = smooth_records(history, model=estimator.model if estimator.flight_form else None)
    layout, cl, cma = estimator.layout, estimator.i_cl, estimator.i_cma
    scales = dict(zip(layout.index, layout.scales))

    def read(k, i):
        return xs[k, i] * scales[i], math.sqrt(Ps[k, i, i]) * abs(scales[i])

    known = (estimator.cfg.known["cl"], 0.0)
    out = []
    for k in range(len(history)):
        (vl, sl), (vm, sm) = known if cl is None else read(k, cl), read(k, cma)
        out.append(Smoothed(coefficients=(vl, vm), coefficient_sigmas=(sl, sm), state=tuple(xs[k, :6].tolist())))
    return out


@dataclass(frozen=True)
class Status:
    """The health the estimator node publishes in /diagnostics with an estimate, computed by the
    same code: the core's verdict (core/health.py; an OK one says what converged and what is
    identified, as the node's does), and the state jumps and rejected samples of the filter so far."""

    level: int
    message: str
    jumps: int
    rejected: tuple  # (implausible, outlier) samples


def status_of(health, estimator):
    """The Status of ``health`` (a core Health updated with the newest estimate) and ``estimator``."""
    return Status(*verdict(health), estimator.jumps, (estimator.rejected[IMPLAUSIBLE], estimator.rejected[OUTLIER]))


# The Status with an estimate, and of its estimate what /diagnostics says of the filter's health,
# named as its keys are (joined by '_'); the level in words, the flags as 1 or 0.
HEALTH_COLUMNS = (
    "level",
    "message",
    "state_jumps",
    f"rejected_{IMPLAUSIBLE}",
    f"rejected_{OUTLIER}",
    "cm_alpha_updated",
    "nis_mean",
    "nis_limit",
    "innovation_mean_chi2",
    "innovation_mean_limit",
    "consistent",
)
# A run's convergence: the flag at its end, when it was first set, when it last fell and since
# when it held to the end (empty where none).
CONVERGENCE_COLUMNS = ("converged", "first_converged_s", "last_lost_s", "converged_since_s")


def health_cells(e, status):
    """The HEALTH_COLUMNS of an Estimate and its Status."""
    return (
        LEVEL_NAMES[status.level],
        status.message,
        status.jumps,
        *status.rejected,
        int(e.excited),
        e.nis_mean,
        e.nis_limit,
        e.mean_chi2,
        e.mean_limit,
        int(e.consistent),
    )


def run_cells(run):
    """{column: value} of a run's end (a run with an estimate): CONVERGENCE_COLUMNS, then HEALTH_COLUMNS."""
    e = run.last
    return dict(
        zip(
            CONVERGENCE_COLUMNS + HEALTH_COLUMNS,
            (int(e.converged), run.tf, run.lost, run.since, *health_cells(e, run.status)),
        )
    )


def parameter_columns(names):
    """CSV columns of the estimated parameters ``names`` (convert.parameter_fields): P, P_sigma,
    P_prior_sigma, for a coefficient P_ratio and P_ratio_sigma, P_identified, then corr_A_B."""
    return tuple("_".join(f) for f in convert.parameter_fields(names))


def parameter_cells(e):
    """{column of :func:`parameter_columns`: value} of an Estimate, identified as 1 or 0."""
    return {
        "_".join(f): int(v) if f[-1] == "identified" else v
        for f, v in zip(convert.parameter_fields(e.names), convert.parameter_values(e))
    }


@dataclass
class OfflineResult:
    runs: list
    counts: dict  # the assembler's counters
    truth: tuple  # (Cl, Cm_alpha, CN_alpha) from the bag's truth topic, or None
    topics: dict  # input name -> bag topic used


def warn_on_stderr(line):
    print(f"warning: {line}", file=sys.stderr)


def input_topics(reader, required, remaps, warn=warn_on_stderr):
    """{bag topic: (input name, converter)} for the inputs ``required``, checking each topic's type
    (a velocity may be any of messages/convert's VELOCITY_TYPES). A channel the reader cannot read is
    refused if it is an input, else ``warn``-ed about once."""
    wanted = {resolve_topic(convert.INPUTS[name][0]): name for name in required}
    for topic, reason in reader.skipped.items():
        name = wanted.get(remaps.get(topic, topic))
        if name is not None:
            raise BagError(f"{reader.path}: topic '{printable(topic)}', the '{name}' input, cannot be read: {reason}")
        warn(f"{reader.path}: topic '{printable(topic)}' skipped: {reason}")
    found = {}
    for topic, info in reader.topics.items():
        name = wanted.get(remaps.get(topic, topic))
        if name is None:
            continue
        kinds = convert.accepted(name)
        if info.type not in kinds:
            raise BagError(
                f"{reader.path}: topic '{printable(topic)}' is {printable(info.type)}, the '{name}' "
                f"input needs {' or '.join(kinds)}"
            )
        found[topic] = (name, kinds[info.type][1])
    missing = [f"'{t}'" for t, n in wanted.items() if n not in (v[0] for v in found.values())]
    if missing:
        raise BagError(
            f"{reader.path}: no topic for {', '.join(missing)} (topics: "
            f"{', '.join(printable(t) for t in sorted(reader.topics))}); map one with --remap FROM:=TO"
        )
    return found


def _decoded(msg):
    """The message of ``msg`` (messages.decode_light); a decoding error names its file, topic
    and log time."""
    try:
        return decode_light(msg.type, msg.data)
    except BagError as error:
        raise BagError(f"{msg.path}: topic '{printable(msg.topic)}' at log time {msg.log_time} ns: {error}") from None


class _Runs:
    """Steps samples through the filter, timing it, and starts a new run at each RESET; follows
    each run's health and convergence flag as the node does."""

    def __init__(self, cfg, keep, sink, smoothing=False, samples=False):
        self.cfg, self.keep, self.sink, self.smoothing, self.keep_samples = cfg, keep, sink, smoothing, samples
        self.runs = []
        self._start()

    def _start(self):
        self.estimator = Estimator(self.cfg)
        self.health = Health()
        self.estimates = []
        self.statuses = []
        self.history = []
        self.head = None  # the smoother's record of the run's first sample (output_error.first_record)
        self.samples = []
        self.count = 0
        self.first = self.last = None
        self.losses, self.lost, self.since = 0, None, None

    def finish(self):
        est = self.estimator
        if self.count or not self.runs:
            self.runs.append(
                Run(
                    self.count,
                    self.first,
                    self.last,
                    est.tf,
                    est.monitor.first if est.monitor else None,
                    est.clock if est.tc is None else est.tc,
                    self.estimates,
                    smooth(self.history, est) if self.history else [],
                    status_of(self.health, est) if self.last else None,
                    self.statuses,
                    self.losses,
                    self.lost,
                    self.since,
                    self.samples,
                    # The fit's start from this run's filter and records, which output_error.start
                    # would run again.
                    oe.smoothed_start(est.model, [self.head, *self.history]) if self.head else None,
                )
            )
        self._start()

    def step(self, samples):
        run = []
        for sample in samples:
            if sample is RESET:
                self._run(run)
                run = []
                self.finish()
            else:
                run.append(sample)
        self._run(run)

    def _run(self, samples):
        if self.keep_samples:
            self.samples += samples
        for estimate in self.estimator.run(samples, history=self.history if self.smoothing else None):
            if estimate is None:
                if self.keep_samples and self.smoothing and self.estimator.flight_form and self.head is None:
                    self.head = oe.first_record(self.estimator)
                continue
            self.count += 1
            if estimate.converged and self.since is None:
                self.since = estimate.t
            elif not estimate.converged and self.since is not None:
                self.losses, self.lost, self.since = self.losses + 1, estimate.t, None
            self.last = estimate
            self.health.update(estimate)
            # The status of each estimate only for those who take it: the batch's runs need their last.
            status = status_of(self.health, self.estimator) if self.keep or self.sink else None
            if self.keep:
                self.estimates.append(estimate)
                self.statuses.append(status)
            if self.sink is not None:
                self.sink(len(self.runs), estimate, status)
            if estimate.converged and self.first is None:
                self.first = estimate


def estimate_bag(
    path,
    cfg,
    input_cfg,
    remaps=None,
    sigma_from_messages=False,
    keep=False,
    sink=None,
    smoothing=False,
    salvage=False,
    warn=warn_on_stderr,
    samples=False,
):
    """Run the filter configured by ``cfg`` over the bag at ``path``.

    ``keep``: hold every estimate (and its Status) in the result's runs; ``sink(run_index,
    estimate, status)``: called for each estimate, with its Status, as it comes (a CSV writer, a
    plot's arrays) while memory stays flat.
    ``smoothing``: also run the RTS smoother over each run (its history is held in memory,
    n^2 floats three times a sample), into ``Run.smoothed``. ``salvage``: estimate from what a
    damaged bag still holds, ``warn``-ing what was lost, instead of refusing it. ``samples``:
    keep each run's samples in ``Run.samples`` (the post-flight fit's record)
    and, with ``smoothing``, the fit's start in ``Run.start``.
    """
    remaps = parse_remaps(remaps)
    with BagReader(path, salvage=warn if salvage else None) as reader:
        assembler = SampleAssembler(required_inputs(cfg), input_cfg)
        topics = input_topics(reader, assembler.required, remaps, warn)
        truth_topic = TRUTH_TOPIC if TRUTH_TOPIC in reader.topics else None
        truth = None
        runs = _Runs(cfg, keep, sink, smoothing, samples)
        undecodable = {}  # salvaging: topic -> [messages skipped, the first one's error]
        try:
            for msg in reader.messages(topics=list(topics) + ([truth_topic] if truth_topic else [])):
                if msg.topic == truth_topic and truth is not None:
                    continue  # read to its end (so that the bag is checked), used once
                try:
                    decoded = _decoded(msg)
                except BagError as error:
                    if not salvage:
                        raise
                    undecodable.setdefault(
                        msg.topic, [0, f"at log time {msg.log_time} ns: {str(error).split(' ns: ', 1)[-1]}"]
                    )[0] += 1
                    continue
                if msg.topic == truth_topic:
                    vector = decoded.vector
                    truth = (vector.x, vector.y, vector.z)
                    continue
                name, to_values = topics[msg.topic]
                stamp, values, variances, extras = to_values(decoded)
                assembler.add(name, stamp, values, variances if sigma_from_messages else None, **extras)
                if len(assembler.ready) >= BATCH:
                    runs.step(assembler.pop_ready())
        except BagError:
            runs.step(assembler.pop_ready())  # what came before the damage is stepped first, as it was
            raise
        finally:
            for topic, (n, error) in undecodable.items():  # counted, as the reader counts what it lost
                warn(
                    f"{path}: topic '{printable(topic)}': {n} message{'s' * (n != 1)} that could not be decoded "
                    f"skipped (the first {error})"
                )
        runs.step(assembler.pop_ready(flush=True))
        runs.finish()
    return OfflineResult(
        runs=runs.runs, counts=dict(assembler.counts), truth=truth, topics={n: t for t, (n, _) in topics.items()}
    )
