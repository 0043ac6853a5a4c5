"""The identification models and the atmospheres, compiled: the functions of core/atmosphere.py,
core/models.py and core/flight_models.py marked :func:`kernels.kernel`, and the dispatch by model code.

The equations exist once, in those modules, which the reference path runs as plain Python;
here each marked function is compiled with its own signature (``cache=True``), its callees bound
to their compiled forms (numba calls only compiled functions). A model is a code (which
equations) and a flat parameter vector (:func:`pack`, the model's own ``prm``, layout ``P_*`` of
its module): one kernel serves the four models and both atmospheres, so the EKF step has a
single compiled signature.
"""

from __future__ import annotations

import types
from typing import Any

import numpy as np
from numba import njit

from .. import atmosphere, flight_models, models
from ..atmosphere import ATMOSPHERE_CODES  # noqa: F401  (kernels/truth.py's)
from ..models import P_N, PAPER_KELSEY, PAPER_RATIO  # noqa: F401  (kernels/ekf.py's)

N_PARAMS = max(models.N_PARAMS, flight_models.N_PARAMS)  # every model's vector, zero-padded


def compile_marked(modules: tuple) -> dict:
    """{name: compiled function} of every function marked with a signature in ``modules``.

    Each module's functions are compiled in the order of their source (a callee above its
    callers), as functions of a copy of the module's namespace in which every marked function
    met so far, of this module or an earlier one, is its compiled form. Their code object is the
    module's own, so numba's cache finds them beside their source file."""
    compiled: dict[str, Any] = {}
    by_id: dict[int, Any] = {}  # id of a marked function: its compiled form
    for module in modules:
        namespace = {name: by_id.get(id(value), value) for name, value in vars(module).items()}
        marked = [
            f
            for f in vars(module).values()
            if isinstance(f, types.FunctionType) and hasattr(f, "signature") and f.__module__ == module.__name__
        ]
        for function in sorted(marked, key=lambda f: f.__code__.co_firstlineno):
            bound = types.FunctionType(
                function.__code__, namespace, function.__name__, function.__defaults__, function.__closure__
            )
            bound.__qualname__, bound.__doc__ = function.__qualname__, function.__doc__
            namespace[function.__name__] = by_id[id(function)] = compiled[function.__name__] = njit(
                function.signature, cache=True
            )(bound)
    return compiled


_compiled = compile_marked((atmosphere, models, flight_models))
kelsey_density, us1976_density, us1976_sonic_speed, density = (
    _compiled[name] for name in ("kelsey_density", "us1976_density", "us1976_sonic_speed", "density")
)
kelsey_rhs, ratio_rhs, flight_rhs = (_compiled[name] for name in ("kelsey_rhs", "ratio_rhs", "flight_rhs"))
measure, noise_scale, wrap = _compiled["measure"], _compiled["noise_scale"], _compiled["wrap"]  # flight models


def pack(model) -> tuple[int, np.ndarray]:
    """(code, parameter vector) of an identification model of core/models.py or flight_models.py."""
    try:
        code, prm = model.code, model.prm
    except AttributeError:
        raise TypeError(f"no compiled kernel for {type(model).__name__}") from None
    out = np.zeros(N_PARAMS)
    out[: len(prm)] = prm
    return code, out


@njit("boolean(int64, float64[::1], float64[::1], float64, float64[::1], float64[::1])", cache=True)
def rhs(code: int, prm: np.ndarray, x: np.ndarray, exo: float, f: np.ndarray, J: np.ndarray) -> bool:
    """The model ``code``'s derivative into f and its whole Jacobian into J (flat, row-major);
    False where the reference raises (the altitude outside the assumed atmosphere)."""
    if code == PAPER_RATIO:
        J[:] = 0.0
        ratio_rhs(prm, x, exo, f, J)
    elif code == PAPER_KELSEY:
        J[:] = 0.0
        return kelsey_rhs(prm, x, exo, f, J)
    else:
        return flight_rhs(code, prm, x, exo, f, J)
    return True
