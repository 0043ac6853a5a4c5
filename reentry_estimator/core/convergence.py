"""The convergence monitor: a running mean of |eps_k| of one parameter below a preset value.

The paper declares convergence "when a certain average of eps_k fell below a preset value".
We average |eps_k| / sigma_0 over the last ``window`` samples, where sigma_0 is the parameter's
initial standard deviation: dividing by sigma_0 makes the index dimensionless, so one threshold
serves the K-model's Cm_alpha and the ratio model's Cm_alpha/CN_alpha alike.

Because eps_k is noisy the mean can dip below the threshold and rise again (the paper's ranges
for the K-model in groups 3 and 5). We report the first crossing (Tf, k: the flag latches
there) and the last one after which the mean stayed below until the end of the data.
"""

from collections import deque


class ConvergenceMonitor:
    def __init__(self, window, threshold, scale):
        if window < 1 or not threshold > 0.0 or not scale > 0.0:
            raise ValueError(f"convergence needs window >= 1, threshold > 0 and scale > 0, "
                             f"got {window!r}, {threshold!r}, {scale!r}")
        self.window = int(window)
        self.threshold = float(threshold)
        self.scale = float(scale)
        self._values = deque(maxlen=self.window)
        self.mean = float("inf")
        self.first = None        # sample count k of the first crossing
        self.settled = None      # k after which the mean never rose above the threshold again
        self.k = 0

    @property
    def converged(self):
        return self.first is not None

    def update(self, eps):
        """Feed eps_k of the monitored parameter; returns whether convergence has been reached."""
        self.k += 1
        self._values.append(abs(eps) / self.scale)
        self.mean = sum(self._values) / len(self._values)
        below = len(self._values) == self.window and self.mean < self.threshold
        if below:
            if self.first is None:
                self.first = self.k
            if self.settled is None:
                self.settled = self.k
        else:
            self.settled = None
        return self.converged
