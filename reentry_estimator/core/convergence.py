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
from collections.abc import Sequence

import numpy as np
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
    """Two tests of the last ``window`` updates' innovations, each against its chi-square limit.

    For a consistent filter the innovation nu of each update is N(0, S), independent between
    updates, so its whitening w = L^-1 nu (S = L L^T) is N(0, I), and:

    * the NIS |w|^2 summed over the window is chi-square with the summed dof; its ``quantile``,
      divided by the window to compare with the mean NIS, is the limit (``mean``, ``limit``);
    * w summed per measurement channel c over the n_c updates of the window that had it, is
      N(0, n_c), so B = sum_c (sum w_c)^2 / n_c is chi-square with as many dof as channels, and
      its ``mean_quantile`` is B's limit (``mean_chi2``, ``mean_limit``). A model error that
      shifts the innovations (a coefficient assumed wrong, which biases a prediction) shows as a
      mean, which the NIS, a sum of squares, spreads over the window's sampling noise.

    Each test's false alarm per window for a consistent filter is 1 - its quantile, both together
    at most the sum (Bonferroni). A stated rate, not a tuned value. The mean test hears the
    updates that gave a whitened innovation (``white``); a sample beyond the jump gate, rejected
    before its update, is heard by the NIS alone.
    """

    def __init__(self, window: int, quantile: float, mean_quantile: float) -> None:
        if window < 1 or not 0.0 < quantile < 1.0 or not 0.0 < mean_quantile < 1.0:
            raise ValueError(
                f"consistency needs window >= 1 and 0 < quantile, mean_quantile < 1, "
                f"got {window!r}, {quantile!r}, {mean_quantile!r}"
            )
        self.quantile = float(quantile)
        self.mean_quantile = float(mean_quantile)
        self._nis: deque[float] = deque(maxlen=int(window))
        self._dof: deque[int] = deque(maxlen=int(window))
        self._white: deque[tuple[list[int], list[float]]] = deque(maxlen=int(window))
        self._sum: list[float] = []  # per channel: the window's sum of w ...
        self._count: list[int] = []  # ... and how many updates it has
        self.mean = 0.0
        self.limit = math.inf
        self.mean_chi2 = 0.0
        self.mean_limit = math.inf

    @property
    def full(self) -> bool:
        return len(self._nis) == self._nis.maxlen

    @property
    def consistent(self) -> bool:
        """Both within their limits; a window still filling is judged on its own (smaller) dof."""
        return self.mean <= self.limit and self.mean_chi2 <= self.mean_limit

    def update(
        self,
        nis: float,
        dof: int,
        white: Sequence[float] | np.ndarray | None = None,
        channels: Sequence[int] | None = None,
    ) -> None:
        """One update's NIS of ``dof`` measurements and, if given, its whitened innovation
        ``white``, of the measurement channels ``channels`` (default 0, 1, ...: every row)."""
        self._nis.append(float(nis))
        self._dof.append(int(dof))
        n, total = len(self._nis), sum(self._dof)
        self.mean = sum(self._nis) / n
        self.limit = chi2_quantile(self.quantile, total) / n
        if white is None:
            return
        w = white.tolist() if isinstance(white, np.ndarray) else [float(v) for v in white]
        rows = list(range(len(w))) if channels is None else list(channels)
        if len(rows) != len(w):
            raise ValueError(f"{len(w)} whitened innovations for {len(rows)} channels")
        sums, counts = self._sum, self._count  # per channel: a handful, so plain lists
        if rows and max(rows) >= len(sums):
            grow = max(rows) + 1 - len(sums)
            sums += [0.0] * grow
            counts += [0] * grow
        if len(self._white) == self._white.maxlen:
            old_rows, old = self._white[0]
            for r, v in zip(old_rows, old):
                sums[r] -= v
                counts[r] -= 1
        self._white.append((rows, w))
        for r, v in zip(rows, w):
            sums[r] += v
            counts[r] += 1
        chi, dof = 0.0, 0
        for a, k in zip(sums, counts):
            if k:
                chi += a * a / k
                dof += 1
        self.mean_chi2 = chi
        self.mean_limit = chi2_quantile(self.mean_quantile, dof) if dof else math.inf


# What "converged" certifies, in both forms: Cm_alpha's precision (flight) or its
# gain-innovation product (paper), whatever else the filter estimates.
CONVERGES_ON = ("cm_alpha",)


class PrecisionConvergence(_Crossings):
    """The flight form's rule, stated a priori (not tuned on its results): converged while the
    estimate is as precise as asked and the filter is consistent.

    Precision: the filter's own 1-sigma of Cm_alpha (or its ratio) at most ``relative_sigma`` of
    the estimate's magnitude, a requirement a user states (1% by default). Consistency: the
    windowed NIS and the windowed mean of the whitened innovations within their chi-square limits
    (:class:`ConsistencyWindow`); a filter whose sigma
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
