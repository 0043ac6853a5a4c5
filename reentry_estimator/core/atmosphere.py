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
"""

import math

from .units import FT, SLUG_PER_FT3

KELSEY_RHO0 = 0.00237692 * SLUG_PER_FT3   # kg/m^3, Eq. 7 sea-level density
KELSEY_LAPSE = 6.875e-6 / FT              # 1/m, Eq. 7's 6.875e-6 per ft
KELSEY_EXPONENT = 4.2561
KELSEY_CEILING = 1.0 / KELSEY_LAPSE       # m; the law has no real density above this
# The lowest altitude either model is taken at: the 1976 standard's own lower limit (as fluids
# documents it), below any land (the Dead Sea shore is at -430 m). An altitude below it is no
# flight's, whatever the model would compute there.
LOWEST = -610.0                           # m
US1976_TOP = 1.0e6                        # m, the top of the 1976 standard


class KelseyAtmosphere:
    """Eq. 7 in SI. Fails loudly above its ceiling instead of returning a complex number."""

    name = "kelsey"
    altitude_range = (LOWEST, KELSEY_CEILING)   # m, [low, high): where Eq. 7 is a density

    def density(self, altitude):
        base = 1.0 - KELSEY_LAPSE * altitude
        if not base > 0.0:
            raise ValueError(f"kelsey atmosphere: altitude {altitude!r} m is at or above the "
                             f"ceiling {KELSEY_CEILING:.1f} m of Eq. 7")
        return KELSEY_RHO0 * base ** KELSEY_EXPONENT


class StandardAtmosphere1976:
    """U.S. Standard Atmosphere 1976 (-610 m to 1000 km) as implemented by ``fluids``."""

    name = "us1976"
    altitude_range = (LOWEST, US1976_TOP)      # m

    def __init__(self):
        from fluids.atmosphere import ATMOSPHERE_1976
        self._model = ATMOSPHERE_1976

    def density(self, altitude):
        if not math.isfinite(altitude):
            raise ValueError(f"us1976 atmosphere: altitude {altitude!r} m is not finite")
        return self._model(altitude).rho


ATMOSPHERES = {"kelsey": KelseyAtmosphere, "us1976": StandardAtmosphere1976}


def make_atmosphere(name):
    """The atmosphere called ``name``; an unknown name lists the known ones."""
    try:
        return ATMOSPHERES[name]()
    except KeyError:
        raise ValueError(f"unknown atmosphere {name!r}; known: {', '.join(ATMOSPHERES)}") from None
