"""Density models: Eq. 7 in SI, the U.S. Standard Atmosphere 1976, and their failure modes."""

import itertools

import pytest

from reentry_estimator.core import atmosphere, units
from reentry_estimator.core.atmosphere import make_atmosphere


def eq7_imperial(z_ft):
    """The paper's Eq. 7 as printed, slug/ft^3, z the down coordinate in ft."""
    return 0.00237692 * (1.0 + 6.875e-6 * z_ft) ** 4.2561


def test_eq7_at_100000_ft():
    rho = make_atmosphere("kelsey").density(100000.0 * units.FT)
    expected = 0.00237692 * (1.0 - 0.6875) ** 4.2561 * units.SLUG_PER_FT3
    assert rho == pytest.approx(expected, rel=1e-13)
    assert rho == pytest.approx(0.0086730, rel=1e-4)  # kg/m^3, the value Eq. 7 gives there


@pytest.mark.parametrize("altitude_ft", [0.0, 20000.0, 55000.0, 100000.0, 140000.0])
def test_eq7_in_si_equals_eq7_in_imperial(altitude_ft):
    rho = make_atmosphere("kelsey").density(altitude_ft * units.FT)
    assert rho == pytest.approx(eq7_imperial(-altitude_ft) * units.SLUG_PER_FT3, rel=1e-13)


def test_eq7_sea_level_is_the_standard_sea_level_density():
    # 0.00237692 slug/ft^3 is the standard sea-level density 1.2250 kg/m^3 (to 1.2e-5).
    assert make_atmosphere("kelsey").density(0.0) == pytest.approx(1.2250, rel=2e-5)


# U.S. Standard Atmosphere, 1976 (NOAA-S/T 76-1562, NASA-TM-X-74335), Part 4, Table I
# (metric units, by geometric altitude Z) and the same tables by geopotential altitude H,
# density in kg/m^3 to five significant digits.
US1976_GEOMETRIC = [
    (0.0, 1.2250),
    (5000.0, 0.73643),
    (10000.0, 0.41351),
    (11000.0, 0.36480),
    (20000.0, 0.088910),
    (30000.0, 0.018410),
    (50000.0, 1.0269e-3),
]
US1976_GEOPOTENTIAL = [(11000.0, 0.36392), (20000.0, 0.088035), (32000.0, 0.013225), (47000.0, 1.4275e-3)]
EARTH_RADIUS_1976 = 6356766.0  # m, r0 of the 1976 standard (H = r0 Z / (r0 + Z))


@pytest.mark.parametrize("z, rho", US1976_GEOMETRIC)
def test_us1976_against_the_published_table_geometric(z, rho):
    assert make_atmosphere("us1976").density(z) == pytest.approx(rho, rel=1e-4)


@pytest.mark.parametrize("h, rho", US1976_GEOPOTENTIAL)
def test_us1976_against_the_published_table_geopotential(h, rho):
    z = EARTH_RADIUS_1976 * h / (EARTH_RADIUS_1976 - h)  # geometric altitude of geopotential h
    assert make_atmosphere("us1976").density(z) == pytest.approx(rho, rel=1e-4)


def test_eq7_is_about_half_the_standard_density_at_100000_ft():
    z = 100000.0 * units.FT
    ratio = make_atmosphere("kelsey").density(z) / make_atmosphere("us1976").density(z)
    assert 0.4 < ratio < 0.6


@pytest.mark.parametrize("name", ["kelsey", "us1976"])
def test_density_decreases_with_altitude(name):
    atm = make_atmosphere(name)
    rhos = [atm.density(h) for h in range(0, 44001, 2000)]
    assert all(a > b > 0.0 for a, b in itertools.pairwise(rhos))


def test_kelsey_raises_above_its_ceiling():
    atm = make_atmosphere("kelsey")
    ceiling = atmosphere.KELSEY_CEILING
    assert ceiling == pytest.approx(1.0 / 6.875e-6 * units.FT, rel=1e-15)  # 145,454.5 ft
    assert 0.0 < atm.density(ceiling * (1.0 - 1e-9)) < 1e-30
    for h in (ceiling, ceiling + 1.0, 50000.0, 1e6):
        with pytest.raises(ValueError, match="ceiling"):
            atm.density(h)
    with pytest.raises(ValueError):
        atm.density(float("nan"))


def test_us1976_rejects_non_finite_altitude():
    with pytest.raises(ValueError, match="not finite"):
        make_atmosphere("us1976").density(float("nan"))


def test_unknown_atmosphere_lists_the_known_ones():
    with pytest.raises(ValueError) as info:
        make_atmosphere("mars")
    message = str(info.value)
    assert "'mars'" in message
    for known in atmosphere.ATMOSPHERES:
        assert known in message
    assert set(atmosphere.ATMOSPHERES) == {"kelsey", "us1976"}
