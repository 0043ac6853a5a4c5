"""``python -m reentry_estimator.core.kernels``: compile every kernel into numba's cache (or load
it from there) and say how long that took, so that no later process pays the compile."""

import time

start = time.perf_counter()
from . import ekf, smoother, truth  # noqa: E402,F401  (importing compiles: explicit signatures)

print(f"reentry_estimator kernels ready in {time.perf_counter() - start:.1f} s (cache: {ekf.step.stats.cache_path})")
