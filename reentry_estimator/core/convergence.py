"""The convergence monitor: a running mean of |eps_k| of one parameter below a preset value.

The paper declares convergence "when a certain average of eps_k fell below a preset value".
We average |eps_k| / sigma_0 over the last ``window`` samples, where sigma_0 is the parameter's
initial standard deviation: dividing by sigma_0 makes the index dimensionless, so one threshold
serves the K-model's Cm_alpha and the ratio model's Cm_alpha/CN_alpha alike.

Because eps_k is noisy the mean can dip below the threshold and rise again (the paper's ranges
for the K-model in groups 3 and 5). We report the first crossing (Tf, k: the flag latches
there) and the last one after which the mean stayed below until the end of the data.
"""

from __future__ import annotations

import functools
import math
from collections import deque

from scipy.stats import chi2


class _Crossings:
    """The first sample k where a rule held, and the one after which it held to the end."""

    def __init__(self):
        self.first = None
        self.settled = None
        self.k = 0

    def _record(self, holds):
        self.k += 1
        if holds:
            if self.first is None:
                self.first = self.k
            if self.settled is None:
                self.settled = self.k
        else:
            self.settled = None


class ConvergenceMonitor(_Crossings):
    def __init__(self, window: int, threshold: float, scale: float) -> None:
        if window < 1 or not threshold > 0.0 or not scale > 0.0:
            raise ValueError(
                f"convergence needs window >= 1, threshold > 0 and scale > 0, got {window!r}, {threshold!r}, {scale!r}"
            )
        self.window = int(window)
        self.threshold = float(threshold)
        self.scale = float(scale)
        self._values: deque[float] = deque(maxlen=self.window)
        self.mean = float("inf")
        super().__init__()

    @property
    def converged(self) -> bool:
        return self.first is not None

    @property
    def index(self) -> float:
        return self.mean

    def update(self, eps: float) -> bool:
        """Feed eps_k of the monitored parameter; returns whether convergence has been reached."""
        self._values.append(abs(eps) / self.scale)
        self.mean = sum(self._values) / len(self._values)
        self._record(len(self._values) == self.window and self.mean < self.threshold)
        return self.converged


@functools.lru_cache(maxsize=1024)
def chi2_quantile(q: float, dof: int) -> float:
    """chi2.ppf(q, dof), once per process: scipy's ppf is an iterative solve, and every new filter
    (a reset, each Monte Carlo run) asks for the same few."""
    return float(chi2.ppf(q, dof))


@functools.lru_cache(maxsize=1024)
def chi2_exceeded(p: float, dof: int) -> float:
    """chi2.isf(p, dof), the value exceeded with probability p, once per process (as chi2_quantile)."""
    return float(chi2.isf(p, dof))


class ConsistencyWindow:
    """The windowed mean of the normalised innovation squared against its chi-square limit.

    For a consistent filter the NIS of each update is chi-square with as many degrees of
    freedom as that update had measurements, independent between updates, so the sum over the
    last ``window`` updates is chi-square with the summed dof. The limit is its ``quantile``,
    divided by the window to compare with the mean: a stated false-alarm rate, not a tuned value.
    """

    def __init__(self, window: int, quantile: float) -> None:
        if window < 1 or not 0.0 < quantile < 1.0:
            raise ValueError(f"consistency needs window >= 1 and 0 < quantile < 1, got {window!r}, {quantile!r}")
        self.quantile = float(quantile)
        self._nis: deque[float] = deque(maxlen=int(window))
        self._dof: deque[int] = deque(maxlen=int(window))
        self.mean = 0.0
        self.limit = math.inf

    @property
    def full(self) -> bool:
        return len(self._nis) == self._nis.maxlen

    @property
    def consistent(self) -> bool:
        """The mean within its limit; a window still filling is judged on its own (smaller) dof."""
        return self.mean <= self.limit

    def update(self, nis: float, dof: int) -> None:
        self._nis.append(float(nis))
        self._dof.append(int(dof))
        n, total = len(self._nis), sum(self._dof)
        self.mean = sum(self._nis) / n
        self.limit = chi2_quantile(self.quantile, total) / n


# What "converged" certifies, in both forms: Cm_alpha's precision (flight) or its
# gain-innovation product (paper), whatever else the filter estimates.
CONVERGES_ON = ("cm_alpha",)


class PrecisionConvergence(_Crossings):
    """The flight form's rule, stated a priori (not tuned on its results): converged while the
    estimate is as precise as asked and the filter is consistent.

    Precision: the filter's own 1-sigma of Cm_alpha (or its ratio) at most ``relative_sigma`` of
    the estimate's magnitude, a requirement a user states (1% by default). Consistency: the
    windowed NIS within its chi-square limit (:class:`ConsistencyWindow`); a filter whose sigma
    is small but that does not explain its measurements has not converged, it is wrong; and the
    window must be full, so that consistency has been shown on as many samples as it asks. Tf
    is the first sample where both hold; the flag follows the rule at every sample.
    """

    def __init__(self, relative_sigma: float) -> None:
        if not relative_sigma > 0.0:
            raise ValueError(f"relative_sigma must be > 0, got {relative_sigma!r}")
        self.relative_sigma = float(relative_sigma)
        self.index = math.inf  # sigma / |estimate|
        self.converged = False
        super().__init__()

    def update(self, value: float, sigma: float, consistent: bool) -> bool:
        self.index = sigma / abs(value) if value else math.inf
        self.converged = self.index <= self.relative_sigma and consistent
        self._record(self.converged)
        return self.converged
