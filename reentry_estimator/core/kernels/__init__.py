"""Compiled (numba) twins of the hot paths: the EKF step of every model, the RTS pass, the truth.

The plain-Python code in core/ (models.py, flight_models.py, ekf.py, smoother.py, truth.py) stays
the reference: it is what the equations are read and reviewed in, and what the tests compare
these kernels with (test/test_core_compiled*.py, 1e-12 relative). The kernels are numba
functions over flat float64 arrays and scalars, compiled ahead of their first use (explicit
signatures) and cached on disk (``cache=True``: in ``__pycache__`` beside these files, or under
``NUMBA_CACHE_DIR``), so only the first process after an install pays the compile;
``python -m reentry_estimator.core.kernels`` compiles them all, to warm that cache.

Which path runs: the compiled one, unless ``REENTRY_ESTIMATOR_COMPILED=0`` is in the environment
or a caller passes ``compiled=False`` (Estimator, truth.fly/simulate, smoother.rts_smooth).
An environment variable, because it reaches every entry point at once (the nodes, ``estimate``,
``montecarlo`` and their worker processes) without a parameter in each; they then all run the
same arithmetic and agree with each other bit for bit. This module imports no numba: the
selection costs nothing to a process that runs the reference path.
"""

import os

ENV = "REENTRY_ESTIMATOR_COMPILED"


def wanted(compiled=None):
    """Whether to run the compiled path: ``compiled`` if given, else the environment's choice."""
    if compiled is not None:
        return bool(compiled)
    value = os.environ.get(ENV, "1").strip().lower()
    if value in ("1", "true", "yes", "on", ""):
        return True
    if value in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"{ENV}={os.environ[ENV]!r}: use 1 (compiled, the default) or 0 (the Python reference)")
