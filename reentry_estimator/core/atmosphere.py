"""Atmospheric density models behind one interface: ``density(altitude_m) -> kg/m^3``, and
``altitude_range``, the altitudes (m, [low, high)) a measured altitude may take for the model.

Two models, so that the truth can fly a different atmosphere from the one the K-model
assumes (the paper's second objection to Kelsey's model):

* ``kelsey``: the paper's Eq. 7, rho = 0.00237692 (1 + 6.875e-6 z)^4.2561 slug/ft^3, where z is
  the flat-earth *down* coordinate in feet (Table 1 starts at z = -100,000 ft), so z = -h.
  It is the tropospheric lapse-rate law extrapolated upward; at 100,000 ft it gives about half
  the standard density.
* ``us1976``: the U.S. Standard Atmosphere 1976, from the maintained ``fluids`` library
  (``fluids.atmosphere.ATMOSPHERE_1976``), geometric altitude in metres.

The identification models take their density from the functions marked :func:`kernel` below
(the reference runs them, the kernels compile them): Eq. 7, and ATMOSPHERE_1976's few lines of
arithmetic over its own layer tables (fluids' own numba port execs rewritten source, which
numba cannot cache). They return NaN where the classes raise. The classes are what the truth
flies: :class:`StandardAtmosphere1976` calls ``fluids`` itself, so the truth's density stays an
implementation apart from the models' (test_core_compiled.py holds the two to each other).
"""

from __future__ import annotations

import math

from fluids import atmosphere as fluids_atmosphere

from .kernels import kernel
from .units import FT, SLUG_PER_FT3

KELSEY_RHO0 = 0.00237692 * SLUG_PER_FT3  # kg/m^3, Eq. 7 sea-level density
KELSEY_LAPSE = 6.875e-6 / FT  # 1/m, Eq. 7's 6.875e-6 per ft
KELSEY_EXPONENT = 4.2561
KELSEY_CEILING = 1.0 / KELSEY_LAPSE  # m; the law has no real density above this
# The lowest altitude either model is taken at: the 1976 standard's own lower limit (as fluids
# documents it), below any land (the Dead Sea shore is at -430 m). An altitude below it is no
# flight's, whatever the model would compute there.
LOWEST = -610.0  # m
US1976_TOP = 1.0e6  # m, the top of the 1976 standard
KELSEY, US1976 = 0, 1  # the atmospheres' codes in a model's parameter vector
ATMOSPHERE_CODES = {"kelsey": KELSEY, "us1976": US1976}

# ATMOSPHERE_1976's layers as fluids has them, as tuples of floats (an array's elements would
# make the reference's arithmetic numpy scalars').
_H_STD = tuple(float(v) for v in fluids_atmosphere.H_std)
_T_GRAD = tuple(float(v) for v in fluids_atmosphere.T_grad)
_T_STD = tuple(float(v) for v in fluids_atmosphere.T_std)
_P_STD = tuple(float(v) for v in fluids_atmosphere.P_std)
_R0 = float(fluids_atmosphere.r0)
_G0 = float(fluids_atmosphere.g0)
_M0 = float(fluids_atmosphere.M0)
_R_GAS = 8314.32  # J/(kmol K), as ATMOSPHERE_1976.__init__ has it
_M0_OVER_R = 0.00348367635597379  # as ATMOSPHERE_1976.density has it
_GAMMA_R_OVER_M0 = 401.87430086589046  # as ATMOSPHERE_1976.sonic_velocity has it


@kernel("float64(float64)")
def kelsey_density(altitude: float) -> float:
    """Eq. 7; NaN at and above its ceiling."""
    base = 1.0 - KELSEY_LAPSE * altitude
    if not base > 0.0:
        return math.nan
    return KELSEY_RHO0 * base**KELSEY_EXPONENT


@kernel("Tuple((int64, float64))(float64)")
def us1976_layer(z: float) -> tuple[int, float]:
    """ATMOSPHERE_1976's layer at geometric altitude z: its index and the geopotential height above its base."""
    h = _R0 * z / (_R0 + z)
    i = 7
    if h <= 0.0:
        i = 0
    else:
        for ind in range(8):
            if _H_STD[ind] >= h:
                i = ind - 1
                break
    return i, h - _H_STD[i]


@kernel("float64(float64)")
def us1976_density(z: float) -> float:
    """fluids.atmosphere.ATMOSPHERE_1976(z).rho (dT = 0), in its own order of operations; NaN
    where z is not finite."""
    if not math.isfinite(z):
        return math.nan
    i, above = us1976_layer(z)
    t_layer, t_increase, p_layer = _T_STD[i], _T_GRAD[i], _P_STD[i]
    t = t_layer + t_increase * above
    if t_increase == 0.0:
        p = p_layer * math.exp(-_G0 * _M0 * above / (_R_GAS * t_layer))
    else:
        p = p_layer * (t_layer / t) ** (_G0 * _M0 / (_R_GAS * t_increase))
    return p * _M0_OVER_R / t


@kernel("float64(float64)")
def us1976_sonic_speed(z: float) -> float:
    """fluids.atmosphere.ATMOSPHERE_1976(z).v_sonic (dT = 0): sqrt(gamma R T / M0) of the layer's temperature."""
    if not math.isfinite(z):
        return math.nan
    i, above = us1976_layer(z)
    return math.sqrt(_GAMMA_R_OVER_M0 * (_T_STD[i] + _T_GRAD[i] * above))


@kernel("float64(int64, float64)")
def density(kind: int, altitude: float) -> float:
    """The density of atmosphere ``kind`` (:data:`ATMOSPHERE_CODES`); NaN outside it."""
    return kelsey_density(altitude) if kind == KELSEY else us1976_density(altitude)


class KelseyAtmosphere:
    """Eq. 7 in SI. Fails loudly above its ceiling instead of returning a complex number."""

    name = "kelsey"
    code = KELSEY
    altitude_range = (LOWEST, KELSEY_CEILING)  # m, [low, high): where Eq. 7 is a density

    def density(self, altitude: float) -> float:
        rho = kelsey_density(altitude)
        if math.isnan(rho):
            raise ValueError(
                f"kelsey atmosphere: altitude {altitude!r} m is at or above the ceiling {KELSEY_CEILING:.1f} m of Eq. 7"
            )
        return rho


class StandardAtmosphere1976:
    """U.S. Standard Atmosphere 1976 (-610 m to 1000 km) as implemented by ``fluids``."""

    name = "us1976"
    code = US1976
    altitude_range = (LOWEST, US1976_TOP)  # m

    def __init__(self) -> None:
        self._model = fluids_atmosphere.ATMOSPHERE_1976

    def density(self, altitude: float) -> float:
        if not math.isfinite(altitude):
            raise ValueError(f"us1976 atmosphere: altitude {altitude!r} m is not finite")
        return self._model(altitude).rho


Atmosphere = KelseyAtmosphere | StandardAtmosphere1976
ATMOSPHERES: dict[str, type[Atmosphere]] = {"kelsey": KelseyAtmosphere, "us1976": StandardAtmosphere1976}


def make_atmosphere(name: str) -> Atmosphere:
    """The atmosphere called ``name``; an unknown name lists the known ones."""
    try:
        return ATMOSPHERES[name]()
    except KeyError:
        raise ValueError(f"unknown atmosphere {name!r}; known: {', '.join(ATMOSPHERES)}") from None
