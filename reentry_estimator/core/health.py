"""The estimator's health: converging, converged, holding or inconsistent; and, apart, its inputs.

Consistency is judged as the filter itself judges it (core/convergence.py's
ConsistencyWindow): the windowed mean of the normalised innovation squared, and the windowed
mean of the whitened innovations, each against its chi-square limit at a stated quantile. A
filter beyond either does not explain its measurements, whatever its sigmas say, so it is an
ERROR and never 'converged': with the Table 1 flight the flight form stays inside both, while
the K-model flown through the 1976 atmosphere it does not assume (and the paper's form, which
neglects gravity) do not.

Inputs that stopped arriving are not a verdict on the estimate: the last verdict stands (a
flight that ended converged stays OK "converged"), and the staleness is reported on its own,
as diagnostic_msgs' STALE (:func:`inputs_status`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from .convergence import CONVERGES_ON

if TYPE_CHECKING:
    from .estimator import Estimate

OK, WARN, ERROR, STALE = 0, 1, 2, 3  # diagnostic_msgs/DiagnosticStatus levels
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}


class Health:
    def __init__(self) -> None:
        self.last: Estimate | None = None

    def update(self, estimate: Estimate) -> None:
        self.last = estimate

    @property
    def nis_mean(self) -> float:
        return 0.0 if self.last is None else self.last.nis_mean

    def status(self) -> tuple[int, str]:
        """(level, message): the verdict on the newest estimate."""
        e = self.last
        if e is not None and not all(math.isfinite(v) for v in e.state + e.parameters):
            return ERROR, "diverged: the filter state is not finite"
        if e is not None and not e.consistent:
            if e.nis_mean > e.nis_limit:
                why = f"mean normalised innovation {e.nis_mean:.1f} > {e.nis_limit:.1f}"
            else:
                why = f"windowed mean of the whitened innovations {e.mean_chi2:.1f} > {e.mean_limit:.1f}"
            return ERROR, f"inconsistent: {why} (its chi-square limit); estimates not trustworthy"
        if e is None:
            return WARN, "waiting for samples"
        if e.converged:
            return OK, "converged"
        if not e.excited:
            return WARN, "holding Cm_alpha: the incidence is not resolved from zero"
        return WARN, "converging"


def converged_message(e: Estimate) -> str:
    """The status of a converged Estimate: what the convergence covers, and which parameters are
    identified (and which not)."""
    split: dict[bool, list[str]] = {True: [], False: []}
    for name, ok in zip(e.names, e.identified):
        split[ok].append(name)
    unresolved = f"; not identified: {', '.join(split[False])}" if split[False] else ""
    return f"converged: {', '.join(CONVERGES_ON)} (identified: {', '.join(split[True]) or 'none'}{unresolved})"


def verdict(health: Health) -> tuple[int, str]:
    """(level, message) as /diagnostics publishes them, the node and the offline path alike: the
    Health's, an OK one saying what converged and what is identified."""
    level, message = health.status()
    if level != OK:
        return level, message
    assert health.last is not None  # OK only for a converged estimate
    return level, converged_message(health.last)


def inputs_status(stale: bool, timeout: float) -> tuple[int, str]:
    """(level, message) of the inputs: STALE once no complete sample came for ``timeout`` s."""
    if stale:
        return STALE, f"inputs stale: no complete sample for {timeout:g} s"
    return OK, "inputs arriving"
