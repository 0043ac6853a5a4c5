"""The sample assembler (core/assembler.py): joining per-topic inputs into samples by stamp.

The module docstring is the spec: stamps are integer ns, a sample is a ``rates`` input (its
stamp is the sample time) joined by the other inputs within ``tolerance`` of it, inputs wait in
one queue per topic, samples leave in stamp order, every decision is taken in ``add()`` (so
``pop_ready()`` only returns what is ready, unless ``flush=True``), ``pop_ready`` yields
``RESET`` where time went back, and the drop rules (nonfinite, old, duplicate, incomplete,
resets) are counted. Each topic is taken to arrive in order (the spec's 'incomplete' rule
relies on it); the topics may interleave arbitrarily. What is promised, and checked here: the
same messages in the same order give the same samples whenever ``pop_ready`` is called; any
interleaving that keeps each topic in its own order gives the same samples, as long as no topic
lags by more than ``timeout`` (beyond that the 'incomplete' timeout fires by design) and no
reset cuts the interleaving (what waits at a reset is discarded, counted 'incomplete' once per
stamp, with or without its rates). After a reset each other topic is on the old run, its inputs
newer than its newest stamp dropped 'old' (and raising it), until an input at or below that stamp
shows its time went back too, or the new run's newest stamp is more than ``timeout`` past the
stamp that started it (then every topic is on the new run); the straggler tests keep each topic
in its own order too (an old-run input after its topic's new-run ones breaks that premise). End to end, the assembled
samples of a simulated flight are those of ``flight_samples`` and give an Estimator
bit-identical estimates. Strict xfails are bugs against that spec.
"""

import itertools
import math
import random
from dataclasses import astuple, replace

import pytest
from conftest import ESTIMATOR_FILE

from reentry_estimator.core.assembler import (
    ACCEPTED,
    DUPLICATE,
    EXO_INPUT,
    HELD,
    NONFINITE,
    OLD,
    RESET,
    STAMP,
    AssemblerConfig,
    SampleAssembler,
    read_assembler,
)
from reentry_estimator.core.estimator import Estimator, flight_samples
from reentry_estimator.core.parameters import MODELS
from reentry_estimator.core.params import ParameterError, load_params
from reentry_estimator.core.truth import simulate

MS = 1_000_000  # ns
DT = 20 * MS  # the Table 1 sample interval
# The tests' own settings: a short timeout makes its cases a few samples long.
CFG = AssemblerConfig(tolerance=1e-4, reorder=0.0, timeout=0.1, backward_jump=0.5)
TOL, TIMEOUT, JUMP = 100_000, 100 * MS, 500 * MS
MAX_DELAY = 90 * MS  # random transport delay: several samples, under the timeout


def exo_value(sample, model):
    return sample.lateral_acceleration if EXO_INPUT[model] == "lateral_acceleration" else sample.altitude


def key(sample, model):
    """What the filter of ``model`` reads from a sample (the other exogenous input may be NaN)."""
    return sample.stamp, sample.measured, exo_value(sample, model)


def keys(out, model):
    """``key`` of each sample of ``pop_ready`` output, the RESET markers kept as they are."""
    return [s if s is RESET else key(s, model) for s in out]


def stamps(out):
    return [s if s is RESET else s.stamp for s in out]


def messages(samples, model, offset=0):
    """Every input message of ``samples``, in stamp order: (name, stamp, values)."""
    out = []
    for s in samples:
        out += [
            ("rates", s.stamp + offset, s.measured[3:]),
            ("velocity", s.stamp + offset, s.measured[:3]),
            (EXO_INPUT[model], s.stamp + offset, (exo_value(s, model),)),
        ]
    return out


def delayed(msgs, max_delay, seed, arrival=None):
    """Arrival order when each message is delayed by a seeded uniform [0, max_delay] ns and each
    topic is a FIFO (a message never overtakes an earlier one of its topic): the topics
    interleave at random, lagging one another by up to ``max_delay``."""
    rng = random.Random(seed)
    arrival = arrival or [m[1] for m in msgs]
    fifo, at = {}, []
    for (name, _, _), t in zip(msgs, arrival):
        fifo[name] = max(fifo.get(name, t), t + rng.uniform(0, max_delay))
        at.append(fifo[name])
    return [msgs[i] for i in sorted(range(len(msgs)), key=lambda i: (at[i], i))]


def per_topic(msgs):
    """The stamps each topic delivers, in arrival order."""
    topics = {}
    for name, stamp, _ in msgs:
        topics.setdefault(name, []).append(stamp)
    return topics


def feed(asm, msgs, pop_each=True, flush=True):
    """Offer every message, popping after each when ``pop_each`` is True, never when False, or
    after message i when ``pop_each(i)``; returns (pop_ready output, outcomes)."""
    samples, outcomes = [], []
    for i, m in enumerate(msgs):
        outcomes.append(asm.add(*m))
        if pop_each is True or (pop_each is not False and pop_each(i)):
            samples += asm.pop_ready()
    samples += asm.pop_ready(flush=flush)
    return samples, outcomes


def queued(asm):
    """The stamps waiting in each queue."""
    return {name: [e[0] for e in q] for name, q in asm.queues.items()}


def synthetic(k, model="kelsey", stamp=None):
    """The three inputs of a made-up sample k (values encode k, so samples are told apart)."""
    t = k * DT if stamp is None else stamp
    return [
        ("rates", t, (0.125 * k, 0.2, 0.3)),
        ("velocity", t, (1000.0 + k, 1.0, 2.0)),
        (EXO_INPUT[model], t, (30000.0 - k,)),
    ]


def fresh(model="kelsey", cfg=CFG):
    return SampleAssembler(model, cfg)


def went_back(asm, k):
    """The rates topic goes back to synthetic sample k: that input is held (far from its
    stream), and the next, k + 1, continues it: time went back."""
    assert asm.add(*synthetic(k)[0]) == HELD
    assert asm.add(*synthetic(k + 1)[0]) == RESET


@pytest.fixture(scope="module")
def flight(case):
    return simulate(case)


@pytest.fixture(scope="module")
def samples(flight):
    return flight_samples(flight)


# Configuration.


def test_read_assembler_takes_the_defaults_of_estimator_yaml():
    params = load_params(str(ESTIMATOR_FILE))
    inputs = {k: v for k, v in params.items() if k.startswith("estimator.input.")}
    assert read_assembler(inputs) == AssemblerConfig(tolerance=1e-4, reorder=0.1, timeout=60.0, backward_jump=0.5)
    assert read_assembler(params).tolerance == 1e-4  # other namespaces are not its business


@pytest.mark.parametrize(
    "name, value, says",
    [
        ("tolerance", -1e-6, "must be >= 0"),
        ("timeout", 0.0, "must be > 0"),
        ("timeout", -0.1, "must be > 0"),
        ("backward_jump", 0.0, "must be > 0"),
        ("tolerance", 0.1, "must be below estimator.input.timeout"),  # tolerance == timeout
        ("tolerance", 0.2, "must be below estimator.input.timeout"),  # tolerance > timeout
        ("timeout", float("nan"), "must be finite"),
        ("tolerance", "0.1", "must be a number"),
    ],
)
def test_read_assembler_rejects_bad_values_naming_the_parameter(name, value, says):
    params = {
        "estimator.input.tolerance": 1e-4,
        "estimator.input.reorder": 0.0,
        "estimator.input.timeout": 0.1,
        "estimator.input.backward_jump": 0.5,
        f"estimator.input.{name}": value,
    }
    with pytest.raises(ParameterError, match=f"'estimator.input.{name}'") as info:
        read_assembler(params)
    assert says in str(info.value)


def test_read_assembler_rejects_missing_and_unknown_parameters():
    base = {
        "estimator.input.tolerance": 1e-4,
        "estimator.input.reorder": 0.0,
        "estimator.input.timeout": 0.1,
        "estimator.input.backward_jump": 0.5,
    }
    with pytest.raises(ParameterError, match=r"'estimator.input.backward_jump' is missing"):
        read_assembler({k: v for k, v in base.items() if not k.endswith("backward_jump")})
    with pytest.raises(ParameterError, match=r"estimator.input.tolerence"):
        read_assembler({**base, "estimator.input.tolerence": 1e-4})


def test_tolerance_timeout_and_jump_become_integer_nanoseconds():
    asm = fresh()
    assert (asm.tol, asm.timeout, asm.jump) == (TOL, TIMEOUT, JUMP)
    assert all(type(v) is int for v in (asm.tol, asm.timeout, asm.jump))


# Inputs and models.


@pytest.mark.parametrize(
    "model, name",
    [("ratio", "altitude"), ("kelsey", "lateral_acceleration"), ("ratio", "attitude"), ("kelsey", "Rates")],
)
def test_an_input_the_model_does_not_use_raises(model, name):
    asm = fresh(model)
    with pytest.raises(ValueError, match=repr(name)):
        asm.add(name, 0, (1.0,))
    assert asm.waiting == 0 and asm.counts[ACCEPTED] == 0


@pytest.mark.parametrize("model", MODELS)
def test_the_required_inputs_follow_the_model(model):
    assert fresh(model).required == ("rates", "velocity", EXO_INPUT[model])


# Joining by stamp.


def test_inputs_within_tolerance_join_and_the_sample_time_is_the_rates_stamp():
    """Stamps all within tolerance of one another, in every arrival order."""
    t = 1_700_000_000_123_456_789  # a ROS epoch stamp: kept exactly, as an int
    msgs = [
        ("rates", t, (0.1, 0.2, 0.3)),
        ("velocity", t + TOL, (1000.0, 1.0, 2.0)),
        ("altitude", t + TOL // 2, (30000.0,)),
    ]
    for order in itertools.permutations(range(3)):
        asm = fresh("kelsey")
        out, outcomes = feed(asm, [msgs[i] for i in order], flush=False)
        assert outcomes == [ACCEPTED] * 3
        assert len(out) == 1, order
        s = out[0]
        assert s.stamp == t and type(s.stamp) is int
        assert s.measured == (1000.0, 1.0, 2.0, 0.1, 0.2, 0.3)
        assert s.altitude == 30000.0 and math.isnan(s.lateral_acceleration)
        assert s.variances is None
        assert asm.last == t


def test_inputs_within_tolerance_of_the_rates_stamp_join_in_any_arrival_order():
    """Velocity at t+tol and altitude at t-tol are 2 tol apart, yet both join the rates at t
    (the previous version made two entries when they came before the rates)."""
    t = 5 * DT
    msgs = [("rates", t, (0.1, 0.2, 0.3)), ("velocity", t + TOL, (1000.0, 1.0, 2.0)), ("altitude", t - TOL, (30000.0,))]
    got = {}
    for order in itertools.permutations(range(3)):
        asm = fresh("kelsey")
        out, outcomes = feed(asm, [msgs[i] for i in order], flush=False)
        got[order] = [(s.stamp, s.measured, s.altitude) for s in out]
        assert outcomes == [ACCEPTED] * 3 and asm.waiting == 0 and asm.counts["incomplete"] == 0
    assert got == {order: [(t, (1000.0, 1.0, 2.0, 0.1, 0.2, 0.3), 30000.0)] for order in got}


def test_the_ratio_model_sample_carries_the_lateral_acceleration():
    out, _ = feed(fresh("ratio"), synthetic(3, "ratio"))
    assert [key(s, "ratio") for s in out] == [(3 * DT, (1003.0, 1.0, 2.0, 0.375, 0.2, 0.3), 29997.0)]
    assert math.isnan(out[0].altitude)


def test_inputs_further_apart_than_tolerance_do_not_join():
    asm = fresh()
    asm.add("rates", 0, (0.0, 0.0, 0.0))
    asm.add("velocity", TOL + 1, (1.0, 1.0, 1.0))
    assert queued(asm) == {"rates": [0], "velocity": [TOL + 1], "altitude": []}
    assert asm.counts["incomplete"] == 0  # the altitude at 0 may still come
    asm.add("altitude", TOL + 1, (1.0,))
    # Both other topics moved past 0: the rates at 0 is given up in add(), not in pop_ready.
    assert asm.counts["incomplete"] == 1 and asm.last == 0
    assert queued(asm) == {"rates": [], "velocity": [TOL + 1], "altitude": [TOL + 1]}
    assert asm.pop_ready() == []  # neither is complete
    assert asm.pop_ready(flush=True) == []
    assert asm.counts["incomplete"] == 2 and asm.waiting == 0  # TOL + 1: once for its two inputs


def test_samples_leave_in_stamp_order_once_older_pending_ones_settle():
    """Each topic in order, the topics interleaved arbitrarily (rates lead, altitude lags)."""
    asm = fresh()
    s = [synthetic(k) for k in range(3)]
    out = []
    for m in [s[k][0] for k in range(3)] + [s[k][1] for k in range(3)]:
        asm.add(*m)
        out += asm.pop_ready()
    assert out == [] and asm.waiting == 6  # all waiting for their altitude
    assert queued(asm) == {"rates": [0, DT, 2 * DT], "velocity": [0, DT, 2 * DT], "altitude": []}
    for k in range(3):
        asm.add(*s[k][2])
        out += asm.pop_ready()
        assert [x.stamp for x in out] == [j * DT for j in range(k + 1)]
    assert [x.measured[0] for x in out] == [1000.0, 1001.0, 1002.0]
    assert asm.counts["samples"] == 3 and asm.last == 2 * DT and asm.counts["incomplete"] == 0


def test_the_first_copy_of_a_waiting_input_is_kept():
    asm = fresh()
    asm.add("rates", 0, (0.1, 0.2, 0.3))
    assert asm.add("rates", 0, (9.0, 9.0, 9.0)) == DUPLICATE
    assert asm.add("rates", TOL, (9.0, 9.0, 9.0)) == DUPLICATE  # within tolerance: same sample
    asm.add("velocity", 0, (1.0, 2.0, 3.0))
    asm.add("altitude", 0, (5.0,))
    (s,) = asm.pop_ready()
    assert s.measured == (1.0, 2.0, 3.0, 0.1, 0.2, 0.3)
    assert asm.counts[DUPLICATE] == 2 and asm.counts[ACCEPTED] == 3


def test_an_input_within_tolerance_of_a_waiting_input_of_its_topic_is_a_duplicate():
    """Anywhere in the queue (both neighbours are checked), for any topic; other topics and
    stamps just beyond tolerance are not duplicates."""
    asm = fresh()
    for k in range(3):  # the altitude topic lags: 3 rates queued
        asm.add(*synthetic(k)[0])
    asm.add(*synthetic(0)[1])
    assert queued(asm) == {"rates": [0, DT, 2 * DT], "velocity": [0], "altitude": []}
    for stamp in (0, TOL, DT - TOL, DT, DT + TOL, 2 * DT - TOL, 2 * DT + TOL):
        assert asm.add("rates", stamp, (9.0, 9.0, 9.0)) == DUPLICATE, stamp
    for stamp in (-TOL, TOL):
        assert asm.add("velocity", stamp, (9.0, 9.0, 9.0)) == DUPLICATE, stamp
    assert asm.counts[DUPLICATE] == 9 and asm.waiting == 4 and asm.newest == 2 * DT
    assert asm.add("rates", 3 * DT, (0.375, 0.2, 0.3)) == ACCEPTED  # a new stamp of the topic
    assert asm.add("velocity", DT, (1001.0, 1.0, 2.0)) == ACCEPTED  # same stamp, other topic
    asm2 = fresh()
    asm2.add("velocity", 0, (1.0, 1.0, 1.0))
    assert asm2.add("velocity", TOL + 1, (1.0, 1.0, 1.0)) == ACCEPTED  # just beyond tolerance
    assert asm2.waiting == 2 and asm2.counts[DUPLICATE] == 0
    out, _ = feed(asm, [m for k in range(4) for m in synthetic(k)[1:]], flush=False)
    assert [(s.stamp, s.measured) for s in out] == [
        (k * DT, synthetic(k)[1][2] + synthetic(k)[0][2]) for k in range(4)
    ]  # the first copies
    assert asm.counts[DUPLICATE] == 11  # velocity 0 and 1 sent again above


# Drop rules.


@pytest.mark.parametrize(
    "name, values",
    [
        ("rates", (0.1, math.nan, 0.3)),
        ("velocity", (math.inf, 1.0, 2.0)),
        ("altitude", (-math.inf,)),
        ("altitude", (math.nan,)),
    ],
)
def test_nonfinite_inputs_are_dropped_and_counted(name, values):
    asm = fresh("kelsey")
    assert asm.add(name, 0, values) == NONFINITE
    assert asm.waiting == 0 and asm.newest is None
    assert asm.counts[NONFINITE] == 1 and asm.counts[ACCEPTED] == 0
    out, _ = feed(asm, synthetic(0))  # the finite copy still makes the sample
    assert len(out) == 1 and all(math.isfinite(v) for v in out[0].measured)


def test_an_input_older_than_the_last_sample_is_old_and_one_at_its_time_is_a_duplicate():
    asm = fresh()
    feed(asm, synthetic(0) + synthetic(1) + synthetic(2), flush=False)
    assert asm.last == 2 * DT
    assert asm.add("rates", DT, (0.0, 0.0, 0.0)) == OLD
    assert asm.add("velocity", 2 * DT - TOL - 1, (0.0, 0.0, 0.0)) == OLD
    assert asm.add("altitude", 2 * DT - JUMP, (0.0,)) == OLD  # exactly backward_jump: not a reset
    for name, _, values in synthetic(2):  # re-sent after hand-out
        assert asm.add(name, 2 * DT, values) == DUPLICATE
    assert asm.add("rates", 2 * DT + TOL, (0.0, 0.0, 0.0)) == DUPLICATE
    assert asm.waiting == 0
    assert asm.counts[OLD] == 3 and asm.counts[DUPLICATE] == 4 and asm.counts["resets"] == 0
    out, _ = feed(asm, synthetic(3))  # newer data is unaffected
    assert [s.stamp for s in out] == [3 * DT]


def test_an_incomplete_sample_is_dropped_once_its_missing_inputs_moved_on():
    """Each topic arrives in order: once the missing inputs delivered newer stamps, the sample's
    own will never come, and it is given up at once, well inside the timeout."""
    asm = fresh()
    feed(asm, synthetic(0), flush=False)
    for m in synthetic(1)[:2] + synthetic(2)[:2]:  # 1 will never get its altitude
        asm.add(*m)
        assert asm.pop_ready() == []
    asm.add(*synthetic(2)[2])  # the altitude topic moved past 1
    assert [x.stamp for x in asm.pop_ready()] == [2 * DT]
    assert asm.counts["incomplete"] == 1 and asm.waiting == 0


def test_a_sample_missing_two_inputs_waits_until_both_moved_on():
    asm = fresh()
    asm.add(*synthetic(0)[0])  # 0: rates only
    for m in synthetic(1)[:2]:  # velocity moved on, altitude silent
        asm.add(*m)
    assert asm.pop_ready() == [] and asm.counts["incomplete"] == 0
    asm.add(*synthetic(1)[2])  # now altitude moved on too
    assert [x.stamp for x in asm.pop_ready()] == [DT]
    assert asm.counts["incomplete"] == 1


def test_a_silent_input_times_out_on_data_newer_by_more_than_timeout_and_later_samples_come_out():
    asm = fresh()
    out = []
    for k in range(6):  # the altitude topic is silent: 0..100 ms
        for m in synthetic(k)[:2]:
            asm.add(*m)
            out += asm.pop_ready()
    assert out == [] and asm.counts["incomplete"] == 0 and len(asm.queues["rates"]) == 6
    asm.add(*synthetic(6)[0])  # 120 ms: only sample 0 is > 100 ms older
    assert asm.counts["incomplete"] == 1  # decided in add()
    out += asm.pop_ready()
    assert out == [] and queued(asm)["rates"] == [k * DT for k in range(1, 7)]
    assert queued(asm)["velocity"] == [k * DT for k in range(1, 6)]
    asm.add(*synthetic(6)[1])
    asm.add(*synthetic(7)[0])  # 140 ms: sample 1 goes too
    out += asm.pop_ready()
    assert asm.counts["incomplete"] == 2
    for m in synthetic(6)[2:] + synthetic(7)[1:]:  # the altitude topic resumes at 6
        asm.add(*m)
        out += asm.pop_ready()
    assert [x.stamp for x in out] == [6 * DT, 7 * DT]
    assert asm.counts["incomplete"] == 6  # 0..5, none handed out


def test_flush_drops_incomplete_samples_and_still_hands_out_the_later_ones():
    asm = fresh()
    msgs = synthetic(0) + synthetic(1)[:2] + synthetic(2) + synthetic(3)[:2]
    out, _ = feed(asm, msgs, pop_each=False, flush=False)
    assert [s.stamp for s in out] == [0, 2 * DT]  # 1: the altitude topic moved past it
    assert asm.pop_ready() == []  # 3: its altitude may still come
    assert queued(asm) == {"rates": [3 * DT], "velocity": [3 * DT], "altitude": []}
    assert asm.counts["incomplete"] == 1
    assert asm.pop_ready(flush=True) == []
    assert asm.counts["incomplete"] == 2 and asm.waiting == 0
    asm2 = fresh()
    for m in synthetic(0)[:2] + synthetic(1)[:2]:  # the altitude topic never started
        asm2.add(*m)
    assert asm2.pop_ready() == [] and len(asm2.queues["rates"]) == 2
    assert asm2.pop_ready(flush=True) == []
    assert asm2.counts["incomplete"] == 2 and asm2.waiting == 0
    out, _ = feed(asm2, synthetic(2))  # and the assembler carries on
    assert [x.stamp for x in out] == [2 * DT]


def test_an_input_far_older_than_the_last_sample_resets():
    asm = fresh()
    for k in range(30):  # up to 580 ms
        feed(asm, synthetic(k), flush=False)
    asm.add(*synthetic(30)[0])  # one waiting partial sample
    last = asm.last
    assert last == 29 * DT and queued(asm) == {"rates": [30 * DT], "velocity": [], "altitude": []}
    counts = dict(asm.counts)
    back = last - JUMP - 1
    assert asm.add("rates", back, (0.5, 0.5, 0.5)) == HELD  # one such input may be an outlier
    assert asm.counts == counts and asm.held == 1
    assert asm.add("rates", back + DT, (0.6, 0.6, 0.6)) == RESET  # the next continues it: time went back
    assert asm.counts["resets"] == 1 and asm.held == 0
    assert asm.last is None and asm.queues == {
        "rates": [(back, (0.5, 0.5, 0.5), None, (None, None)), (back + DT, (0.6, 0.6, 0.6), None, (None, None))],
        "velocity": [],
        "altitude": [],
    }
    assert asm.counts["incomplete"] == counts["incomplete"] + 1  # the waiting sample 30: discarded
    assert asm.counts[ACCEPTED] == counts[ACCEPTED] + 2  # both start the new run
    assert asm.old_run == {"velocity": 29 * DT, "altitude": 29 * DT}  # still on the old run
    asm.add("velocity", back, (7.0, 7.0, 7.0))
    asm.add("altitude", back, (7.0,))
    assert asm.old_run == {}  # both went back (below their old-run stamp)
    marker, s = asm.pop_ready()  # RESET first: the caller restarts its filter
    assert marker is RESET
    assert s.stamp == back and s.measured == (7.0, 7.0, 7.0, 0.5, 0.5, 0.5)
    assert asm.counts["samples"] == 31  # the marker is not a sample


def test_samples_not_yet_popped_at_a_reset_come_out_before_the_reset_marker():
    asm = fresh()
    for k in range(30):
        for m in synthetic(k):
            asm.add(*m)  # nobody pops
    assert [asm.add(*m) for m in synthetic(0) + synthetic(1)[:1]] == [HELD, HELD, HELD, RESET]
    for m in synthetic(1)[1:]:
        assert asm.add(*m) == ACCEPTED  # each continues its topic's held input
    out = asm.pop_ready()
    assert stamps(out) == [k * DT for k in range(30)] + [RESET, 0, DT]
    assert asm.add("rates", 2 * DT, (0.0, 0.0, 0.0)) == ACCEPTED  # an input starts a new run once only
    assert asm.pop_ready(flush=True) == [] and asm.counts["resets"] == 1
    assert asm.counts["samples"] == 32 and asm.counts["incomplete"] == 1  # 2 at the flush


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("pop_each", [True, False])
def test_a_flight_replayed_twice_gives_its_samples_twice(samples, model, pop_each):
    msgs = messages(samples, model)
    asm = fresh(model)
    out, outcomes = feed(asm, msgs + msgs, pop_each=pop_each)
    ref = [key(s, model) for s in samples]
    assert keys(out, model) == ref + [RESET] + ref
    # The replay's first inputs are held, far from their topics' streams, until the next rates continue them.
    assert outcomes.count(RESET) == 1 and outcomes[len(msgs) : len(msgs) + 4] == [HELD] * 3 + [RESET]
    assert asm.counts["resets"] == 1 and asm.counts["samples"] == 2 * len(samples)
    assert all(asm.counts[k] == 0 for k in ("nonfinite", "old", "duplicate", "stamp", "incomplete"))


# Variances.


def test_variances_reach_the_sample_only_when_velocity_and_rates_both_carry_them():
    vel_var, rate_var = (0.9, 0.8, 0.7), (0.01, 0.02, 0.03)

    def assembled(with_velocity, with_rates, with_exo=True):
        asm = fresh()
        asm.add("rates", 0, (0.1, 0.2, 0.3), rate_var if with_rates else None)
        asm.add("velocity", 0, (1.0, 2.0, 3.0), vel_var if with_velocity else None)
        asm.add("altitude", 0, (3.0,), (4.0,) if with_exo else None)
        (s,) = asm.pop_ready()
        return s.variances

    assert assembled(True, True) == vel_var + rate_var  # u v w p q r, as measured
    assert assembled(True, True, with_exo=False) == vel_var + rate_var
    assert assembled(True, False) is None
    assert assembled(False, True) is None
    assert assembled(False, False) is None


# Arrival order.


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("seed", range(8))
def test_delayed_arrival_gives_the_in_order_samples(samples, model, seed):
    """Each message delayed up to 90 ms (4.5 Dt, under the 100 ms timeout), every topic in
    order but the topics interleaved at random, popping after every message: the filter sees
    exactly the in-order sample sequence."""
    msgs = messages(samples, model)
    ref, _ = feed(fresh(model), msgs)
    assert [key(s, model) for s in ref] == [key(s, model) for s in samples]
    shuffled = delayed(msgs, MAX_DELAY, seed)
    assert shuffled != msgs and per_topic(shuffled) == per_topic(msgs)
    assert sum(a[1] > b[1] for a, b in itertools.pairwise(shuffled)) > 50  # much out of stamp order
    asm = fresh(model)
    out, outcomes = feed(asm, shuffled)
    assert [key(s, model) for s in out] == [key(s, model) for s in ref]
    assert set(outcomes) == {ACCEPTED} and asm.counts["samples"] == len(samples)


def merged(msgs, seed):
    """A uniformly random interleaving of the topics, each kept in its own order (no bound on
    how far one topic lags another)."""
    rng = random.Random(seed)
    topics = {}
    for m in msgs:
        topics.setdefault(m[0], []).append(m)
    heads = dict.fromkeys(topics, 0)
    left = [name for name, q in topics.items() for _ in q]
    rng.shuffle(left)
    out = []
    for name in left:
        out.append(topics[name][heads[name]])
        heads[name] += 1
    return out


def max_lag(msgs):
    """The most a topic's newest stamp trails the newest stamp seen, over the arrival order."""
    newest, lag = {}, 0
    for name, stamp, _ in msgs:
        newest[name] = stamp
        lag = max(lag, max(newest.values()) - min(newest.values()))
    return lag


@pytest.mark.parametrize("model", MODELS)
def test_any_interleaving_keeping_each_topic_in_order_gives_the_in_order_samples(samples, model):
    """The spec's promise for interleavings (it replaces the previous version's 'any
    permutation', which breaks each topic's order, the 'incomplete' rule's premise). A random
    merge lags a topic well beyond the 100 ms timeout, so the timeout is taken longer than the
    flight here: short of it (the delayed-arrival tests) nothing times out."""
    msgs = messages(samples, model)
    cfg = replace(CFG, timeout=10.0)
    ref = [key(s, model) for s in samples]
    for seed in range(4):
        shuffled = merged(msgs, seed)
        assert per_topic(shuffled) == per_topic(msgs) and max_lag(shuffled) > 2 * TIMEOUT
        for pop_each in (True, False):
            asm = fresh(model, cfg)
            out, outcomes = feed(asm, shuffled, pop_each=pop_each, flush=False)
            assert keys(out, model) == ref, (seed, pop_each)
            assert set(outcomes) == {ACCEPTED} and asm.waiting == 0


def messy(samples, model, seed):
    """A flight's messages through a lossy transport, then replayed in order: delays up to 150 ms
    (beyond the timeout), 5% lost, 2% NaN, 3% sent twice, and a straggler after the reset: the
    first run's last non-rates message (every copy of it) held back in flight until after the
    replay's first two rates (the second continues the first, far from the old run: it resets)
    and before the first replay message of its own topic, so every topic keeps its own order. It
    is newer than its topic's last input, so 'old' (a copy of that last input, at its stamp, would
    mean the topic went back)."""
    rng = random.Random(seed)
    out = []
    for name, stamp, values in delayed(messages(samples, model), 150 * MS, seed):
        u = rng.random()
        if u < 0.05:
            continue
        if u < 0.07:
            values = (math.nan,) + tuple(values[1:])
        out.append((name, stamp, values))
        if 0.07 <= u < 0.10:
            out.append((name, stamp, values))
    replay = messages(samples, model)
    name, stamp, _ = next(m for m in reversed(out) if m[0] != "rates")
    straggler = next(m for m in replay if m[:2] == (name, stamp))  # its finite values
    out = [m for m in out if m[:2] != (name, stamp)]
    return out + [replay[0], replay[3], straggler] + replay[1:3] + replay[4:]


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("seed", range(3))
def test_the_same_messages_in_the_same_order_give_the_same_samples_whenever_pop_ready_is_called(samples, model, seed):
    msgs = messy(samples, model, seed)
    ref_asm = fresh(model)
    ref, ref_outcomes = feed(ref_asm, msgs, pop_each=True)
    assert all(ref_asm.counts[k] > 0 for k in ("nonfinite", "old", "duplicate", "incomplete", "resets"))
    assert ref.count(RESET) == 1
    at = len(msgs) - 3 * len(samples) + 1  # the straggler, after the replay's rates 0 and 1
    assert ref_outcomes[at - 2 : at + 1] == [HELD, RESET, OLD] and ref_outcomes.count(OLD) == 1
    assert keys(ref, model)[ref.index(RESET) + 1 :] == [key(s, model) for s in samples]
    rng = random.Random(seed)
    calls = [(i, rng.random() < 0.3) for i in range(len(msgs))]
    schedules = {"never": False, "every 7": lambda i: i % 7 == 0, "random": lambda i: calls[i][1]}
    for what, pop_each in schedules.items():
        asm = fresh(model)
        out, outcomes = feed(asm, msgs, pop_each=pop_each)
        assert keys(out, model) == keys(ref, model), what
        assert outcomes == ref_outcomes and asm.counts == ref_asm.counts, what


@pytest.mark.parametrize("model", MODELS)
def test_a_flight_replayed_twice_with_delayed_arrival_gives_its_samples_twice(samples, model):
    """Replayed after a pause longer than the delay."""
    msgs = messages(samples, model)
    span = samples[-1].stamp - samples[0].stamp + DT + MAX_DELAY
    arrival = [m[1] for m in msgs] + [m[1] + span for m in msgs]
    ref = [key(s, model) for s in samples]
    for seed in range(4):
        asm = fresh(model)
        out, _ = feed(asm, delayed(msgs + msgs, MAX_DELAY, seed, arrival))
        assert keys(out, model) == ref + [RESET] + ref
        assert asm.counts["resets"] == 1 and asm.counts["incomplete"] == 0


@pytest.mark.parametrize("model", MODELS)
def test_a_flight_replayed_with_no_pause_and_delayed_arrival_gives_the_whole_replay(samples, model):
    """The replay starts while the first run's last inputs are in flight: the replay comes out
    whole (the first run's stragglers dropped 'old', each topic until its own time goes back,
    not taken as the replay's future), and the first run is the in-order samples cut short at
    the reset: by its samples still waiting for an input (discarded, counted 'incomplete') and
    by those whose rates were still in flight (dropped 'old')."""
    msgs = messages(samples, model)
    both = msgs + msgs
    span = samples[-1].stamp - samples[0].stamp + DT
    arrival = [m[1] for m in msgs] + [m[1] + span for m in msgs]
    ref = [key(s, model) for s in samples]
    cut, triggers, olds = set(), set(), set()
    for seed in range(6):
        order = [i for _, _, i in delayed([(m[0], m[1], i) for i, m in enumerate(both)], MAX_DELAY, seed, arrival)]
        arrived = [both[i] for i in order]
        assert arrived == delayed(both, MAX_DELAY, seed, arrival)
        asm = fresh(model)
        out, outcomes = feed(asm, arrived)
        assert out.count(RESET) == 1
        i = out.index(RESET)
        assert keys(out, model)[i + 1 :] == ref
        assert keys(out, model)[:i] == ref[:i] and i >= len(ref) - 5
        r = outcomes.index(RESET)
        assert order[r] >= len(msgs) and outcomes.count(RESET) == 1 and asm.counts["resets"] == 1
        triggers.add(arrived[r][0])
        # A topic's first replay input is held if it comes before the reset (far from its stream).
        firsts = {min(j for j in order if j >= len(msgs) and both[j][0] == name) for name in asm.required}
        assert all(
            o == ACCEPTED or (o == HELD and j in firsts)
            for j, o in zip(order, outcomes)
            if j >= len(msgs) and o is not RESET
        )
        assert asm.counts[STAMP] == 0
        assert all(o == (ACCEPTED if k < r else OLD) for k, (j, o) in enumerate(zip(order, outcomes)) if j < len(msgs))
        # The cut samples: each with an input waiting at the reset is counted 'incomplete' once
        # (its rates waiting or not: test_inputs_waiting_without_their_rates_at_a_reset_are_counted_incomplete);
        # those whose inputs all came after it are dropped 'old' and counted nowhere. Nothing else
        # is incomplete (no topic lags by the timeout).
        waiting = (
            {both[j][1] for j in order[:r] if j < len(msgs) and both[j][1] >= samples[i].stamp}
            if i < len(ref)
            else set()
        )
        late_rates = sum(1 for j in order[r:] if j < len(msgs) and both[j][0] == "rates")
        assert len(ref) - i - late_rates <= len(waiting) <= len(ref) - i
        assert asm.counts["incomplete"] == len(waiting)
        assert asm.counts[DUPLICATE] == 0 and asm.counts[OLD] == outcomes.count(OLD)
        cut.add(len(ref) - i)
        olds.add(asm.counts[OLD])
    assert len(cut) > 1 and max(cut) > 0  # the seeds do cut the first run
    assert max(olds) > 0  # and leave stragglers
    assert len(triggers) > 1  # and the reset comes on different topics


# Decisions taken in add(), whenever pop_ready() is called; stragglers across a reset.


def test_the_timeout_does_not_depend_on_when_pop_ready_is_called():
    """A topic lagging by more than the timeout: its late (in-order) inputs come too late for
    the samples timed out meanwhile, whether or not pop_ready() ran in between (the previous
    version timed out in pop_ready(), which the node calls on a wall-clock timer)."""
    s = [synthetic(k) for k in range(7)]
    msgs = [m for k in range(7) for m in s[k][:2]] + [s[k][2] for k in range(7)]  # altitude lags 120 ms
    each, each_outcomes = feed(fresh(), msgs, pop_each=True)
    once, once_outcomes = feed(fresh(), msgs, pop_each=False)
    assert [x.stamp for x in each] == [k * DT for k in range(1, 7)]  # 0 timed out, as the rule says
    assert [x.stamp for x in once] == [x.stamp for x in each]
    assert once_outcomes == each_outcomes and once_outcomes[14] != ACCEPTED  # altitude 0: too late


@pytest.mark.parametrize("model", MODELS)
def test_a_straggler_of_the_previous_run_does_not_wipe_out_the_replay(samples, model):
    msgs = messages(samples, model)
    straggler = msgs[-1]  # run 1's last exogenous input, delayed
    arrived = msgs[:-1] + [msgs[0], msgs[3], straggler] + msgs[1:3] + msgs[4:]  # after the replay's reset
    asm = fresh(model)
    out, outcomes = feed(asm, arrived)
    assert outcomes[len(msgs) - 1 : len(msgs) + 2] == [HELD, RESET, OLD]
    ref = [key(s, model) for s in samples]
    # An earlier version took the straggler as the replay's 2.00 s future, and the replay's
    # other 100 samples were given up 'incomplete'.
    assert keys(out, model) == ref[:-1] + [RESET] + ref
    # Run 1's last sample, waiting for the straggler at the reset, is discarded as 'incomplete'.
    assert asm.counts[OLD] == 1 and asm.counts["incomplete"] == 1
    assert asm.old_run == {} and set(outcomes[len(msgs) + 2 :]) == {ACCEPTED}


def restarted(start=0, run=50, lag=4):
    """An assembler whose first run went 0..(run-1) Dt, its velocity and altitude topics lagging
    ``lag`` samples behind the rates (their last ``lag`` inputs still in flight), and whose rates
    topic has just gone back to ``start`` (its inputs at ``start`` and ``start`` + Dt): the rates
    still waiting are discarded, counted 'incomplete', and the two other topics are still on the
    old run, at their newest stamp."""
    asm = fresh()
    first = [m for k in range(run) for m in synthetic(k) if m[0] == "rates" or k < run - lag]
    out, _ = feed(asm, first, flush=False)
    end = (run - lag - 1) * DT
    assert stamps(out) == [k * DT for k in range(run - lag)] and asm.last == end
    assert queued(asm)["rates"] == [k * DT for k in range(run - lag, run)]
    went_back(asm, start // DT)
    assert asm.pop_ready() == [RESET] and asm.counts["incomplete"] == lag
    assert asm.old_run == {"velocity": end, "altitude": end}
    assert queued(asm) == {"rates": [start, start + DT], "velocity": [], "altitude": []} and asm.newest == start + DT
    return asm


def test_a_topic_still_on_the_old_run_has_its_inputs_dropped_as_old_until_it_goes_back():
    """Velocity and altitude are still on the old run, their newest stamp 900 ms: their inputs
    stamped above it are late inputs of that run (in order), dropped 'old' even after the old
    run's end, and the new run's time does not move; each raises the topic's old-run stamp. An
    input at or below that stamp, by any amount (an earlier rule wanted more than backward_jump),
    means the topic's time went back: it starts the topic's new run."""
    end = 45 * DT
    for name, other in (("velocity", "altitude"), ("altitude", "velocity")):
        asm = restarted()
        values = {m[0]: m[2] for m in synthetic(0)}
        for stamp in (end + 1, 46 * DT, 47 * DT, 49 * DT, 49 * DT + TOL + 1):
            assert asm.add(name, stamp, values[name]) == OLD, (name, stamp)
        assert asm.waiting == 2 and asm.newest == DT and asm.counts[OLD] == 5
        assert asm.old_run == {name: 49 * DT + TOL + 1, other: end}
        assert asm.add(name, 2 * 49 * DT, values[name]) == OLD
        assert asm.old_run[name] == 2 * 49 * DT and asm.counts[OLD] == 6 and asm.newest == DT
        assert asm.add(name, 0, values[name]) == ACCEPTED  # it went back: its new run
        assert asm.old_run == {other: end} and asm.add(other, 46 * DT, values[other]) == OLD
        assert asm.add(other, 0, values[other]) == ACCEPTED
        (s,) = asm.pop_ready()  # the new run's sample 0
        assert asm.old_run == {} and s.stamp == 0 and s.measured == values["velocity"] + values["rates"]
    for back in (0, 1, TOL, JUMP - 1, JUMP, JUMP + 1):  # at or below 900 ms: gone back
        asm = restarted()
        assert asm.add("velocity", end - back, (1.0, 1.0, 1.0)) == ACCEPTED, back
        assert asm.old_run == {"altitude": end} and queued(asm)["velocity"] == [end - back]
    asm = restarted()
    assert asm.add("velocity", 47 * DT, (1.0, 1.0, 1.0)) == OLD  # raises its stamp to 940 ms
    assert asm.add("velocity", 46 * DT, (1.0, 1.0, 1.0)) == ACCEPTED  # above 900 ms, below 940 ms
    assert asm.old_run == {"altitude": end} and queued(asm)["velocity"] == [46 * DT]


def test_every_topic_is_on_the_new_run_once_the_new_run_is_timeout_old():
    """The altitude topic went silent after 100 ms (its old-run stamp), the rates and velocity
    went on to 980 ms, and the run restarted at 300 ms: the new run's altitude inputs lie above
    100 ms, so they count as late inputs of the old run, 'old' (raising its stamp), up to 400 ms,
    when the new run's newest stamp is exactly ``timeout`` past 300 ms. Once it is more than that,
    every topic is on the new run: altitude is accepted from 420 ms, and the new run's samples
    come out from there (300..400 ms lost, 'incomplete')."""
    asm = fresh()
    feed(asm, [m for k in range(50) for m in (synthetic(k) if k < 6 else synthetic(k)[:2])], flush=False)
    assert asm.last == 43 * DT and asm.newest_by_input["altitude"] == 5 * DT
    went_back(asm, 15)  # 560 ms back
    assert asm.old_run == {"velocity": 49 * DT, "altitude": 5 * DT} and asm.run_start == 15 * DT
    incomplete = asm.counts["incomplete"]
    msgs = synthetic(15)[1:] + synthetic(16)[1:] + [m for k in range(17, 40) for m in synthetic(k)]
    out, outcomes = feed(asm, msgs)
    assert outcomes == [OLD if name == "altitude" and stamp <= 20 * DT else ACCEPTED for name, stamp, _ in msgs]
    assert stamps(out) == [RESET] + [k * DT for k in range(21, 40)]
    assert asm.old_run == {} and asm.counts["incomplete"] - incomplete == 6 and asm.waiting == 0


def test_each_topic_leaves_the_old_run_with_its_own_first_input_of_the_new_run():
    """The old run's in-flight tail (velocity and altitude 920..980 ms) arrives after the reset,
    each topic in its own order, interleaved with the new run: dropped 'old' until its topic has
    gone back, the new run's inputs all accepted (over the old run's span too), the new run
    whole and only the old run's samples waiting at the reset lost."""
    asm = restarted()
    late = {
        name: [(m, OLD) for k in range(46, 50) for m in synthetic(k) if m[0] == name]
        for name in ("velocity", "altitude")
    }
    new = [
        (m, ACCEPTED) for k in range(60) for m in synthetic(k) if m[0] != "rates" or k > 1
    ]  # its rates 0 and 20 ms came with restarted()
    # velocity's tail, velocity 0 (it goes back), altitude's tail around velocity 20 ms, altitude 0, ...
    arrived = late["velocity"] + new[:1] + late["altitude"][:2] + new[2:3] + late["altitude"][2:] + new[1:2] + new[3:]
    msgs = [m for m, _ in arrived]
    assert per_topic(msgs) == per_topic([m for m, _ in late["velocity"] + late["altitude"] + new])
    out, outcomes = feed(asm, msgs)
    assert outcomes == [o for _, o in arrived] and asm.counts[OLD] == 8
    assert stamps(out) == [k * DT for k in range(60)] and asm.old_run == {}
    assert asm.counts["incomplete"] == 4 and asm.counts[DUPLICATE] == 0 and asm.waiting == 0


def test_a_straggler_within_backward_jump_of_the_new_run_does_not_wipe_it_out():
    """The new run restarts at 380 ms (520 ms back); its rates and velocity reach 460 ms before
    the altitude topic, lagging, delivers the old run's tail 920..980 ms: the first is within
    backward_jump of the new run. An earlier rule took it as the new run's input, out of its
    topic's order, and the new run's samples up to its stamp were dropped 'incomplete' (though
    they complete). The altitude topic is still on the old run: 'old'."""
    asm = restarted(start=19 * DT)
    head = [
        m for k in range(19, 24) for m in synthetic(k)[:2] if m[0] != "rates" or k > 20
    ]  # rates 380 and 400 came with restarted()
    stragglers = [synthetic(k)[2] for k in range(46, 50)]
    rest = [synthetic(k)[2] for k in range(19, 24)] + [m for k in range(24, 50) for m in synthetic(k)]
    out, outcomes = feed(asm, head, flush=False)
    assert out == [] and asm.newest == 23 * DT and stragglers[0][1] - asm.newest < JUMP
    more, more_outcomes = feed(asm, stragglers + rest, flush=False)
    out += more
    assert outcomes + more_outcomes == [ACCEPTED] * len(head) + [OLD] * 4 + [ACCEPTED] * len(rest)
    assert asm.counts["incomplete"] == 4 and asm.waiting == 0  # the old run's waiting rates only
    assert stamps(out) == [k * DT for k in range(19, 50)]


def test_a_topic_silent_before_a_reset_rejoins_the_new_run():
    """The altitude topic went silent after 480 ms, the rates and velocity went on to 680 ms
    (samples timed out, the last at 560 ms), and the run restarted at 0: altitude went back by
    only 480 ms, less than backward_jump, and that is enough to leave the old run (an earlier rule
    wanted more than backward_jump, so altitude's 50 new-run inputs were 'old' and the whole new
    run lost)."""
    asm = fresh()
    feed(asm, [m for k in range(35) for m in (synthetic(k) if k < 25 else synthetic(k)[:2])], flush=False)
    assert asm.last == 28 * DT and asm.newest_by_input["altitude"] == 24 * DT
    went_back(asm, 0)
    assert asm.old_run == {"velocity": 34 * DT, "altitude": 24 * DT}
    out, outcomes = feed(asm, synthetic(0)[1:] + synthetic(1)[1:] + [m for k in range(2, 50) for m in synthetic(k)])
    assert stamps(out) == [RESET] + [k * DT for k in range(50)]
    assert set(outcomes) == {ACCEPTED} and asm.old_run == {}


def test_inputs_waiting_without_their_rates_at_a_reset_are_counted_incomplete():
    """Everything waiting at a reset is counted, inputs whose rates never came once per stamp:
    here the old run's sample at 1000 ms, its rates lost, its velocity and altitude waiting, is
    counted once (an earlier version counted it nowhere)."""
    asm = fresh()
    feed(asm, [m for k in range(50) for m in synthetic(k)] + synthetic(50)[1:], flush=False)
    assert queued(asm) == {"rates": [], "velocity": [50 * DT], "altitude": [50 * DT]}
    went_back(asm, 0)
    out, _ = feed(asm, synthetic(0)[1:] + synthetic(1)[1:])
    assert stamps(out) == [RESET, 0, DT]
    assert asm.counts["incomplete"] == 1


def test_a_sample_waiting_with_its_rates_at_a_reset_is_counted_once():
    asm = fresh()
    feed(asm, [m for k in range(30) for m in synthetic(k)] + synthetic(30)[:2], flush=False)
    assert queued(asm) == {"rates": [30 * DT], "velocity": [30 * DT], "altitude": []}
    assert asm.counts["incomplete"] == 0
    went_back(asm, 0)
    assert asm.counts["incomplete"] == 1  # fails: 2


# Stamps far from their topic's stream.


@pytest.mark.parametrize("name", ["rates", "velocity"])
@pytest.mark.parametrize("off", [10**15, -(10**9), JUMP + 1, -JUMP - 1])
def test_one_input_far_from_its_stream_is_one_outlier(name, off):
    """Sample 20's input stamped ``off`` from its topic's stream, sample 19 (1e6 s ahead, 1 s
    old, just beyond backward_jump either way), is held, then dropped 'stamp' when its topic's
    next input does not continue it: no reset, and only sample 20 (missing that input) is lost."""
    msgs = [m for k in range(30) for m in synthetic(k)]
    at = msgs.index(next(m for m in synthetic(20) if m[0] == name))
    msgs[at] = (name, 19 * DT + off, msgs[at][2])
    asm = fresh()
    out, outcomes = feed(asm, msgs)
    assert outcomes[at] == HELD and outcomes.count(HELD) == 1 and set(outcomes) == {ACCEPTED, HELD}
    assert stamps(out) == [k * DT for k in range(30) if k != 20]
    assert asm.counts[STAMP] == 1 and asm.counts["resets"] == 0 and asm.counts["incomplete"] == 1
    assert asm.last_outlier == (name, 19 * DT + off, 19 * DT) and asm.held == 0


@pytest.mark.parametrize("shift", [JUMP, -JUMP])
def test_an_input_backward_jump_from_its_stream_is_in_it(shift):
    asm = fresh()
    feed(asm, [m for k in range(30) for m in synthetic(k)], flush=False)
    assert asm.add("velocity", 29 * DT + shift, (1.0, 1.0, 1.0)) == (ACCEPTED if shift > 0 else OLD)


def test_a_sustained_jump_forward_is_a_gap_and_loses_nothing():
    """Every topic 2 s ahead from sample 10 on (a link that came back): each topic's first input
    there is held, the next continues it, and every sample is kept."""
    msgs = [m for k in range(20) for m in synthetic(k, stamp=k * DT + (2 * 10**9 if k >= 10 else 0))]
    asm = fresh()
    out, outcomes = feed(asm, msgs)
    assert outcomes[30:33] == [HELD] * 3 and outcomes.count(HELD) == 3
    assert len(out) == 20 and RESET not in out
    assert asm.counts[STAMP] == 0 and asm.counts["incomplete"] == 0 and asm.counts["resets"] == 0


def test_a_held_input_nothing_follows_is_an_outlier_at_flush_and_at_discard_unless_kept():
    for end in ("flush", "discard"):
        asm = fresh()
        feed(asm, [m for k in range(40) for m in synthetic(k)] + synthetic(40)[:2], flush=False)
        assert asm.add("rates", 0, (0.0, 0.0, 0.0)) == HELD and asm.held == 1
        asm.pop_ready(flush=True) if end == "flush" else asm.discard()
        assert asm.held == 0 and asm.counts[STAMP] == 1 and asm.counts["incomplete"] == 1, end
        assert asm.last_outlier == ("rates", 0, 40 * DT) and asm.counts["resets"] == 0
    asm = fresh()  # a flush that only guesses the data ended
    feed(asm, [m for k in range(40) for m in synthetic(k)], flush=False)
    assert asm.add(*synthetic(0)[0]) == HELD
    assert asm.pop_ready(flush=True, keep_held=True) == [] and asm.held == 1
    assert asm.add(*synthetic(1)[0]) == RESET and asm.counts[STAMP] == 0


def test_discard_counts_the_samples_complete_but_not_popped_and_those_waiting():
    asm = fresh()
    for m in [m for k in range(5) for m in synthetic(k)] + synthetic(5)[:2]:
        asm.add(*m)  # nobody pops
    assert len(asm.ready) == 5 and asm.waiting == 2
    asm.discard()
    assert asm.counts["incomplete"] == 6 and asm.counts["samples"] == 0 and asm.ready == [] and asm.waiting == 0


@pytest.mark.parametrize("seed", range(3))
def test_every_input_is_counted_once_whatever_its_stamp(seed):
    """Random stamps (near the stream, far from it, negative, repeated) and values (NaN among
    them): every input offered is accepted, dropped for one reason or still held, and counted
    as such; flushed, nothing is held and nothing waits."""
    rng = random.Random(seed)
    asm = fresh()
    for offered, k in enumerate(range(400), start=1):
        name = rng.choice(asm.required)
        stamp = rng.choice(
            [
                k * DT,
                k * DT,
                k * DT - rng.randrange(JUMP),
                rng.randrange(-(10**12), 10**12),
                rng.choice([0, -1, 2**62]),
                (k - 1) * DT,
            ]
        )
        values = [
            rng.choice([1.0] * 20 + [math.nan, 1e30, -0.0, 5e-324]) for _ in range(3 if name != "altitude" else 1)
        ]
        outcome = asm.add(name, stamp, values)
        assert outcome in (ACCEPTED, HELD, NONFINITE, OLD, DUPLICATE, RESET)
        asm.pop_ready(flush=rng.random() < 0.05)
        c = asm.counts
        assert offered == sum(c[k] for k in (ACCEPTED, NONFINITE, OLD, DUPLICATE, STAMP)) + asm.held
    asm.pop_ready(flush=True)
    assert asm.held == 0 and asm.waiting == 0
    assert all(asm.counts[k] > 0 for k in (ACCEPTED, NONFINITE, OLD, DUPLICATE, STAMP)), asm.counts


# Inputs whose rates never come.


def test_inputs_whose_rates_never_came_wait_until_the_rates_topic_moved_past_them():
    """Counted 'incomplete' once for the stamp, not once per input."""
    asm = fresh()
    feed(asm, synthetic(0), flush=False)
    for m in synthetic(1)[1:]:  # the rates at 1 is lost
        assert asm.add(*m) == ACCEPTED
    assert asm.pop_ready() == [] and asm.counts["incomplete"] == 0
    assert queued(asm) == {"rates": [], "velocity": [DT], "altitude": [DT]}  # it may still come
    asm.add(*synthetic(2)[0])  # the rates topic moved past 1
    assert asm.counts["incomplete"] == 1
    assert queued(asm) == {"rates": [2 * DT], "velocity": [], "altitude": []}
    out, _ = feed(asm, synthetic(2)[1:], flush=False)
    assert [s.stamp for s in out] == [2 * DT] and asm.counts["incomplete"] == 1


def test_inputs_whose_rates_went_silent_time_out_once_per_stamp():
    asm = fresh()
    feed(asm, synthetic(0), flush=False)
    for k in range(1, 8):  # the rates topic is silent from 1
        for m in synthetic(k)[1:]:
            asm.add(*m)
        assert asm.counts["incomplete"] == max(0, k - 6)  # 1 goes at 140 ms (> 100 ms newer)
    assert queued(asm)["velocity"] == queued(asm)["altitude"] == [k * DT for k in range(2, 8)]
    assert asm.pop_ready() == [] and asm.counts["samples"] == 1


@pytest.mark.parametrize("how", ["rates moved past", "flush"])
def test_inputs_whose_rates_never_came_are_counted_once_per_stamp_however_many(how):
    asm = fresh()
    feed(asm, synthetic(0), flush=False)
    for k in (1, 2):  # the rates at 1 and 2 are lost
        for m in synthetic(k)[1:]:
            asm.add(*m)
    if how == "flush":
        assert asm.pop_ready(flush=True) == []
    else:
        asm.add(*synthetic(3)[0])
    assert asm.counts["incomplete"] == 2


# End to end.


def bits(estimates):
    """Estimates as text that differs whenever any float differs in any bit (repr round-trips)."""
    return [repr(astuple(e)) for e in estimates]


def run(cfg, model, samples):
    est = Estimator(replace(cfg, model=model))
    out = [est.add(s) for s in samples]
    assert out[0] is None and all(e is not None for e in out[1:])
    return out[1:]


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("arrival", ["in_order", "delayed"])
def test_assembled_flight_gives_the_filter_bit_identical_estimates(cfg, samples, model, arrival):
    msgs = messages(samples, model)
    if arrival == "delayed":
        msgs = delayed(msgs, MAX_DELAY, seed=2024)
    asm = fresh(model, read_assembler(load_params(str(ESTIMATOR_FILE))))
    assembled, _ = feed(asm, msgs)
    assert [key(s, model) for s in assembled] == [key(s, model) for s in samples]
    assert all(type(s.stamp) is int for s in assembled)
    assert asm.counts["samples"] == len(samples) == 101
    direct = run(cfg, model, samples)
    via = run(cfg, model, assembled)
    assert bits(via) == bits(direct)
    assert [e.stamp for e in via] == [s.stamp for s in samples[1:]]


@pytest.mark.parametrize("late_by, joins", [(4, True), (5, True), (6, False)])
def test_a_topic_may_arrive_out_of_its_own_order_within_reorder(late_by, joins):
    """With reorder = 0.1 s (5 samples), an input overtaken by up to 5 newer ones of its own
    topic still completes its sample; overtaken by more, the sample is given up 'incomplete'."""
    asm = fresh(cfg=replace(CFG, reorder=0.1, timeout=1.0))
    held = synthetic(3)[1]  # sample 3's velocity arrives late
    msgs = [m for k in range(12) for m in synthetic(k) if m != held]
    at = msgs.index(synthetic(3 + late_by)[1]) + 1  # after the velocity of sample 3 + late_by
    out, outcomes = feed(asm, msgs[:at] + [held] + msgs[at:])
    assert [s.stamp for s in out] == [k * DT for k in range(12) if joins or k != 3]
    assert asm.counts["incomplete"] == (0 if joins else 1)
    assert outcomes[at] == (ACCEPTED if joins else OLD)  # the samples after it went on
