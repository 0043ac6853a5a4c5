"""Joining per-topic inputs into complete samples, by stamp, in a way replay speed cannot change.

Each input (``rates``, ``velocity``, ``lateral_acceleration``, ``altitude``) arrives on its own
topic with its own stamp (integer nanoseconds). A sample is defined by a ``rates`` input (the
IMU): its time is that stamp, and the other inputs join it when their stamps lie within
``tolerance`` of it. Inputs wait in one queue per topic, in stamp order; samples leave in stamp
order. Every decision is taken when an input arrives (never when the caller happens to ask for
samples) and on the data's own stamps (never on a wall clock), so the same messages in the
same order give the same samples at any replay rate, and any interleaving of the topics that
keeps each topic in its own order gives the same samples too.

Rules (the counters name them):

* ``nonfinite``: an input holding NaN or inf is dropped.
* ``old``: an input older than the last sample handed out is dropped (it can no longer be
  used without rewinding the filter); ``duplicate``: one within ``tolerance`` of that sample,
  or of an input of the same topic still waiting, is dropped.
* ``incomplete``: a sample that cannot be completed is dropped whole: when every missing input
  has delivered a stamp more than ``reorder`` seconds newer (a topic arrives in order, up to
  that much reordering, so its message for this stamp will not come); for an input that went
  silent, once data ``timeout`` seconds newer has arrived on any topic; or at
  ``pop_ready(flush=True)``. Inputs whose ``rates`` never came are dropped
  the same way (counted once per stamp). The filter then propagates across the gap to the
  next complete sample, losing nothing but that sample's information.
* ``stamp``: an input whose stamp is far from its topic's stream is one outlier, unless the
  stream itself moved. A topic's inputs come every Dt (0.02 s in Table 1), in stamp order up
  to ``reorder``, and a gap of lost messages is a few Dt: an input more than ``backward_jump``
  seconds (25 Dt) from its topic's newest input, either way, is not its stream's next one. It
  is held, and the topic's next input decides: if that one continues it (newer, and within
  ``backward_jump`` of it), two consecutive inputs agree with each other and not with the
  stream, which a wrong stamp cannot do (a corrupted stamp lands within ``backward_jump`` of
  the one before it by chance only), so the stream moved and both go on as below, the held
  one first; else the held one is dropped, counted ``stamp``. Once, an outlier; twice in a
  row, the stream: the rule the filter's innovation gate applies to values. A held input
  that nothing follows (``pop_ready(flush=True)``, :meth:`discard`) is dropped the same way.
  A topic with no input yet in this run has no stream to be far from. The rule needs
  ``backward_jump`` to span several sample intervals: a slower stream needs it raised.
* ``resets``: an input (so confirmed, as above) more than ``backward_jump`` seconds older than
  the last sample handed out means time went back (a bag that loops, a restarted simulator):
  everything waiting is discarded (counted ``incomplete``) and the input starts the new run.
  ``pop_ready`` then yields ``RESET`` between the last sample of the old run and the first of
  the new one, where the caller restarts its filter, so the old run's completed samples are
  used however late the caller asks for them. Each other topic is still on the old run until
  its own time goes back too: until then its inputs newer than its last one (late inputs of
  the old run, in order) are dropped as ``old``. Late inputs are in flight, so once the new
  run is ``timeout`` old every topic counts as on the new run.

Every input offered is counted once, when its fate is known: ``accepted`` (into a queue: it
then ends in a sample or in an ``incomplete`` one), ``nonfinite``, ``old``, ``duplicate`` or
``stamp``; :attr:`SampleAssembler.held` are those still undecided.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from .estimator import Sample, all_finite
from .params import ParameterError, Reader

ACCEPTED, NONFINITE, OLD, DUPLICATE, STAMP, RESET = "accepted", "nonfinite", "old", "duplicate", "stamp", "reset"
HELD = "held"  # add()'s outcome for an input far from its topic's stream: the topic's next input decides
EXO_INPUT = {"ratio": "lateral_acceleration", "kelsey": "altitude"}


@dataclass(frozen=True)
class AssemblerConfig:
    tolerance: float  # s: stamps closer than this belong to one sample
    reorder: float  # s: how far one topic's inputs may arrive out of their own order
    timeout: float  # s of data time a sample may wait for a silent input
    backward_jump: float  # s: an input this far from its topic's stream is an outlier unless the next
    # continues it; this much older than the last sample, it restarts the run


NO_VELOCITY = (None, (math.nan,) * 3, (math.nan,) * 3)  # the IMU alone: u v w unmeasured (and their variances)


def read_assembler(params: Mapping[str, Any]) -> AssemblerConfig:
    r = Reader(params, "estimator.input.")
    cfg = AssemblerConfig(**{k: r.get(k) for k in ("tolerance", "reorder", "timeout", "backward_jump")})
    r.check_unknown()
    if not cfg.tolerance < cfg.timeout:
        raise ParameterError(
            f"parameter 'estimator.input.tolerance' = {cfg.tolerance!r}: must be below "
            f"estimator.input.timeout = {cfg.timeout!r}"
        )
    return cfg


class SampleAssembler:
    """Queues inputs per topic and hands out complete samples in stamp order."""

    def __init__(self, model: str | Iterable[str], cfg: AssemblerConfig) -> None:
        """``model``: the paper form's model name, or the inputs needed (estimator.required_inputs)."""
        self.required = ("rates", "velocity", EXO_INPUT[model]) if isinstance(model, str) else tuple(model)
        self.others = self.required[1:]
        self.tol = round(cfg.tolerance * 1e9)
        self.reorder = max(self.tol, round(cfg.reorder * 1e9))
        self.timeout = round(cfg.timeout * 1e9)
        self.jump = round(cfg.backward_jump * 1e9)
        self.counts = dict.fromkeys((ACCEPTED, NONFINITE, OLD, DUPLICATE, STAMP, "incomplete", "resets", "samples"), 0)
        self.holding: dict[str, tuple] = {}  # topic -> its input far from its stream, until the next decides
        self.last_outlier = None  # (topic, stamp, its stream's stamp) of the last input dropped 'stamp'
        self.clear()

    def clear(self) -> None:
        """Forget everything waiting and the last sample handed out (counters are kept; held
        inputs too: at a reset, the other topics' are the new run's first)."""
        # topic -> [(stamp, values, variances, imu extras)]
        self.queues: dict[str, list[tuple]] = {name: [] for name in self.required}
        self.ready: list[Sample | str] = []
        self.last = None  # stamp of the last sample handed out (or dropped)
        self.newest = None  # newest stamp seen since the last clear
        self.newest_by_input: dict[str, int] = {}
        self.old_run: dict[str, int] = {}  # topic -> its newest stamp, while it is still on the old run
        self.run_start = None  # stamp of the input that started this run after a reset
        self._orphan_stamp = None

    @property
    def waiting(self) -> int:
        """How many inputs wait for their sample to complete."""
        return sum(len(q) for q in self.queues.values())

    @property
    def held(self) -> int:
        """How many inputs, far from their topic's stream, wait for the next to decide."""
        return len(self.holding)

    def discard(self) -> None:
        """Drop everything waiting and held, counted (a restart the caller asked for): held inputs
        as ``stamp``, samples waiting or complete but not yet popped as ``incomplete``."""
        self._drop_held()
        self._discard_waiting()
        self.counts["incomplete"] += sum(1 for s in self.ready if s is not RESET)
        self.clear()

    def add(
        self,
        name: str,
        stamp: int,
        values: Iterable[float],
        variances: Iterable[float] | None = None,
        specific_force: Iterable[float] | None = None,
        attitude: Iterable[float] | None = None,
    ) -> str:
        """Offer one input; returns ACCEPTED or the reason it was not taken (RESET: restart the filter;
        HELD: far from its topic's stream, decided by the topic's next input).

        ``variances`` (optional, per value) become the sample's measurement variances when both
        the velocity and the rates carry them. The IMU's ``specific_force`` (a_x a_y a_z) and
        ``attitude`` (phi, theta), when given with the rates, go into the sample as they are.
        """
        if name not in self.required:
            raise ValueError(f"input {name!r} is not one of {self.required}")
        entry = (
            stamp,
            tuple(map(float, values)),
            None if variances is None else tuple(map(float, variances)),
            (
                None if specific_force is None else tuple(map(float, specific_force)),
                None if attitude is None else tuple(map(float, attitude)),
            ),
        )
        values, extras = entry[1], entry[3]
        if not all_finite(values + (extras[0] or ()) + (extras[1] or ())):
            self.counts[NONFINITE] += 1
            return NONFINITE
        held = self.holding.pop(name, None)
        if held is not None:
            if held[0] < stamp <= held[0] + self.jump:  # it continues the held one: the stream moved
                first = self._add(name, held)
                outcome = self._add(name, entry)
                return RESET if RESET in (first, outcome) else outcome
            self._drop_held({name: held})
        stream = self.newest_by_input.get(name)
        if stream is not None and abs(stamp - stream) > self.jump:
            self.holding[name] = entry
            return HELD
        return self._add(name, entry)

    def _add(self, name, entry):
        """One input in its topic's stream (``entry`` as queued): the old, duplicate and reset rules."""
        stamp = entry[0]
        outcome = ACCEPTED
        if self.old_run and self.newest - self.run_start > self.timeout:
            self.old_run.clear()
        if name in self.old_run:
            if stamp > self.old_run[name]:  # a late input of the old run
                self.old_run[name] = stamp
                return self._drop(OLD)
            del self.old_run[name]  # this topic has gone back too
        if self.last is not None and stamp <= self.last + self.tol:
            if stamp >= self.last - self.tol:
                return self._drop(DUPLICATE)
            if stamp >= self.last - self.jump:
                return self._drop(OLD)
            self.counts["resets"] += 1
            self._discard_waiting()
            old_run = {n: t for n, t in self.newest_by_input.items() if n != name}
            ready = self.ready
            self.clear()
            self.ready = ready + [RESET]
            self.old_run = old_run
            self.run_start = stamp
            outcome = RESET
        queue = self.queues[name]
        if not queue or queue[-1][0] < stamp - self.tol:  # the usual case: newer than all waiting
            queue.append(entry)
        else:
            i = bisect.bisect_left(queue, (stamp,))
            tol = self.tol
            if (i and abs(queue[i - 1][0] - stamp) <= tol) or (i < len(queue) and abs(queue[i][0] - stamp) <= tol):
                return self._drop(DUPLICATE)
            queue.insert(i, entry)
        if self.newest is None or stamp > self.newest:
            self.newest = stamp
        known = self.newest_by_input.get(name)
        if known is None or stamp > known:
            self.newest_by_input[name] = stamp
        self.counts[ACCEPTED] += 1
        self._settle(False)
        return outcome

    def _drop(self, kind):
        self.counts[kind] += 1
        return kind

    def _drop_held(self, held=None):
        """Drop held inputs (``held``: {topic: entry}; all by default) as ``stamp``."""
        held = self.holding if held is None else held
        for name, entry in held.items():
            self.last_outlier = (name, entry[0], self.newest_by_input.get(name))
            self._drop(STAMP)
        if held is self.holding:
            self.holding = {}

    def _discard_waiting(self):
        """Count what waits as ``incomplete`` (once per stamp): a reset discards it."""
        waiting = [q[0] for q in self.queues["rates"]]  # samples cut off by the reset
        self.counts["incomplete"] += len(waiting)
        self._count_orphans(
            [t for n in self.others for t, *_ in self.queues[n] if not any(abs(t - r) <= self.tol for r in waiting)]
        )

    def pop_ready(self, flush: bool = False, keep_held: bool = False) -> list[Sample | str]:
        """The samples completed since the last call, oldest first, with ``RESET`` where time went
        back; ``flush`` settles everything still waiting: the data ended. ``keep_held``: a flush
        that only guesses so (a live stream gone quiet may resume) leaves each held input to its
        topic's next one, as a slow replay's next pass needs its first input continued."""
        if flush:
            if not keep_held:
                self._drop_held()
            self._settle(flush=True)
        ready, self.ready = self.ready, []
        if ready:
            self.counts["samples"] += sum(1 for s in ready if s is not RESET)
        return ready

    def _moved_on(self, name, stamp):
        return self.newest_by_input.get(name, stamp) > stamp + self.reorder

    def _settle(self, flush):
        queues, tol, others = self.queues, self.tol, self.others
        rates = queues["rates"]
        while rates:
            r = rates[0][0]
            heads, orphans = {}, False
            for n in others:
                q = queues[n]
                if q and q[0][0] <= r + tol:
                    heads[n] = q[0]
                    orphans = orphans or q[0][0] < r - tol
            if orphans:
                self._drop_orphans(lambda t, r=r: t < r - tol)  # their rates will never come
                continue
            if len(heads) == len(others):
                self._take(rates.pop(0), heads)
                continue
            if not (
                flush or self.newest - r > self.timeout or all(self._moved_on(n, r) for n in others if n not in heads)
            ):
                return
            rates.pop(0)
            for n in heads:
                queues[n].pop(0)
            self.counts["incomplete"] += 1
            self.last = r
        # No rates waiting: the others wait for theirs, unless the rates topic moved past them.
        for n in others:
            if queues[n]:
                self._drop_orphans(lambda t: flush or self._moved_on("rates", t) or self.newest - t > self.timeout)
                return

    def _drop_orphans(self, doomed):
        """Drop the inputs without rates that ``doomed(stamp)`` condemns, counted once per stamp."""
        stamps = []
        for name in self.others:
            q = self.queues[name]
            while q and doomed(q[0][0]):
                stamps.append(q.pop(0)[0])
        if stamps:
            self._count_orphans(stamps)

    def _count_orphans(self, stamps):
        for stamp in sorted(stamps):
            if self._orphan_stamp is None or abs(stamp - self._orphan_stamp) > self.tol:
                self.counts["incomplete"] += 1
            self._orphan_stamp = stamp

    def _take(self, rates, heads):
        for n in heads:
            self.queues[n].pop(0)
        stamp, velocity = rates[0], heads.get("velocity", NO_VELOCITY)
        self.last = stamp
        variances = velocity[2] + rates[2] if velocity[2] is not None and rates[2] is not None else None
        lateral, altitude = heads.get("lateral_acceleration"), heads.get("altitude")
        self.ready.append(
            Sample(
                stamp,
                velocity[1] + rates[1],
                math.nan if lateral is None else lateral[1][0],
                math.nan if altitude is None else altitude[1][0],
                variances,
                *rates[3],
            )
        )
