"""The estimator's health: converging, converged, diverged or starved of inputs.

Divergence is judged on filter consistency: the normalised innovation squared
nu^T S^-1 nu is chi-square with 6 degrees of freedom (mean 6) when the model and its noise
are right. A running mean far above that says the filter no longer explains its
measurements: with the Table 1 flight it stays below about 35, while the K-model flown
through the 1976 atmosphere it does not assume climbs past 300.
"""

import math
from collections import deque

OK, WARN, ERROR = 0, 1, 2


class Health:
    def __init__(self, nis_window, nis_limit):
        self.nis_limit = float(nis_limit)
        self._nis = deque(maxlen=int(nis_window))
        self.nis_mean = 0.0
        self.last = None          # the last Estimate

    def update(self, estimate):
        self.last = estimate
        self._nis.append(estimate.nis)
        self.nis_mean = sum(self._nis) / len(self._nis)

    def status(self, stale):
        """(level, message) for the newest estimate; ``stale``: inputs stopped arriving."""
        e = self.last
        if e is not None and not all(math.isfinite(v) for v in e.state + e.parameters):
            return ERROR, "diverged: the filter state is not finite"
        if len(self._nis) == self._nis.maxlen and self.nis_mean > self.nis_limit:
            return ERROR, (f"diverged: mean normalised innovation {self.nis_mean:.1f} "
                           f"> {self.nis_limit:g} over {self._nis.maxlen} samples")
        if stale:
            return ERROR, "inputs stale: no complete sample recently"
        if e is None:
            return WARN, "waiting for samples"
        if e.converged:
            return OK, "converged"
        return WARN, "converging"
