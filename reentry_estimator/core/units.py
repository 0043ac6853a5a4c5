"""Exact imperial-to-SI factors for converting the paper's Table 1.

The foot is exactly 0.3048 m (international yard and pound agreement, 1959) and the
pound-force exactly 4.4482216152605 N (0.45359237 kg times standard gravity 9.80665 m/s^2).
A slug is the mass that 1 lbf accelerates at 1 ft/s^2, hence lbf / (ft/s^2).
"""

FT = 0.3048  # m per ft
LBF = 4.4482216152605  # N per lbf
SLUG = LBF / FT  # kg per slug, 14.593902937206...
SLUG_FT2 = SLUG * FT * FT  # kg m^2 per slug ft^2
SLUG_PER_FT3 = SLUG / FT**3  # kg/m^3 per slug/ft^3
FT2 = FT * FT  # m^2 per ft^2
