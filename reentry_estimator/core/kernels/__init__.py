"""Compiled (numba) forms of the hot paths: the EKF step of every model, the RTS pass, the truth.

The models' equations are written once, in core/ (atmosphere.py, models.py, flight_models.py),
as functions in numba's subset of Python marked with :func:`kernel`: the reference path runs
them as plain Python, and kernels/models.py compiles the same functions for the kernels. The
EKF, the smoother and the truth march have their plain-Python reference in core/ (ekf.py,
smoother.py, truth.py) and their compiled twins here, which the tests compare with it
(test/test_core_compiled*.py, 1e-12 relative). The kernels are numba functions over flat
float64 arrays and scalars, compiled ahead of their first use (explicit signatures) and cached
on disk (``cache=True``: in ``__pycache__`` beside their source files, or under
``NUMBA_CACHE_DIR``), so only the first process after an install pays the compile;
``python -m reentry_estimator.core.kernels`` compiles them all, to warm that cache.

Which path runs: the compiled one, unless ``REENTRY_ESTIMATOR_COMPILED=0`` is in the environment
or a caller passes ``compiled=False`` (Estimator, truth.fly/simulate, smoother.rts_smooth).
An environment variable, because it reaches every entry point at once (the nodes, ``estimate``,
``montecarlo`` and their worker processes) without a parameter in each; they then all run the
same arithmetic and agree with each other bit for bit. This module imports no numba: the
selection costs nothing to a process that runs the reference path.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import TypeVar

ENV = "REENTRY_ESTIMATOR_COMPILED"
Function = TypeVar("Function", bound=Callable)


def kernel(signature: str) -> Callable[[Function], Function]:
    """Mark a function of core/ as compiled for the kernels with the numba ``signature``.

    The function is returned as it is, the reference path's (no numba here); kernels/models.py
    compiles every marked function of the model modules, with its callees bound compiled. So it
    keeps to numba's subset: scalars, and arrays indexed (inputs may also be lists: the
    reference passes x and the parameters as Python floats, whose arithmetic raises where an
    array's would warn)."""

    def mark(function: Function) -> Function:
        function.signature = signature  # type: ignore[attr-defined]  # the mark: an attribute any function takes
        return function

    return mark


def wanted(compiled: bool | None = None) -> bool:
    """Whether to run the compiled path: ``compiled`` if given, else the environment's choice."""
    if compiled is not None:
        return bool(compiled)
    value = os.environ.get(ENV, "1").strip().lower()
    if value in ("1", "true", "yes", "on", ""):
        return True
    if value in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"{ENV}={os.environ[ENV]!r}: use 1 (compiled, the default) or 0 (the Python reference)")
