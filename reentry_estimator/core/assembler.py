"""Joining per-topic inputs into complete samples, by stamp, in a way replay speed cannot change.

Each input (``rates``, ``velocity``, ``lateral_acceleration``, ``altitude``) arrives on its own
topic with its own stamp. An input joins the pending sample whose stamps lie within
``tolerance`` of its own; the sample's time is the stamp of its ``rates`` input (the IMU),
so it does not depend on which topic happened to arrive first.

Samples leave in stamp order, and only once every older pending sample is settled, so
arrival order never changes what the filter sees. Every decision is taken on the data's own
time, never on a wall clock: the same messages give the same samples at any replay rate.

Rules (the counters name them):

* ``nonfinite``: an input holding NaN or inf is dropped.
* ``old``: an input older than the last sample handed out is dropped (it can no longer be
  used without rewinding the filter); ``duplicate``: one at that sample's time, or a second
  copy of an input a pending sample already has, is dropped.
* ``incomplete``: a pending sample still missing an input is dropped whole once every missing
  input has delivered a newer stamp (each topic arrives in order, so its message for this
  stamp will never come), or, for an input that went silent, once data ``timeout`` seconds
  newer has arrived on any topic, or at ``pop_ready(flush=True)``. The filter then propagates
  across the gap to the next complete sample, losing nothing but that sample's information.
* ``resets``: an input more than ``backward_jump`` seconds older than the last sample handed
  out means time went back (a bag that loops, a restarted simulator): everything pending is
  discarded, the caller is told to restart the filter, and the input starts the new run.
"""

import math
from dataclasses import dataclass

from .estimator import Sample
from .params import ParameterError, Reader

ACCEPTED, NONFINITE, OLD, DUPLICATE, RESET = "accepted", "nonfinite", "old", "duplicate", "reset"
INPUTS = ("rates", "velocity", "lateral_acceleration", "altitude")
EXO_INPUT = {"ratio": "lateral_acceleration", "kelsey": "altitude"}


@dataclass(frozen=True)
class AssemblerConfig:
    tolerance: float       # s: stamps closer than this belong to one sample
    timeout: float         # s of data time an incomplete sample may wait
    backward_jump: float   # s: an input this much older than the last sample restarts the run


def read_assembler(params):
    r = Reader(params, "estimator.input.")
    cfg = AssemblerConfig(tolerance=r.number("tolerance", nonnegative=True),
                          timeout=r.number("timeout", positive=True),
                          backward_jump=r.number("backward_jump", positive=True))
    r.check_unknown()
    if not cfg.tolerance < cfg.timeout:
        raise ParameterError(f"parameter 'estimator.input.tolerance' = {cfg.tolerance!r}: must be below "
                         f"estimator.input.timeout = {cfg.timeout!r}")
    return cfg


class _Pending:
    __slots__ = ("stamps", "values", "variances")

    def __init__(self):
        self.stamps = {}
        self.values = {}
        self.variances = {}


class SampleAssembler:
    """Buffers inputs by stamp (integer nanoseconds) and hands out complete samples in order."""

    def __init__(self, model, cfg):
        self.required = ("rates", "velocity", EXO_INPUT[model])
        self.tol = int(round(cfg.tolerance * 1e9))
        self.timeout = int(round(cfg.timeout * 1e9))
        self.jump = int(round(cfg.backward_jump * 1e9))
        self.counts = {k: 0 for k in (ACCEPTED, NONFINITE, OLD, DUPLICATE, "incomplete", "resets", "samples")}
        self.clear()

    def clear(self):
        """Forget everything pending and the last sample handed out (counters are kept)."""
        self.pending = []
        self.last = None          # stamp (ns) of the last sample handed out
        self.newest = None        # newest stamp seen since the last clear
        self.newest_by_input = {}

    def add(self, name, stamp, values, variances=None):
        """Offer one input; returns ACCEPTED or the reason it was not taken (RESET: restart the filter).

        ``variances`` (optional, per value) become the sample's measurement variances when both
        the velocity and the rates carry them.
        """
        if name not in self.required:
            raise ValueError(f"input {name!r} is not one of {self.required}")
        if not all(math.isfinite(v) for v in values):
            self.counts[NONFINITE] += 1
            return NONFINITE
        outcome = ACCEPTED
        if self.last is not None and stamp <= self.last + self.tol:
            if stamp < self.last - self.jump:
                self.counts["resets"] += 1
                self.clear()
                outcome = RESET
            else:
                kind = DUPLICATE if stamp >= self.last - self.tol else OLD
                self.counts[kind] += 1
                return kind
        slot = next((p for p in self.pending
                     if any(abs(stamp - s) <= self.tol for s in p.stamps.values())), None)
        if slot is None:
            slot = _Pending()
            self.pending.append(slot)
        elif name in slot.stamps:
            self.counts[DUPLICATE] += 1
            return DUPLICATE
        slot.stamps[name] = stamp
        slot.values[name] = tuple(float(v) for v in values)
        if variances is not None:
            slot.variances[name] = tuple(float(v) for v in variances)
        self.newest = stamp if self.newest is None else max(self.newest, stamp)
        self.newest_by_input[name] = max(stamp, self.newest_by_input.get(name, stamp))
        self.counts[ACCEPTED] += 1
        return outcome

    def pop_ready(self, flush=False):
        """Complete samples, oldest first; incomplete ones are dropped once timed out (or flushed)."""
        self.pending.sort(key=lambda p: min(p.stamps.values()))
        ready = []
        while self.pending:
            head = self.pending[0]
            if len(head.stamps) < len(self.required):
                latest = max(head.stamps.values())
                moved_on = all(self.newest_by_input.get(n, latest) > latest + self.tol
                               for n in self.required if n not in head.stamps)
                if flush or moved_on or self.newest - latest > self.timeout:
                    self.pending.pop(0)
                    self.counts["incomplete"] += 1
                    continue
                break
            self.pending.pop(0)
            self.last = head.stamps["rates"]
            ready.append(self._sample(head))
        self.counts["samples"] += len(ready)
        return ready

    def _sample(self, p):
        v = p.values
        exo = v.get("lateral_acceleration", (math.nan,))[0], v.get("altitude", (math.nan,))[0]
        var = p.variances
        variances = var["velocity"] + var["rates"] if "velocity" in var and "rates" in var else None
        return Sample(stamp=p.stamps["rates"], measured=v["velocity"] + v["rates"],
                      lateral_acceleration=exo[0], altitude=exo[1], variances=variances)
